"""Hair and caps: region masks, hair relief waves, the long-hair envelope and hair weights."""

from __future__ import annotations

import numpy as np

from i3dmm.synthetic.common import TWO_PI, smoothstep, wrap_angle
from i3dmm.synthetic.shape import base_surface
from i3dmm.synthetic.template import Template


def hair_masks(B: np.ndarray, u: np.ndarray) -> dict[str, np.ndarray]:
    """Soft masks in [0, 1]: scalp hair (short), long hair, cap1 and cap2 regions."""
    y = B[:, 1]
    au = np.abs(wrap_angle(u))
    h_short = np.interp(
        au,
        [0, 0.6, 0.95, 1.2, 1.32, 1.42, 1.85, 2.05, 2.5, np.pi],
        [62, 58, 44, 8, 8, 28, 28, -25, -62, -72],
    )
    short = smoothstep(h_short - 3, h_short + 3, y)
    bottom = np.interp(au, [1.15, 1.5, 2.2, np.pi], [-112, -128, -134, -134])
    curtain = (
        smoothstep(1.05, 1.25, au)
        * smoothstep(bottom - 3, bottom + 3, y)
        * smoothstep(-160, -100, y)
    )
    h_c1 = np.interp(au, [0, 1.2, 1.5, 1.9, 2.3, np.pi], [52, 40, 34, 34, 0, -25])
    h_c2 = np.interp(au, [0, 1.2, 1.5, 1.9, 2.3, np.pi], [45, 36, 31, 31, -5, -35])
    return {
        "short": short,
        "long": np.maximum(short, curtain),
        "cap1": smoothstep(h_c1 - 2, h_c1 + 2, y),
        "cap2": smoothstep(h_c2 - 2, h_c2 + 2, y),
        "cap2_line": h_c2,
    }


def waves(rng: np.random.Generator, n: int, lam: tuple[float, float]) -> tuple:
    """Random 3D plane waves (wave vectors, phases) for smooth noise."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    k = d * (TWO_PI / rng.uniform(*lam, size=(n, 1)))
    return k, rng.uniform(0, TWO_PI, n)


def wave_field(P: np.ndarray, waves: tuple) -> np.ndarray:
    k, ph = waves
    return np.sin(P @ k.T + ph).sum(1) / np.sqrt(len(ph))


def hair_envelope(rings: np.ndarray, sp: dict, u: np.ndarray) -> np.ndarray:
    """Radius (from the vertical axis z = -6) that long hair falls at, per azimuth (N,)."""
    ug = np.linspace(-np.pi, np.pi, 181)
    vg = np.linspace(2.5, 6.0, 36)
    P = base_surface(rings, np.tile(ug, len(vg)), np.repeat(vg, len(ug))).reshape(len(vg), -1, 3)
    rho = np.hypot(P[..., 0], P[..., 2] + 6.0).max(0)
    return np.interp(wrap_angle(u), ug, rho) + 2.0


def hair_weight(tpl: Template, hairstyle: str, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """How much each point is hair (0..1; caps count as no hair), (N,)."""
    B = base_surface(tpl.rings, u, v)
    m = hair_masks(B, u)
    if hairstyle == "long":
        return m["long"]
    if hairstyle == "short":
        return m["short"]
    return m["short"] * (1 - m[hairstyle])


def extra_hair(tpl: Template, hairstyle: str, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """How much each point is hair that the template's short hair does not have (0..1), (N,):
    e.g. long hair hanging beside the jaw, whose template truth is the skin under it, a point
    of another surface. 0 for short hair and caps; NaN ``(u, v)`` (debris) give 0."""
    u, v = np.asarray(u, float), np.asarray(v, float)
    ok = np.isfinite(u) & np.isfinite(v)
    out = np.zeros(len(u))
    if ok.any():
        own = hair_weight(tpl, hairstyle, u[ok], v[ok])
        out[ok] = np.clip(own - hair_weight(tpl, "short", u[ok], v[ok]), 0.0, 1.0)
    return out

"""The viewer's Model page: a head of the trained model with sliders on the first principal
components of the five latent spaces, random samples, loaded fits and texture transfer.

Slider values are offsets in standard deviations of their component
(:mod:`i3dmm.apps.latent`) from the base code (the mean, a random sample, a fit, or one fit's
geometry with another's colours): all sliders at 0 is the base itself, exactly, however far
out its coefficients lie. The head is extracted coarse-to-fine with the project's ``extract``
settings at one of the viewer's two grids (:func:`head_mesh`); a build that a newer request
made stale stops between network calls (:class:`Cancelled`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from i3dmm.apps.common import AppsConfig, fit_codes
from i3dmm.apps.latent import LatentPCA, LatentSpace, latent_pca, sample_codes, shift_component

#: The five latent spaces, in slider order, with the names shown on the page.
SPACES = (
    ("geo_id", "identity"),
    ("geo_ex", "expression"),
    ("geo_h", "hairstyle"),
    ("col_id", "colour identity"),
    ("col_h", "colour hairstyle"),
)

#: Points per network call of the viewer's extractions: a stale build stops within one call.
CALL_POINTS = 1024


class Cancelled(Exception):
    """A head build stopped because a newer request of the same page replaced it."""


@dataclass(frozen=True)
class ModelSession:
    """A loaded model with its latent space, the PCA of each table and the extraction
    settings of the project (``extract``: the fits' settings, grids replaced per request)."""

    ckpt: object
    space: LatentSpace
    pcas: dict
    cfg: AppsConfig
    extract: object = None


def open_model(path, cfg: AppsConfig, device: str = "cpu", extract: dict | None = None):
    """Load ``results/model/model.pt`` and the PCAs of its five code tables -> ModelSession.
    ``extract`` is the project's ``extract`` section (defaults where missing)."""
    from i3dmm.apps.latent import latent_space_from_checkpoint
    from i3dmm.config import from_mapping
    from i3dmm.inference.extract import ExtractConfig
    from i3dmm.model.checkpoint import load_checkpoint

    ex = from_mapping(ExtractConfig, dict(extract or {}), prefix="extract.")
    ckpt = load_checkpoint(path, device)
    space = latent_space_from_checkpoint(ckpt)
    pcas = {name: latent_pca(space.tables[name]) for name, _ in SPACES}
    return ModelSession(ckpt=ckpt, space=space, pcas=pcas, cfg=cfg, extract=ex)


def _n_components(pca: LatentPCA, k: int) -> int:
    return int(min(k, int(np.sum(pca.std > 1e-12)) or 1))


def model_info(session: ModelSession) -> dict:
    """Sliders per space (name, label, count), their offset range (sd), the extraction grids
    and the fits' own grid."""
    v = session.cfg.viewer
    return {
        "spaces": [
            {"name": n, "label": lab, "components": _n_components(session.pcas[n], v.components)}
            for n, lab in SPACES
        ],
        "sigmas": v.slider_sigmas,
        "resolution": v.resolution,
        "coarse_resolution": v.coarse_resolution,
        "fit_resolution": session.extract.resolution if session.extract else None,
    }


def base_codes(session: ModelSession, base: dict, fits: dict) -> tuple[np.ndarray, np.ndarray]:
    """Base codes (Dg,), (Dc,) of ``base``: {"kind": "mean"} | {"kind": "sample", "seed": int}
    | {"kind": "fit", "scan": s} | {"kind": "transfer", "geometry": a, "colour": b} (a's
    geometry code, b's colour code). ``fits`` maps allowed scan ids to latents paths."""
    from i3dmm import io

    kind = base.get("kind", "mean") if isinstance(base, dict) else None
    if kind == "mean":
        zg, zc = session.ckpt.mean_codes()
        return zg.cpu().double().numpy(), zc.cpu().double().numpy()
    if kind == "sample":
        seed = base.get("seed", 0)
        if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**32:
            raise ValueError(f"sample seed must be an integer in [0, 2^32), got {seed!r}")
        h = sample_codes(session.space, 1, seed, session.cfg.recipe())[0]
        return h["z_geo"].astype(np.float64), h["z_col"].astype(np.float64)
    if kind in ("fit", "transfer"):
        names = [base.get("scan")] if kind == "fit" else [base.get("geometry"), base.get("colour")]
        if any(not isinstance(n, str) or n not in fits for n in names):
            raise KeyError(f"{names} are not fitted test scans")
        codes = [fit_codes(io.load_torch(fits[n])) for n in names]
        return codes[0][0].double().numpy(), codes[-1][1].double().numpy()
    raise ValueError(f"unknown base {base!r}")


def coefficients(session: ModelSession, z_geo, z_col) -> dict[str, list[float]]:
    """Codes -> per space, the coefficients of its first components in sd (what the page
    shows beside each slider: the base's coefficient plus the slider's offset)."""
    parts = session.space.split(z_geo, z_col)
    out = {}
    for name, _ in SPACES:
        pca = session.pcas[name]
        n = _n_components(pca, session.cfg.viewer.components)
        c = pca.components[:n] @ (parts[name] - pca.mean)
        std = pca.std[:n]
        out[name] = [float(x / s) if s > 1e-12 else 0.0 for x, s in zip(c, std, strict=True)]
    return out


def _offset_values(values, name: str, n: int, lim: float) -> list[float]:
    if not isinstance(values, list) or len(values) > n:
        raise ValueError(f"offsets of {name!r} must be a list of at most {n} numbers")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
            raise ValueError(f"offsets of {name!r} must be finite numbers, got {v!r}")
        if abs(v) > lim + 1e-9:
            raise ValueError(f"offsets of {name!r} must lie in [-{lim}, {lim}] sd, got {v}")
        out.append(float(v))
    return out


def apply_offsets(session: ModelSession, z_geo, z_col, offsets: dict) -> tuple:
    """Codes moved by each slider's offset (sd of its component, at most
    ``apps.viewer.slider_sigmas``) -> z_geo, z_col float64; all offsets 0 returns the codes
    unchanged (the base exactly)."""
    names = [n for n, _ in SPACES]
    if not isinstance(offsets, dict) or set(offsets) - set(names):
        raise ValueError(f"offsets must map latent spaces {names} to lists")
    lim, k_max = session.cfg.viewer.slider_sigmas, session.cfg.viewer.components
    values = {
        n: _offset_values(offsets.get(n, []), n, _n_components(session.pcas[n], k_max), lim)
        for n in names
    }
    z_geo = np.asarray(z_geo, dtype=np.float64)
    z_col = np.asarray(z_col, dtype=np.float64)
    if not any(v != 0 for vals in values.values() for v in vals):
        return z_geo, z_col
    parts = session.space.split(z_geo, z_col)
    for name, vals in values.items():
        for k, v in enumerate(vals):
            if v != 0:
                parts[name] = shift_component(parts[name], session.pcas[name], k, v)
    return session.space.join(parts)


def head_config(session: ModelSession, resolution: int):
    """The extraction settings of a viewer head: the project's ``extract`` section at
    ``resolution`` (the viewer's coarse grid, its fine grid, or the fits' own grid)."""
    from i3dmm.inference.extract import ExtractConfig, with_model_clamp

    v = session.cfg.viewer
    ex = session.extract or ExtractConfig(autocast=session.cfg.autocast)
    grids = {v.coarse_resolution, v.resolution, ex.resolution}
    if resolution not in grids:
        raise ValueError(f"resolution must be one of {sorted(grids)}, got {resolution}")
    coarse = min(ex.coarse_resolution, v.coarse_resolution, resolution)
    cfg = dataclasses.replace(ex, resolution=resolution, coarse_resolution=coarse)
    cfg.check()
    return with_model_clamp(cfg, session.ckpt.model)


def head_mesh(
    session: ModelSession,
    z_geo,
    z_col,
    resolution: int,
    device: str = "cpu",
    stale: Callable[[], bool] | None = None,
):
    """Coarse-to-fine coloured mesh of the codes (:func:`head_config`) -> (``trimesh.Trimesh``,
    seconds). ``stale()`` is asked before every network call of at most :data:`CALL_POINTS`
    points; True stops the build with :class:`Cancelled`."""
    from i3dmm.inference.extract import colored_mesh, extract_mesh, model_fns, vertex_colors

    cfg = head_config(session, resolution)
    t0 = time.perf_counter()
    zg = torch.as_tensor(np.asarray(z_geo), dtype=torch.float32)
    zc = torch.as_tensor(np.asarray(z_col), dtype=torch.float32)
    sdf_fn, color_fn = model_fns(session.ckpt.model, zg, zc, device, autocast=cfg.autocast)

    def checked(fn):
        def call(points: np.ndarray) -> np.ndarray:
            out = []
            for start in range(0, len(points), CALL_POINTS):
                if stale is not None and stale():
                    raise Cancelled("a newer head was requested")
                out.append(np.asarray(fn(points[start : start + CALL_POINTS])))
            return np.concatenate(out) if out else np.zeros((0,), np.float32)

        return call

    verts, faces, _ = extract_mesh(checked(sdf_fn), cfg)
    colors = vertex_colors(checked(color_fn), verts, cfg.batch_points)
    return colored_mesh(verts, faces, colors), time.perf_counter() - t0


def codes_document(session: ModelSession, base: dict, z_geo, z_col, offsets: dict) -> dict:
    """What the page exports as its codes: the base, the offsets, the resulting z_geo/z_col
    and their per-space coefficients (sd)."""
    return {
        "base": base,
        "offsets": offsets,
        "z_geo": [float(x) for x in np.asarray(z_geo, dtype=np.float64).ravel()],
        "z_col": [float(x) for x in np.asarray(z_col, dtype=np.float64).ravel()],
        "coefficients_sd": coefficients(session, z_geo, z_col),
    }

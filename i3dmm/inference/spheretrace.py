"""Sphere-tracing renderer of an implicit surface (supplementary, "Visualization Details").

The paper renders its figures by sphere tracing the SDF instead of marching cubes (which leaves
grid artifacts), shades geometry with the Blinn-Phong model and applies a gamma of 0.65 to the
colour renders. Here every figure of the applications is rendered this way.

Callables work on torch tensors so that a whole batch of rays runs on the model's device:
``sdf_fn(points (M, 3)) -> (M,)`` signed distance (negative inside) and
``color_fn(points (M, 3)) -> (M, 3)`` RGB in [0, 1], both in the model frame. Rays start where
they enter the cube ``[-bound, bound]^3`` and march ``t += step_scale * sdf`` until
``|sdf| < epsilon`` (hit) or they leave the cube or run out of steps (miss). Only rays still
marching are evaluated, in chunks of ``batch_rays``.

Pixels follow :class:`i3dmm.contract.Camera` (column x, row y, integer = pixel centre); depth is
the camera z (distance along the optical axis), like :func:`i3dmm.render.render_mesh`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from i3dmm.contract import Camera
from i3dmm.model.precision import autocast as autocast_ctx

TorchFn = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class TraceConfig:
    """Sphere tracing and shading settings (part of the ``apps`` config section)."""

    #: Maximum marching steps per ray.
    max_steps: int = 96
    #: A ray hits when |sdf| < epsilon (model units; the model frame fits [-1, 1]^3).
    epsilon: float = 5e-4
    #: Fraction of the SDF value stepped each time (< 1: the network is not an exact SDF).
    step_scale: float = 0.9
    #: Half side of the cube the surface lies in (rays are clipped to it).
    bound: float = 1.0
    #: Rays per network call.
    batch_rays: int = 32768
    #: Central-difference step of the normals (model units).
    normal_eps: float = 4e-3
    #: Blinn-Phong weights: ambient, diffuse, specular, and the specular exponent.
    ambient: float = 0.15
    diffuse: float = 0.75
    specular: float = 0.25
    shininess: float = 32.0
    #: Grey albedo of the geometry renders.
    albedo: float = 0.8
    #: Gamma of the colour renders: rgb ** gamma (paper: 0.65).
    gamma: float = 0.65
    #: Light direction in camera coordinates (x right, y down, z forward), towards the light.
    light: tuple[float, float, float] = (-0.4, -0.5, -1.0)

    def check(self) -> None:
        if self.max_steps < 1 or self.batch_rays < 1:
            raise ValueError("trace.max_steps and trace.batch_rays must be >= 1")
        if self.epsilon <= 0 or self.normal_eps <= 0 or self.bound <= 0:
            raise ValueError("trace.epsilon, trace.normal_eps and trace.bound must be > 0")
        if not 0 < self.step_scale <= 1:
            raise ValueError(f"trace.step_scale must be in (0, 1], got {self.step_scale}")
        if self.gamma <= 0 or self.shininess <= 0:
            raise ValueError("trace.gamma and trace.shininess must be > 0")
        if np.linalg.norm(self.light) == 0:
            raise ValueError("trace.light must not be the zero vector")


@dataclass(frozen=True)
class Trace:
    """Result of tracing one image, all (H, W, ...) numpy arrays.

    ``depth`` camera z (inf on background), ``mask`` bool hit, ``points`` (H, W, 3) hit points
    (NaN on background), ``normals`` (H, W, 3) unit SDF gradients (NaN on background),
    ``view`` (H, W, 3) unit ray directions; ``steps`` the total number of SDF evaluations.
    """

    depth: np.ndarray
    mask: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    view: np.ndarray
    steps: int


def box_interval(
    origins: torch.Tensor, dirs: torch.Tensor, bound: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Entry/exit ray parameters of the cube ``[-bound, bound]^3`` (slab method).

    ``origins``, ``dirs`` (R, 3) -> ``t_near``, ``t_far`` (R,), ``t_near >= 0``; a ray that misses
    the cube has ``t_near > t_far``.
    """
    if origins.shape != dirs.shape or origins.ndim != 2 or origins.shape[1] != 3:
        raise ValueError(f"origins and dirs must both be (R, 3), got {origins.shape}, {dirs.shape}")
    safe = torch.where(dirs.abs() < 1e-12, torch.full_like(dirs, 1e-12), dirs)
    inv = 1.0 / safe
    t0 = (-bound - origins) * inv
    t1 = (bound - origins) * inv
    t_near = torch.minimum(t0, t1).amax(dim=1).clamp_min(0.0)
    t_far = torch.maximum(t0, t1).amin(dim=1)
    return t_near, t_far


@torch.no_grad()
def sphere_trace(
    sdf_fn: TorchFn, origins: torch.Tensor, dirs: torch.Tensor, cfg: TraceConfig
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """March rays against ``sdf_fn``: (R, 3) origins and unit dirs -> ``t`` (R,), ``hit`` (R,)
    bool, number of SDF evaluations. ``t`` is ``inf`` where nothing was hit."""
    cfg.check()
    t_near, t_far = box_interval(origins, dirs, cfg.bound)
    t = t_near.clone()
    hit = torch.zeros(len(t), dtype=torch.bool, device=t.device)
    active = t_near <= t_far
    evaluations = 0
    for _ in range(cfg.max_steps):
        idx = torch.nonzero(active).reshape(-1)
        if len(idx) == 0:
            break
        for chunk in torch.split(idx, cfg.batch_rays):
            p = origins[chunk] + t[chunk, None] * dirs[chunk]
            s = sdf_fn(p).reshape(-1).float()
            evaluations += len(chunk)
            close = s.abs() < cfg.epsilon
            hit[chunk[close]] = True
            step = torch.where(close, torch.zeros_like(s), s * cfg.step_scale)
            t[chunk] = t[chunk] + step
            left = (t[chunk] > t_far[chunk]) | (t[chunk] < t_near[chunk] - cfg.epsilon)
            active[chunk] = ~close & ~left
    t = torch.where(hit, t, torch.full_like(t, float("inf")))
    return t, hit, evaluations


@torch.no_grad()
def sdf_normals(sdf_fn: TorchFn, points: torch.Tensor, eps: float) -> torch.Tensor:
    """Unit SDF gradients by central differences: (M, 3) -> (M, 3) (one call of 6 M points)."""
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (M, 3), got {tuple(points.shape)}")
    if len(points) == 0:
        return points.clone()
    offsets = torch.eye(3, dtype=points.dtype, device=points.device) * eps
    probe = torch.cat([points[:, None, :] + offsets, points[:, None, :] - offsets], dim=1)
    s = sdf_fn(probe.reshape(-1, 3)).reshape(len(points), 6).float()
    grad = (s[:, :3] - s[:, 3:]) / (2 * eps)
    return grad / grad.norm(dim=1, keepdim=True).clamp_min(1e-12)


def _chunked(fn: TorchFn, x: torch.Tensor, batch: int) -> torch.Tensor:
    return torch.cat([fn(c) for c in torch.split(x, batch)]) if len(x) else fn(x)


def camera_rays(camera: Camera, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Rays through every pixel centre, row-major: origins, unit dirs (H * W, 3) float64."""
    if width < 1 or height < 1:
        raise ValueError(f"width and height must be positive, got {width}x{height}")
    jj, ii = np.meshgrid(np.arange(width), np.arange(height))
    pix = np.stack([jj.ravel(), ii.ravel()], axis=1).astype(np.float64)
    return camera.rays(pix)


@torch.no_grad()
def trace_image(
    sdf_fn: TorchFn,
    camera: Camera,
    width: int,
    height: int,
    cfg: TraceConfig,
    device: str | torch.device = "cpu",
    normal_fn: TorchFn | None = None,
) -> Trace:
    """Sphere-trace every pixel of ``camera`` against ``sdf_fn`` (evaluated on ``device``).

    Normals are central differences of ``normal_fn`` (default ``sdf_fn``), e.g. an fp32
    version of a bf16 ``sdf_fn``.
    """
    cfg.check()
    o_np, d_np = camera_rays(camera, width, height)
    o = torch.as_tensor(o_np, dtype=torch.float32, device=device)
    d = torch.as_tensor(d_np, dtype=torch.float32, device=device)
    t, hit, evaluations = sphere_trace(sdf_fn, o, d, cfg)
    pts = o + torch.where(hit, t, torch.zeros_like(t))[:, None] * d
    normals = torch.full_like(pts, float("nan"))
    nfn = normal_fn or sdf_fn
    normals[hit] = _chunked(lambda p: sdf_normals(nfn, p, cfg.normal_eps), pts[hit], cfg.batch_rays)
    pts[~hit] = float("nan")
    hit_np = hit.cpu().numpy()
    depth = np.full(len(hit_np), np.inf)
    t_np = t.double().cpu().numpy()
    depth[hit_np] = t_np[hit_np] * (d_np[hit_np] @ np.asarray(camera.R, dtype=np.float64)[2])
    shape = (height, width)
    return Trace(
        depth=depth.reshape(shape),
        mask=hit_np.reshape(shape),
        points=pts.cpu().numpy().reshape(*shape, 3),
        normals=normals.cpu().numpy().reshape(*shape, 3),
        view=d_np.reshape(*shape, 3).astype(np.float32),
        steps=evaluations + 6 * int(hit_np.sum()),
    )


def blinn_phong(
    normals: np.ndarray, view: np.ndarray, light: np.ndarray, cfg: TraceConfig
) -> np.ndarray:
    """Blinn-Phong intensity ``ambient + diffuse max(n.l, 0) + specular max(n.h, 0)^shininess``.

    ``normals``, ``view`` (ray directions, camera to surface) (N, 3) unit, ``light`` (3,) unit
    direction towards the light -> (N,) float. ``h`` is the half vector of ``l`` and ``-view``.
    """
    n = np.asarray(normals, dtype=np.float64)
    v = -np.asarray(view, dtype=np.float64)
    if n.shape != v.shape or n.ndim != 2 or n.shape[1] != 3:
        raise ValueError(f"normals and view must both be (N, 3), got {n.shape}, {v.shape}")
    light = np.asarray(light, dtype=np.float64).reshape(3)
    light = light / np.linalg.norm(light)
    h = light + v
    h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
    diff = np.clip(n @ light, 0.0, None)
    spec = np.clip(np.sum(n * h, axis=1), 0.0, None) ** cfg.shininess
    spec = np.where(diff > 0, spec, 0.0)
    return cfg.ambient + cfg.diffuse * diff + cfg.specular * spec


def world_light(camera: Camera, cfg: TraceConfig) -> np.ndarray:
    """``cfg.light`` (camera coordinates, towards the light) in world coordinates, unit (3,)."""
    lc = np.asarray(cfg.light, dtype=np.float64)
    lw = np.asarray(camera.R, dtype=np.float64).T @ lc
    return lw / np.linalg.norm(lw)


def shade_geometry(
    trace: Trace, camera: Camera, cfg: TraceConfig, background: float = 1.0
) -> np.ndarray:
    """Grey Blinn-Phong render of a trace -> (H, W, 3) float32 in [0, 1]."""
    img = np.full((*trace.mask.shape, 3), background, dtype=np.float32)
    m = trace.mask
    if m.any():
        inten = blinn_phong(trace.normals[m], trace.view[m], world_light(camera, cfg), cfg)
        img[m] = np.clip(cfg.albedo * inten, 0.0, 1.0)[:, None]
    return img


@torch.no_grad()
def shade_color(
    trace: Trace,
    color_fn: TorchFn,
    cfg: TraceConfig,
    device: str | torch.device = "cpu",
    background: float = 1.0,
) -> np.ndarray:
    """Colour render of a trace: ``clip(color_fn(hit points), 0, 1) ** gamma`` -> (H, W, 3)."""
    img = np.full((*trace.mask.shape, 3), background, dtype=np.float32)
    m = trace.mask
    if m.any():
        pts = torch.as_tensor(trace.points[m], dtype=torch.float32, device=device)
        rgb = _chunked(color_fn, pts, cfg.batch_rays).float().clamp(0, 1).cpu().numpy()
        img[m] = rgb**cfg.gamma
    return img


def model_torch_fns(model, z_geo: torch.Tensor, z_col: torch.Tensor | None = None, autocast=False):
    """Torch callables of an ``I3DMM`` with one scan's codes, on the model's device.

    ``z_geo`` (Dg,), ``z_col`` (Dc,) or None. Returns ``(sdf_fn, color_fn)``: (M, 3) -> (M,) and
    (M, 3) -> (M, 3) (colour clamped to [0, 1]; None without ``z_col``), float32 outputs.
    ``autocast`` runs the networks in bf16 (several times faster on CPUs with AMX and on GPUs;
    use an fp32 ``sdf_fn`` for the normals, see :func:`trace_image`).
    """
    param = next(model.parameters())
    zg = torch.as_tensor(z_geo, dtype=torch.float32, device=param.device).reshape(1, -1)
    zc = None
    if z_col is not None:
        zc = torch.as_tensor(z_col, dtype=torch.float32, device=param.device).reshape(1, -1)

    def _ctx():
        return autocast_ctx(param.device, bool(autocast))

    @torch.no_grad()
    def sdf_fn(x: torch.Tensor) -> torch.Tensor:
        xb = x.to(param.device, torch.float32)[None]
        with _ctx():
            return model.reference_sdf(xb + model.deform(xb, zg))[0].float()

    @torch.no_grad()
    def color_fn(x: torch.Tensor) -> torch.Tensor:
        xb = x.to(param.device, torch.float32)[None]
        with _ctx():
            return model.color(xb + model.deform(xb, zg), zc)[0].float().clamp(0, 1)

    return sdf_fn, (color_fn if zc is not None else None)


def orbit_camera(
    yaw_deg: float = 0.0,
    pitch_deg: float = 0.0,
    distance: float = 4.0,
    fov_deg: float = 30.0,
    width: int = 128,
    height: int = 128,
) -> Camera:
    """A camera looking at the model-frame origin from ``distance`` along +z (the face
    direction), turned by ``yaw_deg`` about y (positive: towards the subject's left, +x) and
    ``pitch_deg`` about x (positive: from above); y is up in the image."""
    from i3dmm.render import look_at_camera

    if distance <= 0:
        raise ValueError(f"distance must be > 0, got {distance}")
    yaw, pitch = np.radians(yaw_deg), np.radians(pitch_deg)
    eye = distance * np.array(
        [np.sin(yaw) * np.cos(pitch), np.sin(pitch), np.cos(yaw) * np.cos(pitch)]
    )
    return look_at_camera(eye, np.zeros(3), np.array([0.0, 1.0, 0.0]), fov_deg, width, height)


def render_views(
    sdf_fn: TorchFn,
    color_fn: TorchFn | None,
    camera: Camera,
    width: int,
    height: int,
    cfg: TraceConfig,
    device: str | torch.device = "cpu",
    normal_fn: TorchFn | None = None,
) -> tuple[np.ndarray, np.ndarray | None, Trace]:
    """Geometry (Blinn-Phong) and colour (gamma) renders, (H, W, 3) float32, and the trace."""
    trace = trace_image(sdf_fn, camera, width, height, cfg, device, normal_fn)
    geo = shade_geometry(trace, camera, cfg)
    col = None if color_fn is None else shade_color(trace, color_fn, cfg, device)
    return geo, col, trace

"""Mesh extraction from an SDF: dense or coarse-to-fine marching cubes, colours, frame mapping.

The grid covers the cube ``[-bound, bound]^3`` with ``resolution`` cells per axis, i.e.
``resolution + 1`` sample points per axis (so ``resolution = 256`` has a voxel of
``2 * bound / 256``). The coarse-to-fine evaluator starts on a grid with
``coarse_resolution`` cells and halves the spacing until it reaches ``resolution``; at each
level it only evaluates the new points inside cells that may hold the zero level, i.e. cells
whose corners change sign or come within ``band`` cell diagonals of zero (an exact SDF changes by
at most one diagonal across a cell, so ``band >= 1`` finds every surface cell; the margin above 1
absorbs the network not being an exact SDF). A network trained on SDFs clamped at ``t`` only
knows that a point is at least ``t`` away, so levels whose threshold exceeds ``sdf_clamp`` refine
everything: the savings come from the finer levels, where the work is. Points outside the
flagged cells are filled by trilinear interpolation from the coarser level: they keep the sign
of their cell, so marching cubes puts no triangles there, and the mesh equals the dense grid's.

An SDF is any callable ``sdf_fn(points) -> values`` taking ``(M, 3)`` float32 numpy points in
the model frame and returning ``(M,)`` signed distances (negative inside).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from i3dmm.geometry.pieces import largest_piece

SdfFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class ExtractConfig:
    """Mesh extraction settings (section ``extract`` of the config)."""

    #: Grid cells per axis over ``[-bound, bound]`` (paper: 256).
    resolution: int = 128
    #: Cells per axis of the first, dense level of the coarse-to-fine evaluator; must divide
    #: ``resolution`` by a power of two. Equal to ``resolution`` means the dense grid.
    coarse_resolution: int = 32
    #: Half side of the extraction cube in model units (the model frame fits [-1, 1]^3).
    bound: float = 1.0
    #: A cell is refined if a corner is within ``band`` cell diagonals of the zero level.
    band: float = 1.5
    #: Distance (model units) beyond which the SDF is not metric (the training clamp t: the
    #: network only learns that such points are at least t away). Where ``band`` cell
    #: diagonals exceed it, a level refines the cells with a corner nearer than it, and every
    #: cell where it is less than one cell diagonal; 0 = an exact SDF
    #: (analytic shapes); None = the clamp the model was trained with (``train.clamp_mm`` in
    #: that model's frame, recorded in its checkpoint), resolved by :func:`extract_model_mesh`.
    sdf_clamp: float | None = None
    #: Keep only the connected piece with the most faces (ours, not the paper's: a network's
    #: SDF can put small floating pieces where training heads end, e.g. under the neck cut).
    largest_component: bool = False
    #: Points per network call.
    batch_points: int = 65536
    #: bf16 autocast for the network passes where the device runs bf16 natively (training's
    #: "auto"); fp32 elsewhere and when false.
    autocast: bool = True

    def check(self) -> None:
        if self.resolution < 2:
            raise ValueError(f"extract.resolution must be >= 2, got {self.resolution}")
        ratio = self.resolution / self.coarse_resolution
        if self.coarse_resolution < 1 or ratio != int(ratio) or int(ratio) & (int(ratio) - 1) != 0:
            raise ValueError(
                "extract.coarse_resolution must divide extract.resolution by a power of two, "
                f"got {self.coarse_resolution} and {self.resolution}"
            )
        if self.bound <= 0:
            raise ValueError(f"extract.bound must be > 0, got {self.bound}")
        if self.band < 1.0:
            raise ValueError(f"extract.band must be >= 1 (one cell diagonal), got {self.band}")
        if self.sdf_clamp is not None and self.sdf_clamp < 0:
            raise ValueError(f"extract.sdf_clamp must be >= 0, got {self.sdf_clamp}")
        if self.batch_points < 1:
            raise ValueError(f"extract.batch_points must be >= 1, got {self.batch_points}")


@dataclass(frozen=True)
class GridStats:
    """What an SDF grid evaluation cost."""

    evaluations: int  #: number of points given to the SDF
    calls: int  #: number of SDF calls (batches)
    grid_points: int  #: points of the full fine grid, (resolution + 1)^3


def grid_axis(resolution: int, bound: float) -> np.ndarray:
    """The ``resolution + 1`` sample coordinates of one axis, float64."""
    return np.linspace(-bound, bound, resolution + 1)


def _evaluate(sdf_fn: SdfFn, points: np.ndarray, batch: int) -> tuple[np.ndarray, int]:
    """``sdf_fn`` on ``(M, 3)`` points in batches -> ``(M,)`` float32 and the call count."""
    out = np.empty(len(points), dtype=np.float32)
    calls = 0
    for start in range(0, len(points), batch):
        chunk = np.ascontiguousarray(points[start : start + batch], dtype=np.float32)
        values = np.asarray(sdf_fn(chunk), dtype=np.float32).reshape(-1)
        if values.shape != (len(chunk),):
            raise ValueError(f"sdf_fn returned {values.shape[0]} values for {len(chunk)} points")
        out[start : start + batch] = values
        calls += 1
    return out, calls


def _points_at(index: np.ndarray, stride: int, axis: np.ndarray) -> np.ndarray:
    """(M, 3) integer indices on a stride-``stride`` sub-grid -> (M, 3) coordinates."""
    return axis[index * stride]


def dense_grid(sdf_fn: SdfFn, cfg: ExtractConfig) -> tuple[np.ndarray, GridStats]:
    """Evaluate ``sdf_fn`` at every grid point -> ``(R+1, R+1, R+1)`` float32 and stats."""
    r = cfg.resolution
    axis = grid_axis(r, cfg.bound)
    idx = np.stack(np.meshgrid(*(np.arange(r + 1),) * 3, indexing="ij"), -1).reshape(-1, 3)
    values, calls = _evaluate(sdf_fn, _points_at(idx, 1, axis), cfg.batch_points)
    n = (r + 1) ** 3
    return values.reshape(r + 1, r + 1, r + 1), GridStats(n, calls, n)


def _upsample2(v: np.ndarray) -> np.ndarray:
    """Trilinear upsampling of an ``(n+1)^3`` grid to ``(2n+1)^3`` (old points kept exactly)."""
    for ax in range(3):
        v = np.moveaxis(v, ax, 0)
        out = np.empty((2 * v.shape[0] - 1,) + v.shape[1:], dtype=v.dtype)
        out[::2] = v
        out[1::2] = 0.5 * (v[:-1] + v[1:])
        v = np.moveaxis(out, 0, ax)
    return v


def _surface_cells(v: np.ndarray, threshold: float) -> np.ndarray:
    """Cells of an ``(n+1)^3`` grid that may hold the zero level -> ``(n, n, n)`` bool."""
    corners = [
        v[a : a + v.shape[0] - 1, b : b + v.shape[1] - 1, c : c + v.shape[2] - 1]
        for a in (0, 1)
        for b in (0, 1)
        for c in (0, 1)
    ]
    lo = np.minimum.reduce(corners)
    hi = np.maximum.reduce(corners)
    near = np.minimum.reduce([np.abs(c) for c in corners]) < threshold
    return ((lo <= 0) & (hi >= 0)) | near


def sparse_grid(sdf_fn: SdfFn, cfg: ExtractConfig) -> tuple[np.ndarray, GridStats]:
    """Coarse-to-fine evaluation: the dense grid's values wherever the surface can be.

    Returns the ``(R+1, R+1, R+1)`` float32 grid (interpolated away from the surface) and stats.
    """
    r, c = cfg.resolution, cfg.coarse_resolution
    if cfg.sdf_clamp is None and c < r:
        raise ValueError("extract.sdf_clamp is None: give the SDF's clamp (0 = exact SDF)")
    axis = grid_axis(r, cfg.bound)
    stride = r // c
    idx = np.stack(np.meshgrid(*(np.arange(c + 1),) * 3, indexing="ij"), -1).reshape(-1, 3)
    values, calls = _evaluate(sdf_fn, _points_at(idx, stride, axis), cfg.batch_points)
    evaluations = len(idx)
    v = values.reshape(c + 1, c + 1, c + 1)
    voxel = 2.0 * cfg.bound / r
    while stride > 1:
        n = v.shape[0] - 1
        diagonal = math.sqrt(3.0) * stride * voxel
        threshold = cfg.band * diagonal
        if 0 < cfg.sdf_clamp < threshold:
            # Values beyond the clamp only say "at least the clamp away": refine up to it,
            # while it is at least one cell diagonal; below that they say nothing here.
            threshold = cfg.sdf_clamp if cfg.sdf_clamp >= diagonal else math.inf
        cells = _surface_cells(v, threshold)
        # Points of the next (half-stride) grid inside flagged cells: 3x3x3 per cell.
        want = np.zeros((2 * n + 1,) * 3, dtype=bool)
        for a in range(3):
            for b in range(3):
                for d in range(3):
                    want[a : a + 2 * n : 2, b : b + 2 * n : 2, d : d + 2 * n : 2] |= cells
        want[::2, ::2, ::2] = False  # already known from this level
        fine = _upsample2(v)
        stride //= 2
        todo = np.argwhere(want)
        if len(todo):
            new, k = _evaluate(sdf_fn, _points_at(todo, stride, axis), cfg.batch_points)
            fine[todo[:, 0], todo[:, 1], todo[:, 2]] = new
            calls += k
            evaluations += len(todo)
        v = fine
    return v.astype(np.float32), GridStats(evaluations, calls, (r + 1) ** 3)


def marching_cubes(values: np.ndarray, bound: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Zero level of an ``(R+1)^3`` SDF grid over ``[-bound, bound]^3``.

    Returns vertices ``(V, 3)`` float32 in the grid's frame and faces ``(F, 3)`` int64,
    oriented with outward normals (SDF negative inside). Raises ``ValueError`` if the grid has
    no zero crossing.
    """
    from skimage import measure

    values = np.asarray(values)
    if values.ndim != 3 or len(set(values.shape)) != 1 or values.shape[0] < 2:
        raise ValueError(f"values must be a cubic (R+1)^3 grid, got shape {values.shape}")
    if not (values.min() < 0.0 < values.max()):
        raise ValueError("values has no zero crossing (no surface inside the grid)")
    r = values.shape[0] - 1
    spacing = 2.0 * bound / r
    verts, faces, _, _ = measure.marching_cubes(
        values, level=0.0, spacing=(spacing,) * 3, gradient_direction="descent"
    )
    return (verts - bound).astype(np.float32), faces.astype(np.int64)


def extract_mesh(sdf_fn: SdfFn, cfg: ExtractConfig, dense: bool = False):
    """SDF -> mesh: ``(vertices (V, 3) float32, faces (F, 3) int64, GridStats)``.

    ``dense`` evaluates every grid point (the reference the coarse-to-fine grid must match).
    """
    values, stats = (dense_grid if dense else sparse_grid)(sdf_fn, cfg)
    verts, faces = marching_cubes(values, cfg.bound)
    if cfg.largest_component:
        verts, faces = largest_piece(verts, faces)
    return verts, faces, stats


def model_fns(model, z_geo, z_col, device: str = "cpu", autocast: bool = False):
    """Numpy callables around an ``I3DMM`` and one scan's latents.

    ``z_geo`` (D_geo,) and ``z_col`` (D_col,) tensors. Returns ``(sdf_fn, color_fn)``:
    ``sdf_fn((M, 3)) -> (M,)`` is ``RefNet(x + DeformNet(x, z_geo))`` and
    ``color_fn((M, 3)) -> (M, 3)`` in [0, 1] is ``ColorNet(x + delta, z_col)``.
    """
    import torch

    from i3dmm.model.precision import autocast as autocast_ctx

    zg = torch.as_tensor(z_geo, dtype=torch.float32, device=device).reshape(1, -1)
    zc = torch.as_tensor(z_col, dtype=torch.float32, device=device).reshape(1, -1)
    model = model.to(device).eval()

    def _ctx():
        return autocast_ctx(device, autocast)

    def _x(points: np.ndarray):
        return torch.as_tensor(points, dtype=torch.float32, device=device).reshape(1, -1, 3)

    @torch.no_grad()
    def sdf_fn(points: np.ndarray) -> np.ndarray:
        x = _x(points)
        with _ctx():
            delta = model.deform(x, zg)
            s = model.reference_sdf(x + delta)
        return s.float().reshape(-1).cpu().numpy()

    @torch.no_grad()
    def color_fn(points: np.ndarray) -> np.ndarray:
        x = _x(points)
        with _ctx():
            delta = model.deform(x, zg)
            rgb = model.color(x + delta, zc)
        return rgb.float().reshape(-1, 3).clamp(0, 1).cpu().numpy()

    return sdf_fn, color_fn


def vertex_colors(
    color_fn: Callable[[np.ndarray], np.ndarray], verts: np.ndarray, batch: int = 65536
) -> np.ndarray:
    """Colours at vertices ``(V, 3)`` -> ``(V, 3)`` uint8 RGB (``color_fn`` returns [0, 1])."""
    verts = np.asarray(verts, dtype=np.float32)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"verts must be (V, 3), got {verts.shape}")
    out = np.empty((len(verts), 3), dtype=np.float32)
    for start in range(0, len(verts), batch):
        out[start : start + batch] = np.asarray(color_fn(verts[start : start + batch]))
    return (np.clip(out, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def similarity_scale(matrix: np.ndarray) -> float:
    """Uniform scale of a 4x4 similarity transform (cube root of the linear part's det)."""
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.shape != (4, 4):
        raise ValueError(f"matrix must be 4x4, got {matrix.shape}")
    det = np.linalg.det(matrix[:3, :3])
    if det <= 0:
        raise ValueError("matrix must be an orientation-preserving similarity (det > 0)")
    return float(np.cbrt(det))


def model_to_scan_mm(verts: np.ndarray, matrix: np.ndarray, mm_per_unit: float) -> np.ndarray:
    """Model-frame points ``(V, 3)`` -> the scan's own frame, in millimetres ``(V, 3)``.

    ``matrix`` (4x4) maps raw mesh coordinates to the model frame and ``mm_per_unit`` is
    millimetres per model unit (both from ``transform.json``); a raw unit is therefore
    ``mm_per_unit * scale(matrix)`` millimetres.
    """
    verts = np.asarray(verts, dtype=np.float64)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"verts must be (V, 3), got {verts.shape}")
    if not mm_per_unit > 0:
        raise ValueError(f"mm_per_unit must be > 0, got {mm_per_unit}")
    matrix = np.asarray(matrix, dtype=np.float64)
    raw_mm = mm_per_unit * similarity_scale(matrix)
    inv = np.linalg.inv(matrix)
    raw = verts @ inv[:3, :3].T + inv[:3, 3]
    return raw * raw_mm


def colored_mesh(verts: np.ndarray, faces: np.ndarray, colors: np.ndarray | None = None):
    """A ``trimesh.Trimesh`` (not processed: vertex order kept) with optional (V, 3) uint8
    vertex colours."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(verts), np.asarray(faces), process=False)
    if colors is not None:
        rgba = np.concatenate(
            [np.asarray(colors, np.uint8), np.full((len(verts), 1), 255, np.uint8)], axis=1
        )
        mesh.visual.vertex_colors = rgba
    return mesh


def with_model_clamp(cfg: ExtractConfig, model) -> ExtractConfig:
    """``cfg`` with ``sdf_clamp`` None replaced by the clamp ``model`` was trained with (left
    None for a model that records none: only a dense grid can extract it then)."""
    clamp = getattr(model, "trained_clamp", None)
    if cfg.sdf_clamp is not None or clamp is None:
        return cfg
    return dataclasses.replace(cfg, sdf_clamp=float(clamp))


def extract_model_mesh(model, z_geo, z_col, cfg: ExtractConfig, device: str = "cpu"):
    """Coarse-to-fine mesh of a model at codes ``z_geo`` (D_geo,), ``z_col`` (D_col,), with
    ColorNet vertex colours, in the model frame -> (``trimesh.Trimesh``, :class:`GridStats`).
    ``cfg.sdf_clamp`` None takes the model's ``trained_clamp``."""
    cfg = with_model_clamp(cfg, model)
    sdf_fn, color_fn = model_fns(model, z_geo, z_col, device=device, autocast=cfg.autocast)
    verts, faces, stats = extract_mesh(sdf_fn, cfg)
    colors = vertex_colors(color_fn, verts, cfg.batch_points)
    return colored_mesh(verts, faces, colors), stats


def to_scan_frame(mesh, transform: dict):
    """A model-frame mesh -> the scan's own frame in millimetres (``transform.json`` dict with
    ``matrix`` and ``mm_per_unit``); colours kept. Returns a new ``trimesh.Trimesh``."""
    if "matrix" not in transform or "mm_per_unit" not in transform:
        raise ValueError("transform must hold 'matrix' and 'mm_per_unit'")
    verts = model_to_scan_mm(mesh.vertices, transform["matrix"], float(transform["mm_per_unit"]))
    colors = None
    if mesh.visual.kind == "vertex":
        colors = np.asarray(mesh.visual.vertex_colors)[:, :3]
    return colored_mesh(verts, mesh.faces, colors)

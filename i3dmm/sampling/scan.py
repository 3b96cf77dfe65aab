"""One head's samples: the checks a preprocessed head must pass, and the file-level step of the
sample rule (read the head, landmarks, transform and texture; sample; write the npz)."""

from __future__ import annotations

import numpy as np

from i3dmm.contract import (
    ALL_LANDMARKS,
    ScanError,
)
from i3dmm.geometry.colors import GREY, mesh_color_source, texture_file_source
from i3dmm.geometry.pieces import edge_uses
from i3dmm.io.meshes import MeshArrays
from i3dmm.sampling.points import (
    KIND_CUBE,
    KIND_LANDMARK,
    KIND_UNIFORM,
    SamplingConfig,
    generate_samples,
    scan_seed,
)


def sample_scan(
    mesh,
    landmarks: np.ndarray,
    cfg: SamplingConfig,
    scan: str,
    mm_per_unit: float,
    nthreads: int = 0,
    face_texture: dict | None = None,
) -> dict[str, np.ndarray]:
    """Samples of one preprocessed head (``trimesh.Trimesh``, model frame of ``mm_per_unit``
    mm per unit), see :func:`generate_samples`; colours from its texture file ``face_texture``
    where given (:func:`~i3dmm.geometry.colors.mesh_color_source`). Raises
    :class:`~i3dmm.contract.ScanError` for an open mesh or unusable landmarks."""
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.shape != (len(ALL_LANDMARKS), 3):
        raise ScanError(scan, f"landmarks must have shape (16, 3), got {lm.shape}")
    if cfg.require_watertight and not _is_closed(mesh):
        raise ScanError(scan, "head mesh is not watertight: the signed distance is undefined")
    rng = np.random.default_rng(scan_seed(cfg.seed, scan))
    try:
        return generate_samples(
            np.asarray(mesh.vertices),
            np.asarray(mesh.faces),
            lm,
            cfg,
            rng,
            _color_source(mesh, face_texture)
            or {"vertex_colors": np.full((len(mesh.vertices), 3), GREY)},
            mm_per_unit,
            nthreads=nthreads,
        )
    except ValueError as exc:
        raise ScanError(scan, str(exc)) from exc


def _color_source(mesh, face_texture: dict | None) -> dict[str, np.ndarray] | None:
    """:func:`~i3dmm.geometry.colors.mesh_color_source` of a ``trimesh.Trimesh`` or of
    :class:`~i3dmm.io.MeshArrays` (vertex colours only)."""
    if not isinstance(mesh, MeshArrays):
        return mesh_color_source(mesh, face_texture)
    textured = None if face_texture is None else texture_file_source(face_texture, mesh.colors)
    return textured or (None if mesh.colors is None else {"vertex_colors": mesh.colors})


def _is_closed(mesh) -> bool:
    """Every edge shared by exactly two faces: as the faces index the vertices (a surface that
    touches itself at split non-manifold vertices, i.e. at coincident copies, still bounds a
    solid), or after merging coincident vertices (UV seams)."""
    faces = np.asarray(mesh.faces)
    if _edges_paired(faces):
        return True
    _, inverse = np.unique(np.round(np.asarray(mesh.vertices), 9), axis=0, return_inverse=True)
    return _edges_paired(inverse.reshape(-1)[faces])


def _edges_paired(faces: np.ndarray) -> bool:
    """Every edge of ``faces`` (F, 3) shared by exactly two of them."""
    return bool((edge_uses(faces)[1] == 2).all())


def inside_cube(samples: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], int]:
    """The samples (arrays of N rows, ``points`` (N, 3) model units) inside [-1, 1]^3, and
    how many were left out: a test head larger than the cube is fitted on the part inside it
    (a head inside the cube keeps all its samples, also those the sampling spread beyond)."""
    keep = np.all(np.abs(samples["points"]) <= 1.0, axis=1)
    n = len(keep)
    if keep.all():
        return samples, 0
    out = {k: (a[keep] if np.ndim(a) and len(a) == n else a) for k, a in samples.items()}
    return out, int(n - keep.sum())


def run_sample(
    scan: str,
    head_path,
    landmarks_path,
    transform_path,
    cfg: SamplingConfig,
    out,
    nthreads: int = 0,
    texture_path=None,
):
    """Read a preprocessed head, its landmarks, its transform (``mm_per_unit``) and
    (``texture_path``) its texture file, sample,
    write ``out`` (npz); returns a summary dict (counts per kind, inside share, seconds,
    samples/s) for the log."""
    import logging
    import time

    from i3dmm import io

    log = logging.getLogger("i3dmm.sampling")
    mesh = io.read_mesh_arrays(head_path, scan)
    try:
        landmarks = io.read_landmarks(landmarks_path)
    except (ValueError, TypeError) as exc:
        raise ScanError(scan, f"landmarks file {str(landmarks_path)!r}: {exc}") from exc
    mm_per_unit = io.read_json(transform_path).get("mm_per_unit")
    if not isinstance(mm_per_unit, int | float) or not mm_per_unit > 0:
        raise ScanError(scan, f"transform {str(transform_path)!r}: no positive mm_per_unit")
    from i3dmm.geometry.open3d_import import open3d

    open3d()  # imported here so that the logged rate excludes it

    t0 = time.perf_counter()
    texture = io.read_texture(texture_path)
    samples = sample_scan(
        mesh, landmarks, cfg, scan, float(mm_per_unit), nthreads=nthreads, face_texture=texture
    )
    seconds = time.perf_counter() - t0
    if np.abs(mesh.vertices).max() > 1.0:  # a test head larger than the cube
        samples, dropped = inside_cube(samples)
        log.warning("%s: %d samples outside the unit cube left out", scan, dropped)
    io.write_npz(out, **samples)
    counts = np.bincount(samples["kind"], minlength=3)
    summary = {
        "scan": scan,
        "faces": len(mesh.faces),
        "uniform": int(counts[KIND_UNIFORM]),
        "landmark": int(counts[KIND_LANDMARK]),
        "cube": int(counts[KIND_CUBE]),
        "inside_share": float(np.mean(samples["sdf"] < 0)),
        "seconds": seconds,
        "samples_per_s": len(samples["sdf"]) / seconds,
    }
    log.info("%s", summary)
    return summary

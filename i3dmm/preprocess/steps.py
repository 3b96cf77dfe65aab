"""The preprocessing chain as file-level steps: lift -> crop -> align/register -> close.

Each ``run_*`` function is what one workflow rule does: read its inputs through
:mod:`i3dmm.io`, call the pure functions of :mod:`i3dmm.preprocess.landmarks`,
:mod:`i3dmm.preprocess.crop`, :mod:`i3dmm.preprocess.align` and :mod:`i3dmm.preprocess.closing`,
and write its outputs. Stage configuration is :class:`i3dmm.preprocess.config.PreprocessConfig`
(section ``preprocess``) and :class:`i3dmm.preprocess.landmarks.LandmarkConfig` (``landmarks``).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from i3dmm import io
from i3dmm.contract import ALL_LANDMARKS, CHIN, UNITS_TO_MM, ScanError, nan_points
from i3dmm.geometry.colors import (
    GREY,
    face_tex_coords,
    texture_image,
    transfer_face_tex_coords,
    vertex_colors,
)
from i3dmm.geometry.nearest import rms_distance
from i3dmm.geometry.transforms import apply
from i3dmm.preprocess.align import (
    AlignConfig,
    align_scans,
    dataset_scale,
    keep_previous,
    register_face,
)
from i3dmm.preprocess.closing import CloseConfig, close_head_report
from i3dmm.preprocess.config import PreprocessConfig
from i3dmm.preprocess.crop import CropConfig, below_chin, crop_bust
from i3dmm.preprocess.icp import FacePatch, refine_register, rigid_face_patch
from i3dmm.preprocess.landmarks import LandmarkConfig, detect_face_2d, lift_landmarks

__all__ = ["PreprocessConfig", "run_lift", "run_crop", "run_align", "run_register", "run_close"]

if TYPE_CHECKING:
    import trimesh

log = logging.getLogger(__name__)
PathLike = str | os.PathLike


def run_lift(*, scan: str, mesh_path: PathLike, landmarks_path: PathLike, cfg: LandmarkConfig, out):
    """Raw mesh + landmarks JSON -> ``results/landmarks/{scan}.json`` (16 landmarks, mm)."""
    raw = io.read_raw_landmarks(scan, landmarks_path)
    mesh = io.load_mesh(mesh_path, scan)
    detected = None
    mode = "face_3d" if raw.face_3d is not None else "face_2d"
    if raw.face_3d is None and raw.face_2d is None:
        mode = "detect"
        detected = detect_face_2d(scan, io.read_image(raw.image), cfg.detector_upsample)
    lm = lift_landmarks(scan, mesh.vertices, mesh.faces, raw, cfg, detected)
    io.write_json(
        out,
        {
            "scan": scan,
            "units": "mm",
            "landmarks": lm,
            "names": list(ALL_LANDMARKS),
            "mesh_units": raw.units,
            "source": mode,
        },
    )
    log.info("%s: lifted landmarks (%s)", scan, mode)
    return lm


def read_lifted(scan: str, path: PathLike) -> tuple[np.ndarray, float]:
    """A lifted landmarks JSON -> ((16, 3) mm, NaN rows), mm per raw mesh unit)."""
    data = io.read_json(path)
    lm = nan_points(data["landmarks"])
    if lm.shape != (16, 3):
        raise ScanError(scan, f"lifted landmarks have shape {lm.shape}, expected (16, 3)")
    return lm, UNITS_TO_MM[data.get("mesh_units", "mm")]


@dataclass(frozen=True)
class CropInput:
    """What :func:`i3dmm.preprocess.crop.crop_bust` takes, for one raw scan: the raw mesh
    (kept for its texture), its vertices (V, 3) and faces (F, 3) with duplicate vertices merged,
    their RGB (V, 3) uint8, the 8 face landmarks (8, 3) in mesh units, mm per mesh unit and
    the mesh's texture image (H, W, 3) uint8 (None: untextured, or not asked for)."""

    mesh: trimesh.Trimesh
    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    face: np.ndarray
    unit_mm: float
    texture: np.ndarray | None = None


def load_crop_input(
    scan: str, mesh_path: PathLike, lifted_path: PathLike, colors: bool = True
) -> CropInput:
    """Raw mesh + lifted landmarks JSON -> :class:`CropInput`; ``colors=False`` sets every
    vertex colour to 0 instead of sampling the texture, for callers that keep only geometry."""
    from i3dmm.preprocess.closing import merge_duplicates

    mesh = io.load_mesh(mesh_path, scan)
    lm, unit_mm = read_lifted(scan, lifted_path)
    texture = texture_image(mesh) if colors else None  # decoded once: an 8k one is 0.2 GB
    rgb = (
        vertex_colors(mesh, grey=GREY, texture=texture)
        if colors
        else np.zeros(mesh.vertices.shape, np.uint8)
    )
    v, f, c = merge_duplicates(mesh.vertices, mesh.faces, rgb, 1e-4 / unit_mm)
    return CropInput(mesh, v, f, c, lm[:8] / unit_mm, unit_mm, texture)


def run_crop(
    *,
    scan: str,
    mesh_path: PathLike,
    lifted_path: PathLike,
    cfg: CropConfig,
    out,
    out_texture: PathLike | None = None,
):
    """Raw mesh + lifted landmarks -> ``results/cropped/{scan}.ply`` (raw units, RGB at the
    vertices) and, with ``out_texture``, its texture file (:func:`i3dmm.io.write_texture`)."""
    import trimesh

    raw = load_crop_input(scan, mesh_path, lifted_path)
    mesh, face, unit_mm = raw.mesh, raw.face, raw.unit_mm
    v, f, c, cut = crop_bust(scan, raw.vertices, raw.faces, raw.colors, face, cfg, unit_mm)
    out_mesh = trimesh.Trimesh(vertices=v, faces=f, vertex_colors=c, process=False)
    io.write_mesh(out, out_mesh)
    if out_texture is not None:
        tex = face_tex_coords(mesh)
        if tex is not None:
            tex = transfer_face_tex_coords(mesh.vertices, mesh.faces, tex, v, f, 1e-3 / unit_mm)
        io.write_texture(out_texture, tex, raw.texture, len(f))
    depth = below_chin(v, face) * unit_mm  # (V,) mm below the chin, head up axis
    height, end = float(np.ptp(depth)), float(depth.max())
    neck = (
        "no neck section found"
        if cut is None
        else f"neck cut {cut.level:.0f} mm below the chin, half width "
        f"{cut.half_width * unit_mm:.0f} mm, back {cut.back * unit_mm:.0f} mm, front "
        f"{cut.front * unit_mm:.0f} mm"
    )
    log.info(
        "%s: cropped %d -> %d vertices, %.0f mm high (head up axis), ending %.0f mm below the "
        "chin, %s",
        scan,
        len(mesh.vertices),
        len(v),
        height,
        end,
        neck,
    )
    return out_mesh


def _scale_matrix(s: float) -> np.ndarray:
    return np.diag([s, s, s, 1.0])


def _record(scan: str, T_mm: np.ndarray, unit_mm: float, mm_per_unit: float) -> dict:
    """Per-scan alignment record: raw mesh coordinates -> canonical mm (4x4), scales."""
    return {
        "scan": scan,
        "matrix": (T_mm @ _scale_matrix(unit_mm)).tolist(),
        "mesh_unit_mm": unit_mm,
        "mm_per_unit": mm_per_unit,
    }


def _write_record(path: PathLike, new: dict, lm_raw: np.ndarray, cfg: AlignConfig) -> bool:
    """Write ``new``, or the file's previous record if within tolerance; True if kept."""
    old = io.read_json(path) if os.path.exists(path) else None
    rec, kept = keep_previous(old, new, lm_raw[np.all(np.isfinite(lm_raw), axis=1)], cfg)
    io.write_json(path, rec)
    return kept


def _face_patch(scan: str, mesh, lm_mm: np.ndarray, unit_mm: float, cfg: AlignConfig):
    """The rigid face patch of a cropped mesh (raw units) in raw mm, or None (no refinement)."""
    if cfg.refine == "none":
        return None
    try:
        return rigid_face_patch(mesh.vertices * unit_mm, mesh.vertex_normals, lm_mm[:8], cfg)
    except ValueError as exc:
        raise ScanError(scan, f"alignment refinement: {exc}") from exc


def _write_patches(path: PathLike, scans: list[str], patches: list[FacePatch | None]) -> None:
    """The training scans' face patches (canonical mm) for the registration of test scans."""
    kept = [(s, p) for s, p in zip(scans, patches, strict=True) if p is not None]
    have = [p for _, p in kept]
    sizes = [len(p.points) for p in have]
    io.write_npz(
        path,
        scans=np.array([s for s, _ in kept], dtype=str),
        offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        points=np.concatenate([p.points for p in have]) if have else np.zeros((0, 3)),
        normals=np.concatenate([p.normals for p in have]) if have else np.zeros((0, 3)),
    )


def _read_patches(path: PathLike) -> list[FacePatch]:
    d = io.read_npz(path)
    o = d["offsets"]
    return [
        FacePatch(d["points"][a:b], d["normals"][a:b]) for a, b in zip(o[:-1], o[1:], strict=True)
    ]


def _mean_visible(points: np.ndarray) -> np.ndarray:
    """Mean over scans of (n, K, 3) points with NaN rows (covered ears) -> (K, 3), NaN where
    no scan sees the point."""
    seen = np.isfinite(points).all(axis=2)
    total = np.where(seen[..., None], points, 0.0).sum(axis=0)
    count = seen.sum(axis=0)[:, None]
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _without_failed(scans, lifted_paths, cropped_paths, outs):
    """The scans whose landmarks and crop are not empty placeholders (a failed training scan,
    :mod:`i3dmm.preprocess.failures`); the others' records become placeholders too."""
    from i3dmm.preprocess.failures import failed_upstream, write_placeholders

    failed = [failed_upstream([a, b]) for a, b in zip(lifted_paths, cropped_paths, strict=True)]
    for scan, out, bad in zip(scans, outs, failed, strict=True):
        if bad:
            log.warning("%s: failed before alignment, left out of it", scan)
            write_placeholders([out])
    keep = [k for k, bad in enumerate(failed) if not bad]
    return tuple([seq[k] for k in keep] for seq in (scans, lifted_paths, cropped_paths, outs))


def run_align(
    *,
    scans: list[str],
    lifted_paths: list[PathLike],
    cropped_paths: list[PathLike],
    cfg: AlignConfig,
    outs: list[PathLike],
    summary_out: PathLike,
    patches_out: PathLike,
) -> dict:
    """Synchronise the training scans; write per-scan records, the summary and the face
    patches (canonical frame) that test scans are refined against.

    Each per-scan output is rewritten with its previous content when the new transform is
    within ``cfg.tol_mm`` / ``cfg.tol_deg`` of it (so Snakemake's checksums see no change).
    The summary holds the mean face, the dataset scale and residuals."""
    if not (len(scans) == len(lifted_paths) == len(cropped_paths) == len(outs)):
        raise ValueError("scans, lifted_paths, cropped_paths and outs must have equal lengths")
    scans, lifted_paths, cropped_paths, outs = _without_failed(
        scans, lifted_paths, cropped_paths, outs
    )
    if len(scans) < 2:
        raise ValueError(f"alignment needs at least 2 training scans, got {len(scans)}")
    lifted = [read_lifted(s, p) for s, p in zip(scans, lifted_paths, strict=True)]
    meshes = [io.load_mesh(p, s) for s, p in zip(scans, cropped_paths, strict=True)]
    patches = [
        _face_patch(s, m, lm, u, cfg) for s, m, (lm, u) in zip(scans, meshes, lifted, strict=True)
    ]
    al = align_scans(np.stack([lm for lm, _ in lifted]), patches, cfg)
    reach = 0.0
    for (_, unit_mm), mesh, T in zip(lifted, meshes, al.transforms, strict=True):
        reach = max(reach, float(np.abs(apply(T, mesh.vertices * unit_mm)).max()))
    mpu = dataset_scale(reach, cfg, al.mean_face)
    kept = []
    for scan, (lm, unit_mm), T, out in zip(scans, lifted, al.transforms, outs, strict=True):
        if _write_record(out, _record(scan, T, unit_mm, mpu), lm / unit_mm, cfg):
            kept.append(scan)
    moved = [p if p is None else p.moved(T) for p, T in zip(patches, al.transforms, strict=True)]
    _write_patches(patches_out, scans, moved)
    ears = np.stack([apply(T, lm[8:]) for (lm, _), T in zip(lifted, al.transforms, strict=True)])
    summary = {
        "scans": scans,
        "mm_per_unit": mpu,
        "max_reach_mm": reach,
        "refine": cfg.refine,
        "mean_landmarks": np.concatenate([al.mean_face, _mean_visible(ears)]),
        "residual_mm": dict(zip(scans, al.residual_mm.tolist(), strict=True)),
        "kept_previous": kept,
    }
    io.write_json(summary_out, summary)
    log.info(
        "aligned %d scans (refine: %s): median landmark residual %.3f mm, %.1f mm per unit, "
        "%d kept previous",
        len(scans),
        cfg.refine,
        float(np.median(al.residual_mm)),
        mpu,
        len(kept),
    )
    return summary


def run_register(
    *,
    scan: str,
    lifted_path: PathLike,
    cropped_path: PathLike,
    summary_path: PathLike,
    patches_path: PathLike,
    cfg: AlignConfig,
    out: PathLike,
) -> float:
    """Align one (test) scan onto the training mean landmarks, then refine it against the
    training scans' face patches; returns its face landmark RMS (mm).

    Test scans do not enter the synchronisation, so adding one never moves a training scan.
    """
    summary = io.read_json(summary_path)
    mean = np.array(summary["mean_landmarks"], dtype=float)
    lm, unit_mm = read_lifted(scan, lifted_path)
    T, res = register_face(lm if cfg.use_ears else lm[:8], mean if cfg.use_ears else mean[:8])
    if cfg.refine != "none":
        patch = _face_patch(scan, io.load_mesh(cropped_path, scan), lm, unit_mm, cfg)
        try:
            T = refine_register(T, patch, _read_patches(patches_path), cfg)
        except ValueError as exc:
            raise ScanError(scan, f"alignment refinement: {exc}") from exc
        res = float(rms_distance(apply(T, lm[:8]), mean[:8]))
    kept = _write_record(out, _record(scan, T, unit_mm, summary["mm_per_unit"]), lm / unit_mm, cfg)
    log.info("%s: registered, residual %.3f mm%s", scan, res, " (kept previous)" if kept else "")
    return res


def run_close(
    *,
    scan: str,
    cropped_path: PathLike,
    lifted_path: PathLike,
    align_path: PathLike,
    cfg: CloseConfig,
    out_head: PathLike,
    out_transform: PathLike,
    out_landmarks: PathLike,
    cropped_texture: PathLike | None = None,
    out_texture: PathLike | None = None,
    test_scan: bool = False,
):
    """Cropped head + alignment -> watertight normalised head, transform, model landmarks,
    and with ``cropped_texture``, ``out_texture`` the head's texture file (the crop's texture
    coordinates on its faces); a ``test_scan`` may leave the cube (``max_outside_share``)."""
    mesh = io.load_mesh(cropped_path, scan)
    rec = io.read_json(align_path)
    colors = vertex_colors(mesh, grey=GREY)
    lm, unit_mm = read_lifted(scan, lifted_path)
    closed, M, rep = close_head_report(
        scan,
        mesh.vertices,
        mesh.faces,
        colors,
        np.asarray(rec["matrix"]),
        rec["mm_per_unit"],
        cfg,
        chin=lm[CHIN] / unit_mm,
        test_scan=test_scan,
    )
    io.write_mesh(out_head, closed)
    if out_texture is not None:
        tex = io.read_texture(cropped_texture, decode=False)  # the image is copied as is
        uv = None
        if tex is not None and tex["image"].size:
            tol = 1e-3 / rec["mm_per_unit"]  # 1 micrometre in model units
            src = apply(M, mesh.vertices)
            uv = transfer_face_tex_coords(
                src, mesh.faces, tex["face_uv"], closed.vertices, closed.faces, tol
            )
        io.write_texture(out_texture, uv, None if uv is None else tex["image"], len(closed.faces))
    io.write_json(
        out_transform,
        {
            "scan": scan,
            "matrix": M,
            "mm_per_unit": rec["mm_per_unit"],
            "repair": rep.summary(),
            "outside_share": rep.outside_share,
        },
    )
    io.write_json(
        out_landmarks,
        {"scan": scan, "landmarks": apply(M, lm / unit_mm), "names": list(ALL_LANDMARKS)},
    )
    log.info("%s: repaired: %s", scan, rep.summary())
    log.info("%s: closed head with %d vertices", scan, len(closed.vertices))
    return closed

"""One-shot annotation transfer: the segmentation and landmarks drawn on one fit carried to
every other fit and raw scan through the reference shape."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pandas as pd

from i3dmm.apps.common import AppsConfig, labelled, load_model, mesh_view, scan_inputs
from i3dmm.contract import ALL_LANDMARKS, nan_points
from i3dmm.geometry.nearest import nearest
from i3dmm.geometry.transforms import apply
from i3dmm.inference import correspond as cr
from i3dmm.inference.spheretrace import orbit_camera

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Annotation:
    """The one-shot annotation of the source fit: labels (V,) of its vertices, their positions
    (V, 3) (model frame) and reference coordinates (V, 3), and its landmarks (16, 3) in the
    model frame and in reference space (NaN rows for covered ears)."""

    labels: np.ndarray
    verts: np.ndarray
    ref: np.ndarray
    landmarks: np.ndarray
    landmarks_ref: np.ndarray


@dataclass(frozen=True)
class Annotated:
    """One annotated target: labels of its fit vertices (V,) and of its raw-scan vertices (R,),
    the transferred landmarks (16, 3) on its raw scan (model frame) and, for comparison, the
    source landmarks snapped to that raw scan by their own positions (no deformation)."""

    fit_labels: np.ndarray
    raw_labels: np.ndarray
    landmarks_model: np.ndarray
    rigid_landmarks_model: np.ndarray


def annotate_source(model, z_geo, fit_mesh, landmarks_model: np.ndarray) -> Annotation:
    """The one-shot annotation of the source fit (segments from ``landmarks_model`` (16, 3),
    the source's landmarks in the model frame), lifted to the reference shape."""
    verts = np.asarray(fit_mesh.vertices, dtype=np.float64)
    labels = cr.annotate_segments(verts, landmarks_model)
    ref = cr.to_reference(model, z_geo, verts)
    lm = np.asarray(landmarks_model, dtype=np.float64)
    lm_ref = np.full_like(lm, np.nan)
    ok = np.isfinite(lm).all(axis=1)
    lm_ref[ok] = cr.to_reference(model, z_geo, lm[ok])
    return Annotation(labels, verts, ref, lm, lm_ref)


def annotate_target(
    model, z_geo, fit_mesh, raw_model: np.ndarray, source: Annotation, tie: float = 0.0
) -> Annotated:
    """Transfer the source annotation to one fit and to its raw scan (``raw_model`` (R, 3),
    model frame); ``tie`` (reference units) as in
    :func:`i3dmm.inference.correspond.reference_match`.

    Labels go to the fit, and from there to the raw scan by nearest point (the paper's route:
    raw vertices far from the fit, e.g. shoulders below the crop, have no meaningful reference
    coordinates). Landmarks go straight to the raw vertices mapped to the reference with the
    fit's code ``z_geo`` (ours: on the demo 2.83 mm mean against 3.17 through the fit, with the
    tie); the tie keeps them off raw vertices far from the annotated point."""
    verts = np.asarray(fit_mesh.vertices, dtype=np.float64)
    raw_model = np.asarray(raw_model, dtype=np.float64)
    ref = cr.to_reference(model, z_geo, verts)
    raw_ref = cr.to_reference(model, z_geo, raw_model)
    fit_labels = cr.transfer_values(source.labels, source.ref, ref, source.verts, verts, tie)
    raw_labels = fit_labels[nearest(raw_model, verts)[1]]
    lm = cr.transfer_landmarks(source.landmarks_ref, raw_ref, raw_model, source.landmarks, tie)
    rigid = cr.snap_to_scan(source.landmarks, raw_model)
    return Annotated(fit_labels, raw_labels, lm, rigid)


def landmark_errors(
    scan: str, predicted_model: np.ndarray, truth: dict, transform: dict
) -> pd.DataFrame:
    """Per-landmark transfer errors (mm) of one scan against the generator's true landmarks.

    ``predicted_model`` (16, 3) model frame; ``truth`` the truth JSON (``landmarks_3d`` in raw
    coordinates); ``transform`` the scan's transform.json. Rows with a NaN on either side are
    left out."""
    true_raw = nan_points(truth["landmarks_3d"])
    true_model = apply(np.asarray(transform["matrix"]), true_raw)
    err = np.linalg.norm(np.asarray(predicted_model) - true_model, axis=1)
    err = err * float(transform["mm_per_unit"])
    rows = [
        {"scan": scan, "landmark": name, "error_mm": float(e)}
        for name, e in zip(ALL_LANDMARKS, err, strict=True)
        if np.isfinite(e)
    ]
    return pd.DataFrame(rows, columns=["scan", "landmark", "error_mm"])


def labelled_mesh(mesh, labels: np.ndarray):
    """``mesh`` with per-vertex segment colours (a new ``trimesh.Trimesh``)."""
    from i3dmm.inference.extract import colored_mesh

    return colored_mesh(mesh.vertices, mesh.faces, cr.label_colors(labels))


def annotated_view(raw_labelled, raw_model: np.ndarray, landmarks_model, size: int, cfg):
    """Front view of a labelled raw scan in the model frame with its transferred landmarks
    (yellow dots) -> (size, size, 3) uint8."""
    from i3dmm.render import draw_points, render_mesh

    view = raw_labelled.copy()
    view.vertices = raw_model
    cam = orbit_camera(0.0, 0.0, cfg.distance, cfg.fov_deg, size, size)
    img = render_mesh(view, cam, size, size).image()
    ok = np.isfinite(landmarks_model).all(axis=1)
    return draw_points(img, cam.project(landmarks_model[ok]), (255, 255, 0), radius=2.5)


def _error_table(tables: list[pd.DataFrame], source: str) -> pd.DataFrame:
    table = (
        pd.concat(tables, ignore_index=True)
        if tables
        else pd.DataFrame(columns=["scan", "landmark", "error_mm", "method"])
    )
    table.insert(0, "source", source)
    for method, rows in table[table.scan != source].groupby("method", sort=False):
        log.info(
            "landmark transfer error (%s): mean %.2f mm, median %.2f mm over %d landmarks",
            method,
            rows.error_mm.mean(),
            rows.error_mm.median(),
            len(rows),
        )
    return table


def run_annotation(
    *,
    model_path,
    source: str,
    scans: dict[str, dict],
    truths: dict[str, str],
    out_meshes: dict[str, str],
    out_png,
    out_table,
    cfg: AppsConfig,
    device="cpu",
) -> pd.DataFrame:
    """One-shot annotation transfer from ``source`` to every scan of ``scans`` (paths as in
    :func:`i3dmm.apps.correspondence.run_correspondence`, the source included). Writes each raw
    scan coloured by its transferred labels (``out_meshes`` scan -> PLY), a figure of the source
    fit and the labelled raw scans, and the landmark errors against ``truths`` (scan -> truth
    JSON; may be empty), each landmark transferred (``method`` i3dmm) and, beside it, the
    source landmark snapped to the scan by its own position (``no_deformation``). Returns the
    landmark error table."""
    from i3dmm import io
    from i3dmm.render import tile_images

    if source not in scans:
        raise ValueError(f"annotation source {source!r} is not among the fitted scans")
    model = load_model(model_path, device).model
    src = scan_inputs(scans[source])
    drawn = annotate_source(model, src["codes"][0], src["mesh"], src["landmarks"])
    size = 2 * cfg.image_size
    tiles = [
        labelled(mesh_view(labelled_mesh(src["mesh"], drawn.labels), size), f"{source} (drawn)")
    ]
    tables = []
    for scan, paths in scans.items():
        s = src if scan == source else scan_inputs(paths)
        tie = cfg.annotation_tie_mm / float(s["transform"]["mm_per_unit"])
        ann = annotate_target(model, s["codes"][0], s["mesh"], s["raw_model"], drawn, tie)
        raw_labelled = labelled_mesh(s["raw"], ann.raw_labels)
        io.write_mesh(out_meshes[scan], raw_labelled)
        img = annotated_view(raw_labelled, s["raw_model"], ann.landmarks_model, size, cfg)
        tiles.append(labelled(img, scan))
        if scan in truths:
            truth = io.read_json(truths[scan])
            for method, lm in (
                ("i3dmm", ann.landmarks_model),
                ("no_deformation", ann.rigid_landmarks_model),
            ):
                errors = landmark_errors(scan, lm, truth, s["transform"])
                tables.append(errors.assign(method=method))
    io.write_image(out_png, tile_images(tiles, cols=min(len(tiles), 4)))
    table = _error_table(tables, source)
    io.write_table(out_table, table)
    return table

"""Correspondence evaluation: every test fit transferred to every other through the reference
shape, scored against the generator's template truth (mm): on the extracted fit vertices
(:mod:`i3dmm.inference.correspond`, the supplementary's protocol) and on the raw scan vertices
with their exact truth (:mod:`i3dmm.inference.raw_correspond`), each beside the rigid
nearest-point baseline. Only source points whose truth is exact are evaluated: not on hair that
the template does not have (:func:`exact_truth`)."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pandas as pd

from i3dmm.apps.common import AppsConfig, load_model, scan_inputs
from i3dmm.geometry.nearest import nearest
from i3dmm.geometry.regions import FaceRegion, face_mask
from i3dmm.inference import correspond as cr
from i3dmm.inference import raw_correspond as rc

log = logging.getLogger(__name__)


def exact_truth(truth, cfg: AppsConfig) -> np.ndarray:
    """(R,) bool: the raw vertices whose truth is a point of their own surface, from the truth
    arrays ``truth`` (``template_points`` (R, 3); NaN rows, e.g. debris, have none). Where the
    truth has ``extra_hair`` (R,) (the generator's share of hair the template does not have,
    such as long hair beside the jaw, whose template point is the skin under it), vertices with
    more than ``cfg.max_extra_hair`` are left out too."""
    ok = np.isfinite(np.asarray(truth["template_points"], np.float64)).all(axis=1)
    if "extra_hair" in truth:
        extra = np.asarray(truth["extra_hair"], np.float64)
        if extra.shape != ok.shape:
            raise ValueError(f"truth extra_hair {extra.shape} must be ({len(ok)},)")
        ok &= extra <= cfg.max_extra_hair
    return ok


def evaluated(verts: np.ndarray, ok: np.ndarray, landmarks_model: np.ndarray, cfg: AppsConfig):
    """(V,) bool: the points of ``verts`` (V, 3) evaluated, those of ``ok`` (V,) in the region
    ``cfg.region`` (the face region from ``landmarks_model`` (16, 3), or all) subsampled to
    ``cfg.max_points`` with ``cfg.seed``."""
    ok = np.asarray(ok, bool).copy()
    if cfg.region == "face":
        ok &= face_mask(verts, landmarks_model, FaceRegion())
    idx = np.flatnonzero(ok)
    if len(idx) > cfg.max_points:
        idx = np.random.default_rng(cfg.seed).choice(idx, cfg.max_points, replace=False)
    mask = np.zeros(len(verts), bool)
    mask[idx] = True
    return mask


def fit_frame(
    model,
    z_geo,
    fit_mesh,
    raw_model: np.ndarray,
    raw_faces: np.ndarray,
    template_points: np.ndarray,
    landmarks_model: np.ndarray,
    mm_per_unit: float,
    cfg: AppsConfig,
    exact: np.ndarray | None = None,
) -> cr.FitFrame:
    """Prepare one fit: reference coordinates, template truth, evaluated region, subsample.

    ``raw_model`` (R, 3) raw-scan vertices in the fit's model frame, ``raw_faces`` (T, 3),
    ``template_points`` (R, 3) their truth, ``landmarks_model`` (16, 3) the scan's landmarks
    (model frame) for the face region; ``exact`` (R,) bool (:func:`exact_truth`, None = all):
    fit vertices whose nearest raw vertex is not exact are neither evaluated nor counterparts.
    """
    verts = np.asarray(fit_mesh.vertices, dtype=np.float64)
    if len(template_points) != len(raw_model):
        raise ValueError(
            f"truth has {len(template_points)} template points for {len(raw_model)} raw vertices"
        )
    template, _ = cr.template_of(verts, raw_model, raw_faces, template_points)
    fit_exact = None
    if exact is not None:
        _, idx = nearest(verts, raw_model)
        fit_exact = np.asarray(exact, bool)[idx]
    mask = evaluated(verts, np.ones(len(verts), bool) if fit_exact is None else fit_exact,
                     landmarks_model, cfg)  # fmt: skip
    ref = cr.to_reference(model, z_geo, verts)
    return cr.FitFrame(verts, ref, template, mask, float(mm_per_unit), fit_exact)


def pair_row(source: str, target: str, errors: np.ndarray, **extra) -> dict:
    """One row of the pair tables: source, target, mean/median/p90 mm and n of ``errors``."""
    s = cr.error_summary(errors)
    return {"source": source, "target": target, "mean_mm": s["mean"],
            "median_mm": s["median"], "p90_mm": s["p90"], "n": s["n"], **extra}  # fmt: skip


def correspondence_evaluation(
    frames: dict[str, cr.FitFrame], cfg: AppsConfig
) -> tuple[pd.DataFrame, np.ndarray]:
    """Every fit transferred to every other fit (and to itself, as a check).

    Returns a table (source, target, mean_mm, median_mm, p90_mm, n) and all cross-scan errors
    (mm) pooled (source != target), for the histogram.
    """
    rows, pooled = [], []
    for a, fa in frames.items():
        for b, fb in frames.items():
            e = cr.correspondence_errors(fa, fb, cfg.max_template_gap_mm)
            rows.append(pair_row(a, b, e))
            if a != b:
                pooled.append(e)
    errors = np.concatenate(pooled) if pooled else np.zeros(0)
    return pd.DataFrame(rows), errors


def raw_frame(model, z_geo, raw_model, raw_faces, template_points, landmarks_model,
              mm_per_unit: float, cfg: AppsConfig,
              exact: np.ndarray | None = None) -> rc.RawFrame:  # fmt: skip
    """One scan's raw vertices ``raw_model`` (R, 3) (model frame), ``raw_faces`` (T, 3) and
    truth ``template_points`` (R, 3), mapped to the reference with ``z_geo``; the evaluated
    region (``cfg.region``, from ``landmarks_model``) of the vertices with a template point
    (and ``exact`` (R,) bool, :func:`exact_truth`, where given; only exact vertices are true
    counterparts) subsampled to ``cfg.max_points``."""
    verts = np.asarray(raw_model, dtype=np.float64)
    if len(template_points) != len(verts):
        raise ValueError(
            f"truth has {len(template_points)} template points for {len(verts)} raw vertices"
        )
    ok = np.isfinite(template_points).all(axis=1)
    if exact is not None:
        exact = np.asarray(exact, bool)
        ok &= exact
    mask = evaluated(verts, ok, landmarks_model, cfg)
    ref = cr.to_reference(model, z_geo, verts)
    faces = np.asarray(raw_faces, dtype=np.int64)
    return rc.RawFrame(verts, faces, ref, np.asarray(template_points, np.float64), mask,
                       float(mm_per_unit), exact)  # fmt: skip


def raw_evaluation(frames: dict[str, rc.RawFrame], cfg: AppsConfig):
    """Every raw scan matched to every other one (source != target) through the reference
    and rigidly -> (table: source, target, method, mean/median/p90 mm, n; pooled errors per
    method ``i3dmm``, ``no_deformation``)."""
    rows, pooled = [], {"i3dmm": [], "no_deformation": []}
    for a, fa in frames.items():
        for b, fb in frames.items():
            if a == b:
                continue
            for method, rigid in (("i3dmm", False), ("no_deformation", True)):
                err = rc.raw_errors(fa, fb, cfg.max_template_gap_mm, rigid=rigid)
                rows.append(pair_row(a, b, err, method=method))
                pooled[method].append(err)
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in pooled.items()}
    return pd.DataFrame(rows), cat


def _frames(model, scans: dict[str, dict], cfg: AppsConfig, raw: bool = False) -> dict:
    """{scan: :func:`fit_frame`} of the fits (``raw``: {scan: :func:`raw_frame`})."""
    from i3dmm import io

    frames = {}
    for scan, paths in scans.items():
        s = scan_inputs(paths)
        arrays = io.read_npz(paths["truth"])
        truth, exact = arrays["template_points"], exact_truth(arrays, cfg)
        faces = np.asarray(s["raw"].faces)
        mm = float(s["transform"]["mm_per_unit"])
        z_geo = s["codes"][0]
        if raw:
            frames[scan] = raw_frame(
                model, z_geo, s["raw_model"], faces, truth, s["landmarks"], mm, cfg, exact
            )
        else:
            frames[scan] = fit_frame(
                model,
                z_geo,
                s["mesh"],
                s["raw_model"],
                faces,
                truth,
                s["landmarks"],
                mm,
                cfg,
                exact,
            )
    return frames


def run_correspondence(
    *,
    model_path,
    scans: dict[str, dict],
    out_table,
    out_png,
    out_json,
    cfg: AppsConfig,
    device="cpu",
) -> dict:
    """Correspondence evaluation of the fits of ``scans`` (scan -> paths ``latents``, ``mesh``,
    ``transform``, ``landmarks`` (preprocessed), ``raw`` (raw mesh), ``truth`` (truth npz)).
    Writes the pair table, the error histogram and a summary; returns the summary. The table
    and summary also hold the same fits matched by nearest point in the normalised frame
    (``method`` / key ``no_deformation``), the reference the deformation field must beat, and
    the same two on the raw scan vertices against their exact truth (``points`` /
    key ``raw_vertices``: ``i3dmm``, ``no_deformation``)."""
    from i3dmm import io

    model = load_model(model_path, device).model
    frames = _frames(model, scans, cfg)
    table, errors = correspondence_evaluation(frames, cfg)
    # reference: the same fits matched by nearest point in the normalised frame (no DeformNet)
    plain = {k: dataclasses.replace(f, ref=f.verts) for k, f in frames.items()}
    base_table, base_errors = correspondence_evaluation(plain, cfg)
    raw_table, raw = raw_evaluation(_frames(model, scans, cfg, raw=True), cfg)
    table = pd.concat(
        [
            table.assign(method="i3dmm", points="fit_vertices"),
            base_table.assign(method="no_deformation", points="fit_vertices"),
            raw_table.assign(points="raw_vertices"),
        ],
        ignore_index=True,
    )
    io.write_table(out_table, table)
    curves = {f"i3DMM ({cfg.region})": errors, "no deformation (nearest point)": base_errors}
    io.save_figure(out_png, cr.error_histogram(curves))
    diag = table[(table.source == table.target) & (table.method == "i3dmm")]
    summary = {
        "region": cfg.region,
        "scans": list(scans),
        "cross": cr.error_summary(errors),
        "identity_mean_mm": float(diag["mean_mm"].mean()) if len(diag) else float("nan"),
        "no_deformation": cr.error_summary(base_errors),
        "raw_vertices": {k: cr.error_summary(v) for k, v in raw.items()},
    }
    io.write_json(out_json, summary)
    log.info("correspondence errors: %s", summary)
    return summary

"""What each evaluation rule does, file to file: one ``run_<step>`` per rule of
workflow/rules/evaluate.smk, keyword-only paths in, files out."""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence

import numpy as np

from i3dmm import io
from i3dmm.contract import ScanError
from i3dmm.evaluate.baselines import PcaModel, nearest_baseline, pca_from_correspondences
from i3dmm.evaluate.linear import linear_baseline, linear_model, pca_baseline
from i3dmm.evaluate.metrics import EvaluateConfig, mesh_metrics, sample_surface
from i3dmm.evaluate.tables import (
    METHODS,
    collect,
    comparison_image,
    html,
    markdown,
    metric_rows,
    table_figure,
    with_outside_share,
)
from i3dmm.geometry.colors import GREY, mesh_color_source, vertex_colors

PathLike = str | os.PathLike
log = logging.getLogger(__name__)


def run_metrics(
    *,
    scan: str,
    method: str,
    head: PathLike,
    head_texture: PathLike,
    landmarks: PathLike,
    transform: PathLike,
    pred: PathLike,
    cfg: EvaluateConfig,
    out: PathLike,
) -> None:
    """One method's mesh against the test scan's preprocessed head -> metric rows (CSV)."""
    gt, mesh = io.load_mesh(head, scan), io.load_mesh(pred, scan)
    frame = io.read_head_frame(landmarks, transform)
    rows = mesh_metrics(
        (gt.vertices, gt.faces, mesh_color_source(gt, io.read_texture(head_texture))),
        (mesh.vertices, mesh.faces, vertex_colors(mesh)),
        frame.landmarks,
        frame.mm_per_unit,
        cfg,
    )
    table = metric_rows(scan, method, rows)
    log.info("\n%s", table.to_string())
    io.write_table(out, table)


def run_nearest(
    *,
    scan: str,
    head: PathLike,
    landmarks: PathLike,
    train: Sequence[str],
    train_heads: Sequence[PathLike],
    train_landmarks: Sequence[PathLike],
    cfg: EvaluateConfig,
    out_mesh: PathLike,
    out_info: PathLike,
) -> None:
    """Baseline b: the training head nearest to the test scan (an oracle) -> PLY + JSON."""
    heads = {
        s: (io.load_mesh(h, s), io.read_landmarks(lm))
        for s, h, lm in zip(train, train_heads, train_landmarks, strict=True)
    }
    mesh, info = nearest_baseline(
        io.load_mesh(head, scan), io.read_landmarks(landmarks), heads, cfg.nearest_points, cfg.seed
    )
    log.info("nearest training scan of %s: %s", scan, info["scan"])
    io.write_mesh(out_mesh, mesh)
    io.write_json(out_info, info)


def run_pca_model(
    *,
    train: Sequence[str],
    raw: Sequence[PathLike],
    truth: Sequence[PathLike],
    transforms: Sequence[PathLike],
    heads: Sequence[PathLike],
    template: PathLike,
    template_json: PathLike,
    cfg: EvaluateConfig,
    out: PathLike,
) -> None:
    """The PCA model of the training scans from the generator's dense correspondences."""
    scans, samples = [], []
    for scan, raw_path, truth_path, tf, head in zip(
        train, raw, truth, transforms, heads, strict=True
    ):
        mesh = io.load_mesh(raw_path, scan)
        tpts = io.read_npz(truth_path)["template_points"]
        if len(tpts) != len(mesh.vertices):
            raise ScanError(scan, f"{len(tpts)} template points for {len(mesh.vertices)} vertices")
        matrix = io.read_json(tf)["matrix"]
        scans.append((mesh.vertices, vertex_colors(mesh, grey=GREY), tpts, matrix))
        h = io.load_mesh(head, scan)
        samples.append(sample_surface(h.vertices, h.faces, cfg.points, cfg.seed)[0])
    model = pca_from_correspondences(
        io.load_mesh(template), io.read_landmarks(template_json), scans, cfg.pca_components, samples
    )
    log.info("PCA model: %d vertices, std %s", len(model.mean), np.round(model.std, 4).tolist())
    io.write_npz(out, **model.to_arrays())


def run_linear(
    *,
    scan: str,
    kind: str,
    model: PathLike,
    head: PathLike,
    head_texture: PathLike,
    landmarks: PathLike,
    cfg: EvaluateConfig,
    out: PathLike,
) -> None:
    """Baseline c (``kind`` "pca": the PCA model of the generator's truth) or d ("linear": a
    linear 3DMM file): fitted to the test head from its landmarks + ICP -> PLY."""
    arrays = io.read_npz(model)
    fit_fn, lin = (
        (pca_baseline, PcaModel.from_arrays(arrays))
        if kind == "pca"
        else (linear_baseline, linear_model(arrays))
    )
    texture = io.read_texture(head_texture)
    mesh, fit = fit_fn(lin, io.load_mesh(head, scan), io.read_landmarks(landmarks), cfg, texture)
    log.info(
        "%s model: %d vertices, %d modes; scale %.5f; mean closest-point distance per "
        "iteration: %s",
        kind,
        len(lin.mean),
        len(lin.std),
        fit.scale,
        np.round(fit.history, 5).tolist(),
    )
    io.write_mesh(out, mesh)


def run_tables(
    *,
    metrics: Sequence[PathLike],
    transforms: Sequence[PathLike],
    failed: Sequence[dict],
    fscore_mm: Sequence[float],
    out_csv: PathLike,
    out_md: PathLike,
    out_html: PathLike,
    out_png: PathLike,
) -> None:
    """Per-scan metric CSVs of the scans that completed -> the reconstruction table as CSV
    (with each head's share outside the cube, from its ``transforms``), Markdown and HTML
    (listing the ``failed`` test scans: scan, split, step, error) and PNG."""
    table = collect(io.read_table(p) for p in metrics)
    shares = {}
    for path in transforms:
        record = io.read_json(path)
        shares[record["scan"]] = record.get("outside_share", 0.0)
    thresholds = tuple(fscore_mm)
    for f in failed:
        log.warning("left out of the tables: %s (%s) failed in %s: %s", *f.values())
    io.write_table(out_csv, with_outside_share(table, shares))
    io.write_text(out_md, markdown(table, thresholds, failed))
    io.write_text(out_html, html(table, thresholds, failed))
    io.save_figure(out_png, table_figure(table, thresholds))
    log.info("\n%s", markdown(table, thresholds))


def run_render_fit(
    *,
    scan: str,
    head: PathLike,
    methods: Sequence[str],
    preds: Sequence[PathLike],
    size: int,
    out: PathLike,
) -> None:
    """A test scan next to every method's mesh -> one comparison image (PNG)."""
    meshes = [(f"scan {scan}", io.load_mesh(head, scan))]
    meshes += [(METHODS[m], io.load_mesh(p, scan)) for m, p in zip(methods, preds, strict=True)]
    io.write_image(out, comparison_image(meshes, size))

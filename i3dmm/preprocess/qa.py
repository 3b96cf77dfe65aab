"""Quality-assurance renders, grids and tables of the preprocessed heads.

Renders use :mod:`i3dmm.render` (ray casting). Heads are in the model frame (y up, z = face
direction, x = subject's left, inside [-1, 1]^3).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from i3dmm import io
from i3dmm.contract import Camera, ScanError
from i3dmm.geometry.nearest import rms_distance
from i3dmm.preprocess.cube import outside_share

if TYPE_CHECKING:
    import pandas as pd

PathLike = str | os.PathLike
log = logging.getLogger("i3dmm.preprocess.qa")


@dataclass(frozen=True)
class QAConfig:
    """Settings of the QA renders (config section ``preprocess.qa``)."""

    #: Side length (pixels) of each of the front and side views.
    size: int = 160
    #: Columns of the QA grid.
    cols: int = 6
    #: Largest RMS distance (mm) of a scan's 8 face landmarks to the mean face after alignment;
    #: scans above it are flagged (``residual_ok`` false) in the QA table (ours: correct scans
    #: of different people sit at a few mm, a mirrored landmark order at tens of mm).
    max_residual_mm: float = 15.0

    def check(self) -> None:
        if self.size < 8:
            raise ValueError("preprocess.qa.size must be >= 8")
        if self.cols < 1:
            raise ValueError("preprocess.qa.cols must be >= 1")
        if not self.max_residual_mm > 0:
            raise ValueError("preprocess.qa.max_residual_mm must be > 0")


#: Landmark dot colours: face red, left ear green, right ear blue.
_DOT = {"face": (230, 30, 30), "left": (30, 180, 30), "right": (30, 60, 230)}


def model_cameras(size: int = 256, distance: float = 4.0, fov_deg: float = 32.0):
    """Front (from +z) and side (from +x, the subject's left) cameras looking at the origin."""
    from i3dmm.render import look_at_camera

    if size < 8:
        raise ValueError(f"size must be >= 8, got {size}")
    up = np.array([0.0, 1.0, 0.0])
    front = look_at_camera(np.array([0.0, 0.0, distance]), np.zeros(3), up, fov_deg, size, size)
    side = look_at_camera(np.array([distance, 0.0, 0.0]), np.zeros(3), up, fov_deg, size, size)
    return front, side


def _draw_visible(img, render, camera: Camera, points: np.ndarray, color, tol: float):
    from i3dmm.render import draw_points

    ok = np.all(np.isfinite(points), axis=1)
    if not ok.any():
        return img
    pts = points[ok]
    px = camera.project(pts)
    z = (pts @ camera.R.T + camera.t)[:, 2]
    h, w = render.depth.shape
    col = np.clip(np.round(px[:, 0]).astype(int), 0, w - 1)
    row = np.clip(np.round(px[:, 1]).astype(int), 0, h - 1)
    visible = z <= render.depth[row, col] + tol
    return draw_points(img, px[visible], color=color, radius=max(2.0, w / 100))


def render_views(mesh, landmarks: np.ndarray, size: int = 256) -> np.ndarray:
    """Front + side render of a model-frame head with its landmarks (visible ones) as dots.

    mesh: ``trimesh.Trimesh``; landmarks (16, 3) model frame (NaN rows skipped).
    Returns (size, 2 * size, 3) uint8.
    """
    from i3dmm.render import render_mesh

    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.shape != (16, 3):
        raise ValueError(f"landmarks must have shape (16, 3), got {lm.shape}")
    views = []
    for cam in model_cameras(size):
        r = render_mesh(mesh, cam, size, size)
        img = r.image()
        for key, sl in (("face", slice(0, 8)), ("left", slice(8, 12)), ("right", slice(12, 16))):
            img = _draw_visible(img, r, cam, lm[sl], _DOT[key], tol=0.03)
        views.append(img)
    return np.concatenate(views, axis=1)


def grid(images: list[np.ndarray], labels: list[str], cols: int = 6) -> np.ndarray:
    """Labelled images (all the same size) in a grid: (H', W', 3) uint8."""
    from i3dmm.render import put_label, tile_images

    if len(images) != len(labels):
        raise ValueError("images and labels must have the same length")
    if not images:
        raise ValueError("images must not be empty")
    tiles = [put_label(im, lab) for im, lab in zip(images, labels, strict=True)]
    return tile_images(tiles, cols=min(cols, len(tiles)))


def landmark_residual_mm(model_landmarks: np.ndarray, mean_mm: np.ndarray, mm_per_unit: float):
    """RMS distance (mm) of a scan's 8 face landmarks (model frame) to the mean face (mm)."""
    lm = np.asarray(model_landmarks, dtype=np.float64)[:8] * mm_per_unit
    return float(rms_distance(lm, np.asarray(mean_mm, dtype=np.float64)[:8]))


def qa_table(rows: list[dict]) -> pd.DataFrame:
    """The QA table: one row per scan, columns scan, residual_mm, residual_ok, watertight,
    ..., inside_cube, outside_share (of the surface, :mod:`i3dmm.preprocess.cube`), vertices."""
    import pandas as pd

    cols = ["scan", "split", "residual_mm", "residual_ok", "watertight", "winding_consistent"]
    cols += ["volume_ok"]
    cols += ["inside_cube", "outside_share", "vertices"]
    df = pd.DataFrame(rows)
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise ValueError(f"rows lack keys {missing}")
    return df[cols]


def head_row(
    scan: str, split: str, mesh, model_landmarks, mean_mm, mm_per_unit, max_residual_mm: float
) -> dict:
    """One QA table row for a preprocessed head (``residual_ok``: within ``max_residual_mm``)."""
    residual = landmark_residual_mm(model_landmarks, mean_mm, mm_per_unit)
    return {
        "scan": scan,
        "split": split,
        "residual_mm": round(residual, 4),
        "residual_ok": bool(residual <= max_residual_mm),
        "watertight": bool(mesh.is_watertight),
        "winding_consistent": bool(mesh.is_winding_consistent),
        "volume_ok": bool(mesh.is_watertight and mesh.volume > 0),
        "inside_cube": bool(np.abs(mesh.vertices).max() <= 1.0),
        "outside_share": round(outside_share(mesh.vertices, mesh.faces), 5),
        "vertices": int(len(mesh.vertices)),
    }


STATUS_COLUMNS = ("scan", "split", "status", "step", "error")


def status_row(scan: str, split: str, steps: list[tuple[str, bool, str | None]]) -> dict:
    """One row of the preprocessing status table from a scan's steps in order, each (name,
    output exists, error its log records or None): ``ok``, or the first step without output,
    ``failed`` with its error, or ``not run`` (waits on a failed or joint job, or not asked)."""
    for step, done, error in steps:
        if not done:
            status = "failed" if error else "not run"
            return dict(scan=scan, split=split, status=status, step=step, error=error or "")
    return dict(scan=scan, split=split, status="ok", step="", error="")


def run_qa_render(scan: str, head_path: PathLike, landmarks_path: PathLike, size: int, out):
    """Front + side render of one preprocessed head with its landmarks -> PNG."""
    img = render_views(io.load_mesh(head_path, scan), io.read_landmarks(landmarks_path), size)
    io.write_image(out, img)
    return img


def run_qa(
    scans: list[str],
    splits: list[str],
    head_paths: list[PathLike],
    landmark_paths: list[PathLike],
    transform_paths: list[PathLike],
    render_paths: list[PathLike],
    summary_path: PathLike,
    cols: int,
    max_residual_mm: float,
    out_grid: PathLike,
    out_table: PathLike,
):
    """The QA grid over all scans and ``preprocess.tsv`` (residual and whether it is within
    ``max_residual_mm``, watertight, vertices); flagged scans are logged."""
    summary = io.read_json(summary_path)
    mean = np.asarray(summary["mean_landmarks"], dtype=float)
    rows = []
    paths = zip(scans, splits, head_paths, landmark_paths, transform_paths, strict=True)
    for scan, split, hp, lp, tp in paths:
        mesh = io.load_mesh(hp, scan)
        mpu = io.read_json(tp)["mm_per_unit"]
        lm = io.read_landmarks(lp)
        rows.append(head_row(scan, split, mesh, lm, mean, mpu, max_residual_mm))
    table = qa_table(rows)
    for row in table[~table["residual_ok"]].itertuples():
        log.warning(
            "%s: face landmarks %.1f mm (RMS) from the mean face after alignment, over "
            "preprocess.qa.max_residual_mm = %g: check the landmarks (order, placement)",
            row.scan,
            row.residual_mm,
            max_residual_mm,
        )
    io.write_table(out_table, table)
    images = [io.read_image(p) for p in render_paths]
    io.write_image(out_grid, grid(images, scans, cols))
    return table


def run_qa_status(
    scans: list[str],
    splits: list[str],
    missing: list[str],
    steps: list[list[tuple[str, PathLike, PathLike]]],
    out: PathLike,
    failures: list[dict | None] | None = None,
):
    """The preprocessing status table (scan, split, status, step, error) -> TSV.

    ``missing`` the scan sheet's message per scan ("" when its files exist); ``steps`` per
    scan its steps in order as (name, output, log): the first step without output is where
    the scan stands, with the error its log records (:func:`i3dmm.io.read_failure`);
    ``failures`` per scan its current failure record (:mod:`i3dmm.preprocess.failures`) or
    None: a scan with one failed at the record's step (it is left out of the run).
    """
    import pandas as pd

    rows = []
    failures = failures or [None] * len(scans)
    for scan, split, gone, chain, record in zip(
        scans, splits, missing, steps, failures, strict=True
    ):
        if gone:
            rows.append(status_row(scan, split, [("inputs", False, str(ScanError(scan, gone)))]))
            continue
        if record is not None:
            rows.append(status_row(scan, split, [(record["step"], False, record["error"])]))
            continue
        found = [(n, os.path.exists(o), io.read_failure(lg)) for n, o, lg in chain]
        rows.append(status_row(scan, split, found))
    table = pd.DataFrame(rows, columns=list(STATUS_COLUMNS))
    io.write_table(out, table)
    return table

"""The viewer's scan data: the project (config, sheet, results), QA status, a scan's mesh and
landmarks for the browser, landmark flags, and saving corrected landmarks.

Everything the browser names is a scan id; it is looked up in the sheet (:func:`scan_row`),
never used as a path. The only files written are the landmark files the sheet names.
"""

from __future__ import annotations

import io as _bytes_io
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from i3dmm import io
from i3dmm.apps.common import AppsConfig
from i3dmm.contract import ALL_LANDMARKS, ScanError, parse_landmarks
from i3dmm.io.paths import ResultPaths

#: Lines of a log that mark a failed step.
FAILURE = re.compile(r"(Traceback|\w*Error\b|\w*Exception\b)")
#: How far (mm) a saved landmark may lie from the scan's surface (clicks land on it).
SURFACE_MM = 2.0


@dataclass(frozen=True)
class Project:
    """A project as the viewer sees it: ``root`` (the working directory of the workflow),
    the sheet (:func:`i3dmm.io.read_sheet`, absolute paths), the apps config and the
    ``extract`` section of the config (for the fits' extraction settings)."""

    root: Path
    sheet: pd.DataFrame
    apps: AppsConfig
    extract: dict
    evaluate: dict = field(default_factory=dict)

    results: ResultPaths = field(default_factory=ResultPaths)

    def path(self, *parts: str) -> Path:
        return self.root.joinpath(*parts)

    def result(self, name: str, **wildcards: str) -> Path:
        """The project's result file ``name`` (a :class:`ResultPaths` template) for these
        wildcards, e.g. ``result("fit_mesh", scan=s)``."""
        return self.root / getattr(self.results, name).format(**wildcards)

    @property
    def test_scans(self) -> list[str]:
        return list(self.sheet.loc[self.sheet["split"] == "test", "scan"])


def load_project(config_path, root=None) -> Project:
    """Config YAML -> :class:`Project`; ``root`` defaults to the current directory (the
    workflow's paths are relative to it)."""
    from i3dmm.config import from_mapping, load_yaml

    cfg = load_yaml(config_path)
    root = Path(root or ".").resolve()
    sheet_path = Path(cfg["scans"])
    sheet = io.read_sheet(sheet_path if sheet_path.is_absolute() else root / sheet_path)
    apps = from_mapping(AppsConfig, cfg.get("apps"), prefix="apps.")
    return Project(
        root=root,
        sheet=sheet,
        apps=apps,
        extract=dict(cfg.get("extract") or {}),
        evaluate=dict(cfg.get("evaluate") or {}),
    )


def scan_row(project: Project, scan) -> pd.Series:
    """The sheet row of ``scan``; a ``KeyError`` for anything that is not a scan id of it."""
    if not isinstance(scan, str) or scan not in project.sheet.index:
        raise KeyError(f"{scan!r} is not a scan of the sheet")
    return project.sheet.loc[scan]


def _scan_logs(project: Project, scan: str) -> list[Path]:
    """The scan's own logs: ``logs/**/{scan}.log``, ``logs/**/{scan}/*.log`` and the
    completions' ``{scan}_{hairstyle}.log``; exact names, so ``m03`` never picks up the logs
    of ``m03_crown300``."""
    logs = project.path("logs")
    if not logs.is_dir():
        return []
    names = {f"{scan}.log"} | {f"{scan}_{h}.log" for h in project.apps.completion_hairstyles}
    out = [p for p in logs.rglob("*.log") if p.name in names or p.parent.name == scan]
    return sorted(out)


def log_failure(project: Project, scan: str) -> str:
    """The last failure line of the scan's logs (:func:`_scan_logs`), or ""."""
    logs = project.path("logs")
    found = ""
    for p in _scan_logs(project, scan):
        lines = [ln for ln in io.read_text(p).splitlines() if FAILURE.search(ln)]
        if lines:
            found = f"{p.relative_to(logs)}: {lines[-1].strip()}"
    return found


def _qa_rows(project: Project) -> dict[str, dict]:
    path = project.result("qa_table")
    if not path.exists():
        return {}
    table = pd.read_csv(path, sep="\t", dtype={"scan": str})
    return {r["scan"]: r for r in table.to_dict("records")}


def scan_list(project: Project) -> list[dict]:
    """One dict per scan of the sheet: scan, subject, split, expression, hairstyle,
    watertight, residual_mm (None before QA), failure (from the logs), flagged landmarks."""
    qa = _qa_rows(project)
    out = []
    for scan, row in project.sheet.iterrows():
        q = qa.get(scan, {})
        try:
            flags = [ALL_LANDMARKS[k] for k in flagged(project, scan, raw_landmarks(project, scan))]
        except (ScanError, FileNotFoundError):
            flags = []
        out.append(
            {
                "scan": scan,
                "subject": row["subject"],
                "split": row["split"],
                "expression": row["expression"],
                "hairstyle": row["hairstyle"],
                "watertight": None if "watertight" not in q else bool(q["watertight"]),
                "residual_mm": None if "residual_mm" not in q else float(q["residual_mm"]),
                "failure": log_failure(project, scan),
                "flagged": flags,
            }
        )
    return out


def raw_landmarks(project: Project, scan: str) -> np.ndarray:
    """The scan's 16 landmarks in raw mesh units (NaN rows: covered ears or unknown face):
    ``face_3d`` of its landmarks JSON, else the lifted face of ``results/landmarks``."""
    row = scan_row(project, scan)
    lm = io.read_raw_landmarks(scan, row["landmarks"])
    out = np.full((16, 3), np.nan)
    out[8:] = lm.ears_3d
    if lm.face_3d is not None:
        out[:8] = lm.face_3d
    else:
        lifted = project.result("lifted", scan=scan)
        if lifted.exists():
            mm = np.array(
                [[np.nan] * 3 if r is None else r for r in io.read_json(lifted)["landmarks"]]
            )
            out[:8] = mm[:8] / lm.mm_per_unit
    return out


def expected_landmarks(project: Project, scan: str) -> tuple[np.ndarray, float] | None:
    """Where the alignment puts the mean face's 16 landmarks in the raw scan (raw units) and
    the mm per raw unit; None before the alignment. ``results/align/{scan}.json`` maps raw
    coordinates to the canonical frame (mm), ``summary.json`` holds the mean landmarks there."""
    rec_path = project.result("align_record", scan=scan)
    sum_path = project.result("align_summary")
    if not rec_path.exists() or not sum_path.exists():
        return None
    rec, summary = io.read_json(rec_path), io.read_json(sum_path)
    mean = np.array(
        [[np.nan] * 3 if r is None else r for r in summary["mean_landmarks"]], dtype=float
    )
    inv = np.linalg.inv(np.asarray(rec["matrix"], dtype=float))
    return mean @ inv[:3, :3].T + inv[:3, 3], float(rec["mesh_unit_mm"])


def flagged(project: Project, scan: str, landmarks_raw: np.ndarray) -> list[int]:
    """Indices of the landmarks further than ``apps.viewer.flag_mm`` from their expected
    place (:func:`expected_landmarks`); none before the alignment."""
    exp = expected_landmarks(project, scan)
    if exp is None:
        return []
    expected, unit_mm = exp
    d = np.linalg.norm(np.asarray(landmarks_raw) - expected, axis=1) * unit_mm
    return [int(k) for k in np.flatnonzero(np.isfinite(d) & (d > project.apps.viewer.flag_mm))]


def rows_or_none(a: np.ndarray) -> list:
    return [None if not np.isfinite(r).all() else [float(v) for v in r] for r in np.asarray(a)]


def mesh_arrays(mesh) -> dict:
    """A ``trimesh.Trimesh`` as flat lists for three.js: positions, indices, and uv (when it
    has a texture) or colors (RGB in [0, 1], when it has vertex colours)."""
    out = {
        "positions": np.asarray(mesh.vertices, dtype=np.float32).ravel().tolist(),
        "indices": np.asarray(mesh.faces, dtype=np.int64).ravel().tolist(),
    }
    visual = mesh.visual
    if getattr(visual, "kind", None) == "texture" and getattr(visual, "uv", None) is not None:
        out["uv"] = np.asarray(visual.uv, dtype=np.float32).ravel().tolist()
    elif getattr(visual, "kind", None) == "vertex":
        rgb = np.asarray(visual.vertex_colors)[:, :3].astype(np.float32) / 255.0
        out["colors"] = rgb.ravel().tolist()
    return out


def scan_view(project: Project, scan: str) -> dict:
    """Everything the Scans page shows of one scan: mesh arrays, 16 landmarks (raw units,
    null rows), their names, the expected places, flags, units and mm per unit."""
    row = scan_row(project, scan)
    mesh = io.load_mesh(row["mesh"], scan)
    lm = io.read_raw_landmarks(scan, row["landmarks"])
    landmarks = raw_landmarks(project, scan)
    exp = expected_landmarks(project, scan)
    return {
        "scan": scan,
        "mesh": mesh_arrays(mesh),
        "landmarks": rows_or_none(landmarks),
        "names": list(ALL_LANDMARKS),
        "expected": None if exp is None else rows_or_none(exp[0]),
        "flagged": flagged(project, scan, landmarks),
        "flag_mm": project.apps.viewer.flag_mm,
        "units": lm.units,
        "mm_per_unit": lm.mm_per_unit,
    }


def texture_bytes(mesh) -> bytes | None:
    """A mesh's texture image as PNG bytes, None when it has no texture."""
    from PIL import Image

    from i3dmm.geometry.colors import texture_image

    img = texture_image(mesh)
    if img is None:
        return None
    buf = _bytes_io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def texture_png(project: Project, scan: str) -> bytes | None:
    """The scan's texture image as PNG bytes, None when its mesh has no texture."""
    return texture_bytes(io.load_mesh(scan_row(project, scan)["mesh"], scan))


def _backup_path(path: Path) -> Path:
    k = 1
    while path.with_name(f"{path.name}.bak{k}").exists():
        k += 1
    return path.with_name(f"{path.name}.bak{k}")


def landmarks_document(scan: str, old: dict, face_3d, ears: dict) -> dict:
    """The scan's landmarks JSON with new ``face_3d`` (8 x 3) and ``ears_3d`` ({left, right}:
    4 x 3 or None), everything else (``units``, ``image``, ``camera``, ...) kept; checked by
    the contract parser (raises :class:`ScanError`)."""
    if not isinstance(ears, dict) or set(ears) != {"left", "right"}:
        raise ScanError(scan, "ears must name exactly 'left' and 'right'")
    doc = dict(old)
    doc["face_3d"] = face_3d
    doc["ears_3d"] = {"left": ears["left"], "right": ears["right"]}
    parse_landmarks(scan, doc)
    return doc


def off_surface(project: Project, scan: str, old: dict, face_3d, ears: dict) -> list[str]:
    """Names of the landmarks of a save that moved (differ from ``old``) and lie more than
    :data:`SURFACE_MM` from the scan's surface (a click places a landmark on it)."""
    from i3dmm.geometry.surface import query_surface

    row = scan_row(project, scan)
    unit_mm = io.read_raw_landmarks(scan, row["landmarks"]).mm_per_unit

    def rows(face, left, right):
        out = [face or [None] * 8, left or [None] * 4, right or [None] * 4]
        return [r for part in out for r in part]

    o_ears = old.get("ears_3d") or {}
    new = rows(face_3d, ears["left"], ears["right"])
    before = rows(old.get("face_3d"), o_ears.get("left"), o_ears.get("right"))
    pairs = enumerate(zip(new, before, strict=True))
    moved = [k for k, (a, b) in pairs if a is not None and a != b]
    if not moved:
        return []
    mesh = io.load_mesh(row["mesh"], scan)
    points = np.array([new[k] for k in moved], dtype=np.float64)
    if not np.isfinite(points).all() or np.abs(points).max() * unit_mm > 1e7:
        far = np.ones(len(moved), dtype=bool)
    else:
        q = query_surface(mesh.vertices, mesh.faces, points, sign_rays=1)
        far = np.abs(np.asarray(q.sdf)) * unit_mm > SURFACE_MM
    return [ALL_LANDMARKS[moved[i]] for i in np.flatnonzero(far)]


def save_landmarks(project: Project, scan: str, face_3d, ears: dict) -> Path:
    """Write a scan's corrected landmarks into the JSON the sheet names (the previous file is
    kept next to it as ``NAME.bakK``). Moved landmarks must lie on the scan's surface
    (:func:`off_surface`). One writer per scan at a time (the server holds a lock per scan).
    Returns the written path."""
    path = Path(scan_row(project, scan)["landmarks"])
    old = io.read_json(path)
    doc = landmarks_document(scan, old, face_3d, ears)
    far = off_surface(project, scan, old, doc["face_3d"], doc["ears_3d"])
    if far:
        raise ScanError(scan, f"landmarks {far} are more than {SURFACE_MM} mm off the surface")
    io.write_json(_backup_path(path), old)
    io.write_json(path, doc)
    return path

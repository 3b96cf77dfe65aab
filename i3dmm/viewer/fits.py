"""The viewer's Fits page: a test scan and one method's prediction in the scan's frame (mm),
the prediction's distance to the scan per vertex (the page colours it on one fixed scale),
the part of the prediction beyond the scan's extent (its neck cut and other open edges) and
the scan's rows of the reconstruction table with their units and thresholds."""

from __future__ import annotations

import numpy as np

from i3dmm import io
from i3dmm.geometry.pieces import edge_uses
from i3dmm.viewer.scans import Project, mesh_arrays, raw_landmarks, rows_or_none, scan_row

#: Colour map of the distances: (position in [0, 1], RGB in [0, 1]) stops (viridis-like).
DISTANCE_STOPS = (
    (0.0, (0.267, 0.005, 0.329)),
    (0.25, (0.229, 0.322, 0.546)),
    (0.5, (0.128, 0.567, 0.551)),
    (0.75, (0.369, 0.789, 0.383)),
    (1.0, (0.993, 0.906, 0.144)),
)
#: The methods of the reconstruction table (their meshes: :meth:`ResultPaths.prediction`).
METHODS = ("i3dmm", "mean", "nearest", "pca", "linear")
#: A prediction vertex whose closest scan point is this close to an open edge of the scan
#: (mm), and which is further than this from the scan, lies beyond the scan's extent.
EDGE_MM = 0.5


def colormap(values: np.ndarray, vmax: float) -> np.ndarray:
    """Values (N,) in [0, vmax] -> (N, 3) RGB in [0, 1] by :data:`DISTANCE_STOPS` (clipped)."""
    if vmax <= 0:
        raise ValueError(f"vmax must be > 0, got {vmax}")
    t = np.clip(np.asarray(values, dtype=np.float64) / vmax, 0.0, 1.0)
    pos = np.array([p for p, _ in DISTANCE_STOPS])
    rgb = np.array([c for _, c in DISTANCE_STOPS])
    return np.stack([np.interp(t, pos, rgb[:, k]) for k in range(3)], axis=1)


def open_edge_points(vertices: np.ndarray, faces: np.ndarray, step: float) -> np.ndarray:
    """Points every ``step`` along the edges that only one face uses (the scan's open
    boundary: neck cut, holes) -> (P, 3); empty for a closed mesh."""
    uniq, counts = edge_uses(faces)
    open_edges = uniq[counts == 1]
    v = np.asarray(vertices, dtype=np.float64)
    a, b = v[open_edges[:, 0]], v[open_edges[:, 1]]
    n = np.maximum(np.ceil(np.linalg.norm(b - a, axis=1) / step).astype(np.int64), 1)
    counts = n + 1
    edge = np.repeat(np.arange(len(open_edges)), counts)
    t = (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)) / n[edge]
    return a[edge] + t[:, None] * (b - a)[edge]


def prediction_distances(pred_mm, scan_mm) -> tuple[np.ndarray, np.ndarray]:
    """Unsigned distance (mm) of every prediction vertex (V,) to the scan surface, and
    whether the vertex lies beyond the scan's extent (V,) bool: its closest scan point is on
    an open edge of the scan (within :data:`EDGE_MM`) and it is further than that away."""
    from scipy.spatial import cKDTree

    from i3dmm.geometry.surface import query_surface

    q = query_surface(scan_mm.vertices, scan_mm.faces, np.asarray(pred_mm.vertices), sign_rays=1)
    dist = np.abs(np.asarray(q.sdf, dtype=np.float64))
    edge = open_edge_points(scan_mm.vertices, scan_mm.faces, EDGE_MM / 2)
    if not len(edge):
        return dist, np.zeros(len(dist), dtype=bool)
    d_edge, _ = cKDTree(edge).query(np.asarray(q.closest, dtype=np.float64))
    return dist, (d_edge <= EDGE_MM) & (dist > EDGE_MM)


def fit_distances_mm(fit_mm, scan_mm) -> np.ndarray:
    """Unsigned distance (mm) of every fit vertex (V,) to the scan surface (both in mm)."""
    return prediction_distances(fit_mm, scan_mm)[0]


def methods_of(project: Project, scan: str) -> list[str]:
    """The methods whose prediction for ``scan`` exists, in :data:`METHODS` order."""
    return [m for m in METHODS if (project.root / project.results.prediction(scan, m)).exists()]


def fit_list(project: Project) -> list[dict]:
    """The test scans, whether their fit exists and the methods that can be shown."""
    return [
        {
            "scan": s,
            "fitted": project.result("fit_mesh_mm", scan=s).exists(),
            "methods": methods_of(project, s),
        }
        for s in project.test_scans
    ]


def reconstruction_rows(project: Project, scan: str) -> list[dict]:
    """The scan's rows of ``results/tables/reconstruction.csv`` (empty before evaluation)."""
    path = project.result("reconstruction")
    if not path.exists():
        return []
    table = io.read_table(path)
    rows = table[table["scan"].astype(str) == scan]
    return rows.replace({np.nan: None}).to_dict("records")


def column_labels(project: Project) -> dict[str, str]:
    """Headers of the table's metric columns with their units and thresholds."""
    from i3dmm.config import from_mapping
    from i3dmm.evaluate.metrics import EvaluateConfig

    keys = {"fscore_threshold_mm", "fscore_mm"}
    ev = from_mapping(EvaluateConfig, {k: v for k, v in project.evaluate.items() if k in keys})
    t0, (t1, t2) = ev.fscore_threshold_mm, ev.fscore_mm
    return {
        "chamfer_mm": "Chamfer (mm, lower is better)",
        "fscore": f"F-score @ {t0:g} mm (%)",
        "fscore_1mm": f"F-score @ {t1:g} mm (%)",
        "fscore_2_5mm": f"F-score @ {t2:g} mm (%)",
        "colour": "colour error (RGB distance, 0-1.73)",
    }


def prediction_mesh_mm(project: Project, scan: str, method: str):
    """``method``'s prediction for ``scan`` in the scan's frame (mm), vertex colours kept."""
    from i3dmm.inference.extract import to_scan_frame

    if method not in METHODS:
        raise KeyError(f"{method!r} is not a method ({sorted(METHODS)})")
    path = project.root / project.results.prediction(scan, method)
    if method == "i3dmm" and path.with_name("mesh_scan_mm.ply").exists():
        return io.load_mesh(path.with_name("mesh_scan_mm.ply"), scan)
    if not path.exists():
        raise FileNotFoundError(f"scan {scan!r} has no {method} prediction yet")
    transform = project.result("head_transform", scan=scan)
    return to_scan_frame(io.load_mesh(path, scan), io.read_json(transform))


def fit_view(project: Project, scan: str, method: str = "i3dmm") -> dict:
    """The Fits page of one test scan and method: the raw scan in mm (with its texture
    coordinates), the prediction in mm with its own vertex colours, its distance per vertex to
    the cropped scan (the raw scan where no crop exists), the vertices beyond that surface's
    extent (its neck cut, holes) and the table rows."""
    row = scan_row(project, scan)
    if row["split"] != "test":
        raise KeyError(f"{scan!r} is not a test scan")
    if method == "i3dmm" and not project.result("fit_mesh_mm", scan=scan).exists():
        raise FileNotFoundError(f"scan {scan!r} has no fit yet (mesh_scan_mm.ply)")
    raw = io.load_mesh(row["mesh"], scan)
    unit_mm = io.read_raw_landmarks(scan, row["landmarks"]).mm_per_unit
    scan_mm = raw.copy()
    scan_mm.vertices = np.asarray(raw.vertices, dtype=np.float64) * unit_mm
    pred = prediction_mesh_mm(project, scan, method)
    # distances to the part of the scan the model fits, the crop (raw coordinates, open at
    # its neck cut), so that a fit's neck end is beyond the scan's extent, not a fit error
    cropped = project.result("cropped", scan=scan)
    target = scan_mm
    if cropped.exists() and cropped.stat().st_size:
        target = io.load_mesh(cropped, scan)
        target.vertices = np.asarray(target.vertices, dtype=np.float64) * unit_mm
    dist, outside = prediction_distances(pred, target)
    inside = dist[~outside] if (~outside).any() else dist
    return {
        "scan": scan,
        "method": method,
        "methods": methods_of(project, scan),
        "raw": mesh_arrays(scan_mm),
        "fit": mesh_arrays(pred),
        "distance_mm": dist.astype(np.float32).round(3).tolist(),
        "outside": outside.astype(np.uint8).tolist(),
        "outside_share": float(outside.mean()) if len(outside) else 0.0,
        "median_mm": float(np.median(inside)),
        "p95_mm": float(np.percentile(inside, 95)),
        "stops": [[p, list(c)] for p, c in DISTANCE_STOPS],
        "table": reconstruction_rows(project, scan),
        "columns": column_labels(project),
        "landmarks": rows_or_none(raw_landmarks(project, scan) * unit_mm),
    }

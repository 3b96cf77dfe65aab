"""Where the heads of a benchmark folder end at the neck, and how much of each fit lies below.

Usage: .venv/bin/python bench/neck_ends.py DIR [--margins 1.0 1.15 1.3] [--ends 150 160]
[--sheet SHEET]

``DIR`` is a ``bench/quality.py`` project folder after a run (``ict/scans.tsv``,
``results/landmarks``, ``results/preprocessed``, ``results/fits``), or any project folder after
a run with ``--sheet`` its scan sheet (the demo: ``results/synth/scans.tsv``). Prints:

- for the crop without the neck cut, with it at each ``--margins`` value (``neck_margin``) and
  at each ``--ends`` value (``neck_end_mm``; every other crop setting from
  ``DIR/config/config.yaml``): the lowest kept point of every scan's crop below its chin and
  below its eye corners along the head's up axis (mm), as mean / std / range over the training
  scans and the test scans, and how often the narrowest neck section was found at each level;
- for every test scan: the share of its fit's surface below the scan's lowest point along the
  head's up axis, and the fit -> scan distance (mm) over the whole fit and over the part above.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from i3dmm import io  # noqa: E402
from i3dmm.config import load_yaml  # noqa: E402
from i3dmm.preprocess.crop import (  # noqa: E402
    CropConfig,
    below_chin,
    below_eyes,
    crop_bust,
)
from i3dmm.preprocess.steps import load_crop_input  # noqa: E402
from i3dmm.settings import stage_configs  # noqa: E402


def depth_below_chin(vertices: np.ndarray, face: np.ndarray) -> float:
    """How far the lowest of ``vertices`` (V, 3) lies below the chin of ``face`` (8, 3), along
    the head's up axis (same units)."""
    return float(below_chin(vertices, face).max())


def crop_ends(
    folder: Path, cfg: CropConfig, sheet_path: Path
) -> dict[str, tuple[float, float, float | None]]:
    """scan -> (lowest kept point below the chin and below the eye corners (mm), neck section
    level (mm) or None), for the scans of the sheet at ``sheet_path`` in project ``folder``."""
    sheet = io.read_sheet(sheet_path)
    out = {}
    for row in sheet.to_dict("records"):
        scan = row["scan"]
        lifted = folder / "results" / "landmarks" / f"{scan}.json"
        raw = load_crop_input(scan, row["mesh"], lifted, colors=False)
        face, unit_mm = raw.face, raw.unit_mm
        kept, _, _, cut = crop_bust(scan, raw.vertices, raw.faces, raw.colors, face, cfg, unit_mm)
        out[scan] = (
            depth_below_chin(kept, face) * unit_mm,
            float(below_eyes(kept, face).max()) * unit_mm,
            None if cut is None else cut.level,
        )
    return out


def fit_below_scan(folder: Path, scan: str, points: int = 100_000) -> dict[str, float]:
    """Share (%) of the fit's surface below the scan's lowest point (head's up axis), the
    fit -> scan mean distance (mm) over the whole fit and over the parts above and below it
    (NaN: nothing below), and how far the scan and the fit reach below the chin (mm)."""
    pre = folder / "results" / "preprocessed" / scan
    head = io.load_mesh(pre / "head.ply", scan)
    fit = io.load_mesh(folder / "results" / "fits" / scan / "mesh.ply", scan)
    mm = float(io.read_json(pre / "transform.json")["mm_per_unit"])
    face = np.asarray(io.read_json(pre / "landmarks.json")["landmarks"], dtype=float)[:8]
    g = trimesh.sample.sample_surface(head, points, seed=0)[0]
    p = trimesh.sample.sample_surface(fit, points, seed=0)[0]
    below = below_chin(p, face) > below_chin(g, face).max()
    dist = cKDTree(g).query(p)[0] * mm
    return {
        "below_%": 100.0 * below.mean(),
        "fit_to_scan_mm": float(dist.mean()),
        "fit_to_scan_above_mm": float(dist[~below].mean()),
        "fit_to_scan_below_mm": float(dist[below].mean()) if below.any() else float("nan"),
        "scan_end_mm": depth_below_chin(head.vertices, face) * mm,
        "fit_end_mm": depth_below_chin(fit.vertices, face) * mm,
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", type=Path)
    p.add_argument("--margins", type=float, nargs="+", default=[1.0, 1.15, 1.3])
    p.add_argument("--ends", type=float, nargs="*", default=[])
    p.add_argument("--sheet", type=Path, default=None, help="scan sheet (DIR/ict/scans.tsv)")
    a = p.parse_args(argv)
    base = stage_configs(load_yaml(a.folder / "config" / "config.yaml"))["preprocess"].crop
    sheet_path = a.sheet or a.folder / "ict" / "scans.tsv"
    sheet = io.read_sheet(sheet_path)
    split = dict(zip(sheet["scan"], sheet["split"], strict=True))
    crops = {"neck cut off": dataclasses.replace(base, neck_cut=False)}
    crops |= {f"neck_margin {m:g}": dataclasses.replace(base, neck_margin=m) for m in a.margins}
    crops |= {f"neck_end_mm {e:g}": dataclasses.replace(base, neck_end_mm=e) for e in a.ends}
    res: dict = {"crops": {}, "fits": {}}
    print("| crop | below the chin, training: mean / std / range (mm) | test: mean / range "
          "| below the eye corners, training | test | neck levels (mm: n) |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for name, cfg in crops.items():
        ends = crop_ends(a.folder, cfg, sheet_path)
        levels = Counter(round(lv) for *_, lv in ends.values() if lv is not None)
        res["crops"][name] = {s: e[:2] for s, e in ends.items()}
        cells = []
        for i in (0, 1):
            tr = np.array([e[i] for s, e in ends.items() if split[s] == "train"])
            te = np.array([e[i] for s, e in ends.items() if split[s] == "test"])
            cells += [f"{tr.mean():.1f} / {tr.std():.1f} / {tr.min():.0f}-{tr.max():.0f}",
                      f"{te.mean():.1f} / {te.min():.0f}-{te.max():.0f}"]  # fmt: skip
        print(f"| {name} | {' | '.join(cells)} | "
              f"{', '.join(f'{k}: {v}' for k, v in sorted(levels.items())) or '-'} |")  # fmt: skip
    print("\n| test scan | fit surface below the scan (%) | fit -> scan (mm) | above only (mm) "
          "| scan / fit end below the chin (mm) |")  # fmt: skip
    print("|---|---|---|---|---|")
    for scan in sorted(s for s, v in split.items() if v == "test"):
        r = res["fits"][scan] = fit_below_scan(a.folder, scan)
        print(f"| {scan} | {r['below_%']:.1f} | {r['fit_to_scan_mm']:.2f} | "
              f"{r['fit_to_scan_above_mm']:.2f} | "
              f"{r['scan_end_mm']:.0f} / {r['fit_end_mm']:.0f} |")  # fmt: skip
    return res


if __name__ == "__main__":
    main()

"""One-shot landmark transfer on a finished project's test fits, per tie tolerance: how far the
transferred landmarks land from the generator's true ones, beside the source landmarks snapped
to each scan by their own positions (no deformation).

Usage: .venv/bin/python bench/annotation.py --project DIR [--fits DIR/results/fits]
       [--model DIR/results/model/model.pt] [--tie-mm 0 --tie-mm 1 ...] [--threads 2]
       [--out DIR/bench_annotation]

Runs :func:`i3dmm.apps.annotation.run_annotation` (the pipeline's ``apps_annotation``) with the
project's ``apps`` section and each ``apps.annotation_tie_mm``; prints mean / median (mm) over
the other scans' landmarks, face and ear landmarks apart, and writes ``OUT/results.json`` and
each tolerance's figure and table under ``OUT/tie_{mm}/``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd
import torch

from i3dmm.apps.annotation import run_annotation
from i3dmm.apps.common import AppsConfig
from i3dmm.config import from_mapping

sys.path.insert(0, str(Path(__file__).resolve().parent))

from transfer import project, scan_paths  # noqa: E402


def summarise(table: pd.DataFrame) -> dict:
    """{method: {all, face, ear: {mean, median, n}}} over the rows of the other scans."""
    t = table[table["scan"] != table["source"]]
    ear = t["landmark"].str.contains("_ear_")
    out = {}
    for method, rows in t.groupby("method"):
        parts = {"all": rows, "face": rows[~ear[rows.index]], "ear": rows[ear[rows.index]]}
        out[method] = {
            k: {"mean": float(v.error_mm.mean()), "median": float(v.error_mm.median()), "n": len(v)}
            for k, v in parts.items()
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--project", type=Path, required=True)
    ap.add_argument("--fits", type=Path, help="default DIR/results/fits")
    ap.add_argument("--model", type=Path, help="default DIR/results/model/model.pt")
    ap.add_argument("--tie-mm", type=float, action="append", help="default 0 and 1")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    folder = args.project.resolve()
    proj = project(folder)
    fits = args.fits or folder / "results" / "fits"
    model = args.model or folder / "results" / "model" / "model.pt"
    out = args.out or folder / "bench_annotation"
    scans = {s: scan_paths(folder, proj, s, fits) for s in proj["test"]}
    truths = {s: str(p["truth"]).removesuffix(".npz") + ".json" for s, p in scans.items()}
    base = from_mapping(AppsConfig, proj["cfg"].get("apps", {}), prefix="apps.")
    source = base.annotation_source or proj["test"][0]
    results = {"project": str(folder), "fits": str(fits), "source": source, "ties": {}}
    for tie in args.tie_mm or [0.0, 1.0]:
        d = out / f"tie_{tie:g}"
        d.mkdir(parents=True, exist_ok=True)
        cfg = from_mapping(AppsConfig, {**proj["cfg"].get("apps", {}), "annotation_tie_mm": tie})
        table = run_annotation(
            model_path=model,
            source=source,
            scans=scans,
            truths=truths,
            out_meshes={s: d / f"{s}.ply" for s in scans},
            out_png=d / "annotation.png",
            out_table=d / "landmark_transfer.csv",
            cfg=cfg,
        )
        results["ties"][f"{tie:g}"] = summary = summarise(table)
        for method, parts in summary.items():
            cells = "  ".join(
                f"{k} {v['mean']:.2f} / {v['median']:.2f} (n {v['n']})" for k, v in parts.items()
            )
            print(f"tie {tie:g} mm  {method:15s} mean / median mm: {cells}")
    (out / "results.json").write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()

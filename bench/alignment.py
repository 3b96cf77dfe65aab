"""Alignment accuracy of a finished demo run against the generator's truth.

Usage: .venv/bin/python bench/alignment.py [--results results] [--config config/config.yaml]
Reads results/{landmarks,cropped,align} and results/synth/truth; prints the lifting error, the
same-head relative pose errors (neutral training pairs), and the different-head errors against
the same method run on the true landmarks (same crops) and against the generator's frame.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

from i3dmm import io
from i3dmm.config import load_yaml
from i3dmm.contract import UNITS_TO_MM
from i3dmm.preprocess.align import align_scans, relative_error
from i3dmm.preprocess.icp import rigid_face_patch
from i3dmm.preprocess.steps import read_lifted
from i3dmm.settings import stage_configs


def truth(root: Path, scan: str):
    """(16, 3) true landmarks (raw mm, NaN rows), (4, 4) raw mm -> canonical mm, mm per unit."""
    t = io.read_json(root / "synth/truth" / f"{scan}.json")
    unit = UNITS_TO_MM[t["units"]]
    lm = (
        np.array(
            [[np.nan] * 3 if r is None or r[0] is None else r for r in t["landmarks_3d"]], float
        )
        * unit
    )
    pose = np.diag([unit] * 3 + [1.0]) @ np.array(t["pose"], dtype=float)
    return lm, np.linalg.inv(pose), unit


def report(name: str, errors: list, deg: float, mm: float) -> None:
    e = np.array(errors)
    ok = 100 * np.mean((e[:, 0] < deg) & (e[:, 1] < mm))
    print(
        f"{name} ({len(e)} pairs): median {np.median(e[:, 0]):.2f} deg / "
        f"{np.median(e[:, 1]):.2f} mm, max {e[:, 0].max():.2f} deg / {e[:, 1].max():.2f} mm; "
        f"{ok:.1f}% within {deg} deg and {mm} mm"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--results", type=Path, default=Path("results"))
    parser.add_argument("--config", type=Path, default=Path("config/config.yaml"))
    args = parser.parse_args()
    root = args.results
    sheet = io.read_sheet(root / "synth/scans.tsv")
    cfg = stage_configs(load_yaml(args.config))["preprocess"].align
    true = {s: truth(root, s) for s in sheet.index}
    ours = {  # raw mm -> canonical mm, from the workflow's records (raw units -> canonical mm)
        s: np.array(io.read_json(root / f"align/{s}.json")["matrix"]) @ np.diag([1 / u] * 3 + [1])
        for s, (_, _, u) in true.items()
    }
    err = np.linalg.norm(
        np.concatenate(
            [read_lifted(s, root / f"landmarks/{s}.json")[0][:8] - true[s][0][:8] for s in true]
        ),
        axis=1,
    )
    print(f"lifting: median {np.median(err):.2f} mm, p90 {np.percentile(err, 90):.2f} mm")

    def error(a, b, A, B):  # gauge-free, translation measured at scan a's face
        return relative_error(A[a], A[b], B[a], B[b], at=true[a][0][:8].mean(axis=0))

    train = [s for s in sheet.index if sheet.loc[s, "split"] == "train"]
    pairs = list(itertools.combinations(train, 2))
    subject, expression = sheet["subject"], sheet["expression"]
    neutral = [
        (a, b)
        for a, b in pairs
        if subject[a] == subject[b] and expression[a] == expression[b] == "neutral"
    ]
    canonical = {s: true[s][1] for s in true}
    report("same head, two poses", [error(a, b, ours, canonical) for a, b in neutral], 0.5, 1.0)
    # the same method on the true landmarks (patches cut with them from the same crops)
    faces = np.stack([true[s][0] for s in train])
    patches = None
    if cfg.refine != "none":
        meshes = [io.load_mesh(root / f"cropped/{s}.ply") for s in train]
        patches = [
            rigid_face_patch(m.vertices * true[s][2], m.vertex_normals, true[s][0], cfg)
            for s, m in zip(train, meshes, strict=True)
        ]
    ideal = dict(zip(train, align_scans(faces, patches, cfg).transforms, strict=True))
    other = [(a, b) for a, b in pairs if subject[a] != subject[b]]
    report("different heads vs the same method on true landmarks",
           [error(a, b, ours, ideal) for a, b in other], 1.0, 2.0)  # fmt: skip
    report("different heads vs the generator's frame",
           [error(a, b, ours, canonical) for a, b in other], 1.0, 2.0)  # fmt: skip


if __name__ == "__main__":
    main()

"""Per-scan times of the preprocessing steps on generator scans of ~50k vertices.

Usage: .venv/bin/python bench/preprocess.py [--vertices 50000]
Prints seconds per step (lift, crop, align for the set, close) and the lifting error.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from i3dmm import io
from i3dmm.contract import UNITS_TO_MM
from i3dmm.preprocess.landmarks import LandmarkConfig
from i3dmm.preprocess.steps import (
    PreprocessConfig,
    read_lifted,
    run_align,
    run_close,
    run_crop,
    run_lift,
)
from i3dmm.synthetic.generator import SynthConfig, generate_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--vertices", type=int, default=50000)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        cfg = SynthConfig(
            n_train_subjects=1,
            n_test_subjects=0,
            train_expressions=("neutral", "smile"),
            extra_hairstyles=("cap1",),
            extra_long=False,
            long_every=0,
            vertices=args.vertices,
            texture_size=1024,
        )
        sheet = generate_dataset(cfg, root)
        pre = PreprocessConfig()
        times: dict[str, list[float]] = {"lift": [], "crop": [], "close": []}
        errors, nverts = [], []
        scans = list(sheet.index)
        for s in scans:
            row = io.read_sheet(root / "scans.tsv").loc[s]
            nverts.append(len(io.load_mesh(row.mesh, s).vertices))
            t = time.perf_counter()
            run_lift(
                scan=s,
                mesh_path=row.mesh,
                landmarks_path=row.landmarks,
                cfg=LandmarkConfig(),
                out=root / f"lm/{s}.json",
            )
            times["lift"].append(time.perf_counter() - t)
            t = time.perf_counter()
            run_crop(
                scan=s,
                mesh_path=row.mesh,
                lifted_path=root / f"lm/{s}.json",
                cfg=pre.crop,
                out=root / f"crop/{s}.ply",
            )
            times["crop"].append(time.perf_counter() - t)
            lm, _ = read_lifted(s, root / f"lm/{s}.json")
            tr = io.read_json(root / f"truth/{s}.json")
            true = np.array(tr["landmarks_3d"], dtype=float) * UNITS_TO_MM[tr["units"]]
            errors.append(np.linalg.norm(lm[:8] - true[:8], axis=1))
        t = time.perf_counter()
        run_align(
            scans=scans,
            lifted_paths=[root / f"lm/{s}.json" for s in scans],
            cropped_paths=[root / f"crop/{s}.ply" for s in scans],
            cfg=pre.align,
            outs=[root / f"align/{s}.json" for s in scans],
            summary_out=root / "align/summary.json",
            patches_out=root / "align/patches.npz",
        )
        t_align = time.perf_counter() - t
        for s in scans:
            t = time.perf_counter()
            d = root / "pre" / s
            run_close(
                scan=s,
                cropped_path=root / f"crop/{s}.ply",
                lifted_path=root / f"lm/{s}.json",
                align_path=root / f"align/{s}.json",
                cfg=pre.close,
                out_head=d / "head.ply",
                out_transform=d / "transform.json",
                out_landmarks=d / "landmarks.json",
            )
            times["close"].append(time.perf_counter() - t)
    print(f"scans: {len(scans)}, raw vertices: {min(nverts)}-{max(nverts)}")
    for k, v in times.items():
        print(f"{k:6s} median {np.median(v):.2f} s  max {np.max(v):.2f} s per scan")
    print(f"align  {t_align:.2f} s for {len(scans)} scans")
    print(f"lifting error: median {np.median(errors):.2f} mm, max {np.max(errors):.2f} mm")


if __name__ == "__main__":
    main()

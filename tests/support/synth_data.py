"""A tiny generator dataset, made once per test process and preprocessed by the library chain
(no Snakemake), for the accuracy tests of lifting, cropping, alignment and closing."""

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

import numpy as np

from i3dmm import io
from i3dmm.contract import UNITS_TO_MM


@functools.lru_cache(maxsize=4)
def synth_dataset(noise: bool = True) -> Path:
    """Two training subjects, each neutral with short hair and with cap1 (the same head in two
    poses), some in cm; plus one test subject. Without ``noise``: one subject, exact landmarks.
    Returns the dataset folder."""
    from i3dmm.synthetic.generator import SynthConfig, generate_dataset

    root = Path(tempfile.mkdtemp(prefix="i3dmm_pre_"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    extra = {} if noise else {"face_2d_noise_px": 0.0, "landmark_noise_mm": 0.0}
    cfg = SynthConfig(
        seed=3,
        n_train_subjects=2 if noise else 1,
        n_test_subjects=1 if noise else 0,
        train_expressions=("neutral",),
        test_expressions=("smile",),
        extra_hairstyles=("cap1",),
        long_every=0,
        extra_long=False,
        vertices=20000,
        texture_size=256,
        image_width=512,  # small front photos (the demo's are 1024 x 1280)
        image_height=640,
        cm_fraction=0.5,
        face_3d_fraction=0.0,
        **extra,
    )
    generate_dataset(cfg, root)
    return root


@functools.lru_cache(maxsize=4)
def preprocessed(noise: bool = True) -> Path:
    """Run lift -> crop -> align/register -> close on :func:`synth_dataset`; returns the
    output folder (lm/, crop/, align/, pre/)."""
    from i3dmm.preprocess.landmarks import LandmarkConfig
    from i3dmm.preprocess.steps import (
        PreprocessConfig,
        run_close,
        run_crop,
        run_lift,
        run_register,
    )

    src = synth_dataset(noise)
    out = src / "out"
    sheet = io.read_sheet(src / "scans.tsv")
    cfg = PreprocessConfig()
    for s, row in sheet.iterrows():
        run_lift(
            scan=s,
            mesh_path=row.mesh,
            landmarks_path=row.landmarks,
            cfg=LandmarkConfig(),
            out=out / f"lm/{s}.json",
        )
        run_crop(
            scan=s,
            mesh_path=row.mesh,
            lifted_path=out / f"lm/{s}.json",
            cfg=cfg.crop,
            out=out / f"crop/{s}.ply",
        )
    train = [s for s in sheet.index if sheet.loc[s, "split"] == "train"]
    align_folder(out, train, cfg.align)
    for s in sheet.index:
        if s not in train:
            run_register(
                scan=s,
                lifted_path=out / f"lm/{s}.json",
                cropped_path=out / f"crop/{s}.ply",
                summary_path=out / "align/summary.json",
                patches_path=out / "align/patches.npz",
                cfg=cfg.align,
                out=out / f"align/{s}.json",
            )
        pre = out / "pre" / s
        run_close(
            scan=s,
            cropped_path=out / f"crop/{s}.ply",
            lifted_path=out / f"lm/{s}.json",
            align_path=out / f"align/{s}.json",
            cfg=cfg.close,
            out_head=pre / "head.ply",
            out_transform=pre / "transform.json",
            out_landmarks=pre / "landmarks.json",
        )
    return out


def truth(root: Path, scan: str):
    """(16, 3) true landmarks in raw mm (NaN rows) and the (4, 4) true pose canonical mm ->
    raw mm."""
    t = io.read_json(root / "truth" / f"{scan}.json")
    unit = UNITS_TO_MM[t["units"]]
    lm = np.array(t["landmarks_3d"], dtype=float) * unit
    pose = np.diag([unit, unit, unit, 1.0]) @ np.array(t["pose"], dtype=float)
    return lm, pose


def sheet(root: Path):
    return io.read_sheet(root / "scans.tsv")


def align_folder(out: Path, scans: list[str], cfg) -> dict:
    """run_align on the lifted landmarks and crops under ``out`` (lm/, crop/ -> align/)."""
    from i3dmm.preprocess.steps import run_align

    return run_align(
        scans=scans,
        lifted_paths=[out / f"lm/{s}.json" for s in scans],
        cropped_paths=[out / f"crop/{s}.ply" for s in scans],
        cfg=cfg,
        outs=[out / f"align/{s}.json" for s in scans],
        summary_out=out / "align/summary.json",
        patches_out=out / "align/patches.npz",
    )

"""What the train rule runs: training in this process, or in several under ``torchrun`` (DDP)."""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

log = logging.getLogger("i3dmm.train.loop")


def torchrun_argv(
    processes: int,
    sheet: str | os.PathLike,
    samples_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    config: str | os.PathLike,
    resume: str | os.PathLike | None = None,
    device: str | None = None,
    python: str = sys.executable,
) -> list[str]:
    """argv of ``python -m torch.distributed.run --standalone --nproc-per-node=N -m i3dmm.cli
    train ...``: each of the ``processes`` processes runs the same entry point.

    ``sheet`` a scan sheet (TSV), ``samples_dir`` the folder of ``{scan}.npz``, ``config`` a
    YAML/JSON file with the ``model`` and ``train`` sections; ``resume`` and ``device`` are
    passed on when given.
    """
    if processes < 2:
        raise ValueError(f"torchrun_argv needs processes >= 2, got {processes}")
    argv = [python, "-m", "torch.distributed.run", "--standalone"]
    argv += [f"--nproc-per-node={processes}", "-m", "i3dmm.cli", "train"]
    argv += ["--sheet", str(sheet), "--samples", str(samples_dir), "--out", str(out_dir)]
    argv += ["--config", str(config)]
    if resume is not None:
        argv += ["--resume", str(resume)]
    if device is not None:
        argv += ["--device", device]
    return argv


def run_train(
    *,
    model: Mapping[str, Any],
    train: Mapping[str, Any],
    scans: Sequence[Mapping[str, str]],
    samples: Sequence[str | os.PathLike],
    out_model: str | os.PathLike,
    resume: str | os.PathLike,
    threads: int,
    log_path: str | os.PathLike,
) -> None:
    """What the ``train`` rule does: train on the ``scans`` (records with scan, subject,
    expression, hairstyle) from their ``samples``, in this process or, with
    ``train.processes`` > 1, under torchrun (whose output goes to ``log_path``).

    ``model`` and ``train`` are the config sections; ``train.threads`` 0 shares ``threads``
    among the processes.
    """
    import subprocess

    import pandas as pd

    from i3dmm import io
    from i3dmm.config import from_mapping
    from i3dmm.model.config import ModelConfig
    from i3dmm.train.config import TrainConfig
    from i3dmm.train.loop import run_training

    section = dict(train)
    if not section.get("threads"):
        section["threads"] = max(1, threads // section.get("processes", 1))
    model_cfg = from_mapping(ModelConfig, model, prefix="model.")
    train_cfg = from_mapping(TrainConfig, section, prefix="train.")
    sheet = pd.DataFrame(list(scans)).assign(split="train")
    paths = {Path(p).stem: p for p in samples}
    out = Path(out_model).parent
    if train_cfg.processes == 1:
        run_training(model_cfg, train_cfg, sheet, paths, out, resume)
        return
    job = Path(resume).parent
    io.write_table(job / "scans.tsv", sheet)
    io.write_json(job / "config.json", {"model": dict(model), "train": section})
    samples_dir = Path(paths[sheet.scan[0]]).parent
    cmd = torchrun_argv(train_cfg.processes, job / "scans.tsv", samples_dir, out,
                        job / "config.json", resume=resume)  # fmt: skip
    log.info("running %s", " ".join(cmd))
    with open(log_path, "a") as logfile:
        subprocess.run(cmd, check=True, stdout=logfile, stderr=subprocess.STDOUT)

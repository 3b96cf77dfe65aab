"""Training of i3DMM (paper "Training", "Optimization" and "Training Details").

1. RefNet pretraining on one (mouth-open) training scan (:mod:`i3dmm.train.pretrain`).
2. Joint training of RefNet, DeformNet, ColorNet, the latent tables and the learnable ear points
   with :func:`i3dmm.model.losses.total_loss` (:mod:`i3dmm.train.module`). One epoch visits
   every training scan once, in mini-batches of ``scans_per_batch`` scans x
   ``samples_per_scan`` samples.

:func:`run_training` is four steps: :func:`setup_run`, :func:`resume_or_pretrain`,
:func:`run_epoch` per epoch with :func:`save_progress`, and :func:`finish_run`.
Every random choice is drawn from generators seeded by ``(seed, epoch, batch, slot)``, so a run
resumed from a checkpoint repeats exactly what an uninterrupted run does (under every schedule),
and a run split over ``torchrun`` processes draws the same samples as one process with the same
global batch. bf16 autocast (CPU and CUDA) with fp32 master weights; ``precision: fp32`` turns
it off.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import torch
from torch import nn

from i3dmm import io
from i3dmm.contract import COLOR_HAIRSTYLES, HAIRSTYLES
from i3dmm.model.checkpoint import LatentIndex
from i3dmm.model.latents import LatentTables
from i3dmm.model.networks import I3DMM, ModelConfig, parameter_counts
from i3dmm.model.precision import autocast_dtype
from i3dmm.train.config import TrainConfig
from i3dmm.train.data import (
    TrainData,
    epoch_batches,
    gather_batch,
    landmark_extra_rows,
    load_training_data,
)
from i3dmm.train.distributed import (
    DistInfo,
    _all_gather_autograd,
    _max_weight_difference,
    _mean_over_ranks,
    setup_distributed,
)
from i3dmm.train.module import (
    TrainModule,
    epoch_phase,
    freeze_geometry_,
    initial_ear_points,
    latent_ramp,
    learning_rates,
    make_optimizer,
    total_epochs,
    train_step,
)
from i3dmm.train.outputs import LOSS_TERMS, losses_table, write_outputs
from i3dmm.train.pretrain import choose_pretrain_scan, pretrain_reference
from i3dmm.train.resume import checkpoint_record, config_copy, restore_, resumable

__all__ = [
    "TrainModule",
    "TrainResult",
    "TrainRun",
    "epoch_batches",
    "gather_batch",
    "initial_ear_points",
    "learning_rates",
    "load_training_data",
    "make_optimizer",
    "run_training",
    "train_step",
]

log = logging.getLogger(__name__)


@dataclass
class TrainRun:
    """The state of one training run: data, module, optimiser, and how far it got."""

    cfg: TrainConfig
    dist: DistInfo
    amp: torch.dtype | None
    index: LatentIndex
    data: TrainData
    module: TrainModule
    optimizer: torch.optim.Optimizer
    #: {"model": ..., "train": ...}: saved with every checkpoint.
    config: dict
    pretrain_scan: str
    #: K, scans per global mini-batch.
    k: int
    #: E, landmark-only scans per step (train.landmark_scans, capped at the other scans and
    #: rounded down to a multiple of the processes, so every process maps as many).
    extra: int = 0
    history: list[dict] = field(default_factory=list)
    pretrain: list[float] = field(default_factory=list)
    start_epoch: int = 0
    resumed_from: int | None = None
    #: What the steps call: the module, or its DDP wrapper (:func:`wrap_ddp`).
    ddp: nn.Module | None = None
    gather: Callable[[torch.Tensor], torch.Tensor] | None = None

    @property
    def rank0(self) -> bool:
        return self.dist.rank == 0

    def record(self, epoch: int) -> dict:
        """The checkpoint after ``epoch`` epochs (:func:`i3dmm.train.resume.checkpoint_record`)."""
        return checkpoint_record(
            self.module,
            self.optimizer,
            epoch,
            self.config,
            self.index,
            self.history,
            self.pretrain,
            self.pretrain_scan,
        )


@dataclass
class TrainResult:
    history: list[dict]
    pretrain: list[float]
    pretrain_scan: str
    seconds: float
    resumed_from: int | None
    ddp_max_weight_diff: float


def setup_run(
    model_cfg: ModelConfig,
    cfg: TrainConfig,
    sheet: pd.DataFrame,
    sample_paths: Mapping[str, str | os.PathLike],
    device: torch.device | str | None,
) -> TrainRun:
    """Check the configs, start the process group (under torchrun), read the samples and build
    the freshly initialised module and optimiser."""
    cfg.check()
    model_cfg.check()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    dist_info = setup_distributed(device)
    index = LatentIndex.from_sheet(sheet)
    data = load_training_data(index, sample_paths)
    cfg = cfg.with_clamp_in_units(data.mm_per_unit)
    k = min(cfg.scans_per_batch, len(index.scans))
    if cfg.schedule == "sequential" and dist_info.enabled:
        raise ValueError("train.schedule 'sequential' runs in one process (train.processes: 1)")
    if k % dist_info.world:
        raise ValueError(
            f"train.scans_per_batch ({k} used) must be divisible by the {dist_info.world} processes"
        )
    model = I3DMM(model_cfg, seed=cfg.seed)
    model.trained_clamp = cfg.loss.clamp
    sizes = (len(index.subjects), len(index.expressions), len(HAIRSTYLES), len(COLOR_HAIRSTYLES))
    latents = LatentTables(*sizes, model_cfg, seed=cfg.seed + 1)
    module = TrainModule(model, latents, initial_ear_points(data.landmarks)).to(dist_info.device)
    return TrainRun(
        cfg=cfg,
        dist=dist_info,
        amp=autocast_dtype(cfg.precision, dist_info.device),
        index=index,
        data=data,
        module=module,
        optimizer=make_optimizer(module, cfg),
        config=config_copy(model_cfg, cfg),
        pretrain_scan=choose_pretrain_scan(index, cfg),
        k=k,
        extra=min(cfg.landmark_scans, len(index.scans) - k) // dist_info.world * dist_info.world,
    )


def resume_or_pretrain(run: TrainRun, resume_path: Path, progress: bool) -> None:
    """Continue from a compatible checkpoint at ``resume_path``; otherwise pretrain RefNet and
    write the epoch-0 checkpoint there."""
    device = run.dist.device
    ckpt = None
    if resume_path.exists():
        try:
            ckpt = io.load_torch(resume_path, str(device))
        except ValueError as err:  # unreadable or not plain data: never used, overwritten below
            log.warning("ignoring the resume checkpoint: %s", err)
    if ckpt is not None and resumable(ckpt, run.config, run.index, run.cfg):
        restore_(run.module, run.optimizer, ckpt)
        run.start_epoch = run.resumed_from = int(ckpt["epoch"])
        run.history, run.pretrain = list(ckpt["history"]), list(ckpt["pretrain"])
        log.info("resuming from %s at epoch %d", resume_path, run.start_epoch)
        return
    if ckpt is not None:
        log.warning("ignoring %s: other config, scans or format", resume_path)
    log.info("pretraining RefNet on %s (%d steps)", run.pretrain_scan, run.cfg.pretrain_steps)
    row = run.index.scans.index(run.pretrain_scan)
    run.pretrain = pretrain_reference(
        run.module.model, run.data, row, run.cfg, device, run.amp, progress and run.rank0
    )
    run.start_epoch, run.history = 0, []
    if run.rank0:
        io.save_torch(resume_path, run.record(0))


def wrap_ddp(run: TrainRun) -> None:
    """Set ``run.ddp`` (DDP wrapper under torchrun, else the module) and ``run.gather``."""
    run.ddp, run.gather = run.module, None
    if run.dist.enabled:
        from torch.nn.parallel import DistributedDataParallel

        device = run.dist.device
        ids = [device] if device.type == "cuda" else None
        run.ddp = DistributedDataParallel(run.module, device_ids=ids)
        run.gather = _all_gather_autograd
    log.info(
        "parameters %s; %d training scans, K=%d x S=%d, %d process(es), %s, amp=%s",
        parameter_counts(run.module.model),
        len(run.index.scans),
        run.k,
        run.cfg.samples_per_scan,
        run.dist.world,
        run.dist.device,
        run.amp,
    )


def run_epoch(run: TrainRun, epoch: int) -> dict:
    """Train one epoch (every scan once); append and return its row of mean loss terms."""
    cfg, dist_info, device = run.cfg, run.dist, run.dist.device
    t0 = time.perf_counter()
    phase, phase_epoch, weights = epoch_phase(cfg, epoch)
    freeze_geometry_(run.module, phase == "color")
    lrs = learning_rates(cfg, phase_epoch)
    for group in run.optimizer.param_groups:
        group["lr"] = lrs[group["name"]]
    ramp = latent_ramp(cfg, phase_epoch)
    per_rank = run.k // dist_info.world
    lo = dist_info.rank * per_rank
    sums = torch.zeros(len(LOSS_TERMS), dtype=torch.float64)
    batches = epoch_batches(len(run.index.scans), run.k, cfg.seed, epoch)
    for b, rows in enumerate(batches):
        mine, slots = rows[lo : lo + per_rank], list(range(lo, lo + per_rank))
        key = (cfg.seed, 3, epoch, b)
        extra = landmark_extra_rows(len(run.index.scans), rows, run.extra, key)
        extra = extra[dist_info.rank :: dist_info.world]
        batch = gather_batch(run.data, mine, slots, cfg.samples_per_scan, key, device, extra)
        ids = run.index.ids([run.index.scans[r] for r in mine + extra], device)
        terms = train_step(
            run.ddp, run.optimizer, batch, ids, weights, ramp, run.amp, run.gather, cfg.code_bound
        )
        zero = torch.zeros((), device=device)
        vec = torch.stack([terms.get(t, zero).float() for t in LOSS_TERMS])
        sums += _mean_over_ranks(vec, dist_info).double().cpu()
    row = {
        **({"phase": phase} if cfg.schedule == "sequential" else {}),
        "epoch": epoch,
        **dict(zip(LOSS_TERMS, (sums / len(batches)).tolist(), strict=True)),
        "lr_net": lrs["net"],
        "seconds": time.perf_counter() - t0,
    }
    run.history.append(row)
    return row


def save_progress(run: TrainRun, epoch: int, resume_path: Path, out_dir: Path) -> None:
    """After ``epoch`` (from 0): every ``checkpoint_every`` epochs and after the last one, the
    resume checkpoint and losses.csv (rank 0)."""
    done = epoch + 1
    if not run.rank0 or (done % run.cfg.checkpoint_every and done != total_epochs(run.cfg)):
        return
    row = run.history[-1]
    log.info("epoch %d: %s", epoch, {t: f"{row[t]:.4g}" for t in LOSS_TERMS})
    io.save_torch(resume_path, run.record(done))
    io.write_table(out_dir / "losses.csv", losses_table(run.history, run.pretrain))


def finish_run(run: TrainRun, out_dir: Path, resume_path: Path) -> float:
    """Write model.pt and the other outputs (rank 0), remove the resume checkpoint; returns
    the largest weight difference between processes (0 for one process)."""
    diff = _max_weight_difference(run.module, run.dist)
    if run.rank0:
        ck = run.record(total_epochs(run.cfg))
        ck["ddp_max_weight_diff"] = diff
        ck["processes"] = run.dist.world
        ck["landmarks"] = run.data.landmarks.cpu()  # rows: index.scans (for fitting's term)
        write_outputs(out_dir, ck)
        if resume_path.exists():
            resume_path.unlink()
    return diff


def run_training(
    model_cfg: ModelConfig,
    cfg: TrainConfig,
    sheet: pd.DataFrame,
    sample_paths: Mapping[str, str | os.PathLike],
    out_dir: str | os.PathLike,
    resume_path: str | os.PathLike,
    device: torch.device | str | None = None,
    progress: bool = True,
    on_epoch_end: Callable[[int, dict], None] | None = None,
) -> TrainResult:
    """Pretrain RefNet, train, write ``out_dir``/{model.pt, index.json, losses.csv, loss.png}.

    ``resume_path`` gets a checkpoint every ``cfg.checkpoint_every`` epochs; a run finding a
    compatible one there continues from it (and removes it when done). Under ``torchrun`` each
    process takes ``K / world`` scans of every mini-batch (DDP). ``on_epoch_end(epoch, row)``
    is called after every epoch (tests use it to interrupt).
    """
    from tqdm import tqdm

    start_time = time.perf_counter()
    out_dir, resume_path = Path(out_dir), Path(resume_path)
    run = setup_run(model_cfg, cfg, sheet, sample_paths, device)
    resume_or_pretrain(run, resume_path, progress)
    wrap_ddp(run)
    epochs = total_epochs(cfg)
    show = progress and run.rank0
    bar = tqdm(range(run.start_epoch, epochs), desc="train", disable=not show,
               initial=run.start_epoch, total=epochs)  # fmt: skip
    for epoch in bar:
        row = run_epoch(run, epoch)
        bar.set_postfix(sdf=f"{row['sdf']:.4g}", total=f"{row['total']:.4g}")
        save_progress(run, epoch, resume_path, out_dir)
        if on_epoch_end is not None:
            on_epoch_end(epoch, row)
    diff = finish_run(run, out_dir, resume_path)
    seconds = time.perf_counter() - start_time
    return TrainResult(
        run.history, run.pretrain, run.pretrain_scan, seconds, run.resumed_from, diff
    )

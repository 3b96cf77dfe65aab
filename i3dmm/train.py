"""Training of i3DMM (paper "Training", "Optimization" and "Training Details").

1. RefNet pretraining on one (mouth-open) training scan: SDF loss of f_r(x) alone.
2. Joint training of RefNet, DeformNet, ColorNet, the latent tables and the learnable ear points
   with :func:`i3dmm.losses.total_loss`; Adam with three parameter groups as the official code
   (networks ``lr_net``, latents + ear points ``lr_latent``, RefNet ``lr_ref``), all multiplied
   by ``lr_factor`` every ``lr_interval`` epochs. One epoch visits every training scan once,
   in mini-batches of ``scans_per_batch`` scans x ``samples_per_scan`` samples.

Every random choice is drawn from generators seeded by ``(seed, epoch, batch, slot)``, so a run
resumed from a checkpoint repeats exactly what an uninterrupted run does, and a run split over
``torchrun`` processes draws the same samples as one process with the same global batch.
bf16 autocast (CPU and CUDA) with fp32 master weights; ``precision: fp32`` turns it off.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import torch
from torch import nn

from i3dmm import io
from i3dmm.config import from_mapping, to_mapping
from i3dmm.contract import COLOR_HAIRSTYLES, HAIRSTYLES, LEFT_EAR, RIGHT_EAR, color_hairstyle
from i3dmm.losses import LossWeights, fill_covered_ears, sdf_loss, total_loss
from i3dmm.model import I3DMM, LATENT_TABLES, LatentTables, ModelConfig

__all__ = [
    "Checkpoint",
    "LatentIndex",
    "ModelConfig",
    "TrainConfig",
    "TrainData",
    "load_checkpoint",
    "run_training",
    "train_step",
]

LOSS_TERMS = ("total", "sdf", "color", "deform", "latent", "landmark")
CHECKPOINT_FORMAT = 1
log = logging.getLogger("i3dmm.train")


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (config section ``train``); defaults are the CPU demo values.

    The paper's values (``config/paper.yaml``): 64 scans x 16384 samples, 1000 epochs, lr 5e-4
    halved every 250 epochs (official: latents 1e-3, RefNet 1e-4 while training jointly).
    """

    #: Seed of the network/latent initialisation and of all sampling.
    seed: int = 0
    #: Joint-training epochs (paper: 1000).
    epochs: int = 300
    #: K, scans per mini-batch (paper: 64); capped at the number of training scans.
    scans_per_batch: int = 8
    #: S, random samples drawn per scan and batch (official: 16384).
    samples_per_scan: int = 2048
    #: Learning rate of DeformNet and ColorNet (paper: 5e-4).
    lr_net: float = 5e-4
    #: Learning rate of the latent tables and ear points (official: 1e-3).
    lr_latent: float = 1e-3
    #: Learning rate of RefNet during joint training (official: 1e-4).
    lr_ref: float = 1e-4
    #: Epochs between learning-rate decays (paper: 250).
    lr_interval: int = 100
    #: Decay factor (paper: 0.5).
    lr_factor: float = 0.5
    #: RefNet pretraining steps on the pretraining scan (0 = none; official: 2000 epochs).
    pretrain_steps: int = 200
    #: Samples per pretraining step.
    pretrain_samples: int = 16384
    #: Learning rate of the pretraining (official: 5e-4).
    pretrain_lr: float = 5e-4
    #: Scan id for the pretraining; "" picks the first training scan (sorted) whose expression
    #: is ``pretrain_expression``, or the first training scan when none has it.
    pretrain_scan: str = ""
    #: Expression of the pretraining scan (paper: a mouth-open scan).
    pretrain_expression: str = "mouth_open"
    #: Write the resume checkpoint every this many epochs (and at the end).
    checkpoint_every: int = 25
    #: Epochs over which w_r ramps up linearly from 0 (official: 100; 0 = no ramp).
    latent_ramp_epochs: int = 100
    #: Divide the latent term by S, the official per-sample normalisation of DeepSDF/i3DMM.
    latent_per_sample: bool = True
    #: Project latent rows onto the ball of this radius after each step (official 1; 0 = off).
    code_bound: float = 1.0
    #: "auto" = bf16 autocast (CPU and CUDA) with fp32 master weights, "fp32" = no autocast.
    precision: Literal["auto", "bf16", "fp32"] = "auto"
    #: Torch CPU threads (0 = leave torch's default); the rule passes its thread count.
    threads: int = 0
    #: Processes for ``torchrun`` (DDP: gloo on CPU, NCCL on CUDA); the rule reads this.
    processes: int = 1
    #: Loss weights and SDF clamp.
    loss: LossWeights = field(default_factory=LossWeights)
    #: "joint" (the paper): everything trains together. "sequential" (the supplementary's
    #: ablation): ``epochs`` epochs of RefNet + DeformNet + geometry codes without the colour
    #: loss, then ``epochs`` epochs of ColorNet + colour codes alone with the geometry frozen.
    schedule: Literal["joint", "sequential"] = "joint"

    def check(self) -> None:
        positive = (
            "epochs",
            "scans_per_batch",
            "samples_per_scan",
            "lr_interval",
            "pretrain_samples",
            "checkpoint_every",
            "processes",
        )
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"train.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr_net", "lr_latent", "lr_ref", "pretrain_lr", "lr_factor"):
            if not getattr(self, name) > 0:
                raise ValueError(f"train.{name} must be > 0, got {getattr(self, name)}")
        for name in ("pretrain_steps", "latent_ramp_epochs", "threads"):
            if getattr(self, name) < 0:
                raise ValueError(f"train.{name} must be >= 0, got {getattr(self, name)}")
        if self.code_bound < 0:
            raise ValueError(f"train.code_bound must be >= 0, got {self.code_bound}")
        if self.loss.clamp <= 0:
            raise ValueError(f"train.loss.clamp must be > 0, got {self.loss.clamp}")


# ---------------------------------------------------------------------------------------------
# Sheet-to-latent index


@dataclass(frozen=True)
class LatentIndex:
    """Which latent-table rows each training scan uses.

    ``subjects``/``expressions`` sorted; ``hairstyles`` = contract HAIRSTYLES (geoH rows),
    ``color_hairstyles`` = COLOR_HAIRSTYLES (colH rows); ``scans`` sorted training scan ids
    (row order of the ear points); ``meta`` scan -> {subject, expression, hairstyle}.
    """

    subjects: tuple[str, ...]
    expressions: tuple[str, ...]
    scans: tuple[str, ...]
    meta: Mapping[str, Mapping[str, str]]
    hairstyles: tuple[str, ...] = HAIRSTYLES
    color_hairstyles: tuple[str, ...] = COLOR_HAIRSTYLES

    @classmethod
    def from_sheet(cls, sheet: pd.DataFrame) -> LatentIndex:
        """Build from the ``split == train`` rows of a scan sheet."""
        for col in ("scan", "subject", "expression", "hairstyle", "split"):
            if col not in sheet.columns:
                raise ValueError(f"sheet lacks column {col!r}")
        train = sheet[sheet["split"] == "train"]
        if len(train) == 0:
            raise ValueError("sheet has no split == train scans")
        bad = sorted(set(train["hairstyle"]) - set(HAIRSTYLES))
        if bad:
            raise ValueError(f"sheet has hairstyles {bad}, expected {HAIRSTYLES}")
        meta = {
            str(r.scan): {
                "subject": str(r.subject),
                "expression": str(r.expression),
                "hairstyle": str(r.hairstyle),
            }
            for r in train.itertuples()
        }
        return cls(
            subjects=tuple(sorted(set(train["subject"]))),
            expressions=tuple(sorted(set(train["expression"]))),
            scans=tuple(sorted(meta)),
            meta=meta,
        )

    def rows(self, scan: str) -> dict[str, int]:
        """Table rows of one training scan: {geo_id, geo_ex, geo_h, col_id, col_h}."""
        if scan not in self.meta:
            raise ValueError(f"scan {scan!r} is not a training scan of this model")
        m = self.meta[scan]
        return self.rows_for(m["subject"], m["expression"], m["hairstyle"])

    def rows_for(self, subject: str, expression: str, hairstyle: str) -> dict[str, int]:
        """Table rows for names (ValueError naming an unknown subject/expression/hairstyle)."""
        for what, value, known in (
            ("subject", subject, self.subjects),
            ("expression", expression, self.expressions),
            ("hairstyle", hairstyle, self.hairstyles),
        ):
            if value not in known:
                raise ValueError(f"{what} {value!r} is not in the model's {what}s {known}")
        sid = self.subjects.index(subject)
        return {
            "geo_id": sid,
            "geo_ex": self.expressions.index(expression),
            "geo_h": self.hairstyles.index(hairstyle),
            "col_id": sid,
            "col_h": self.color_hairstyles.index(color_hairstyle(hairstyle)),
        }

    def ids(self, scans: list[str], device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
        """Row indices for ``scans``: {table: (B,) long} for :meth:`LatentTables.codes`."""
        rows = [self.rows(s) for s in scans]
        return {
            k: torch.tensor([r[k] for r in rows], dtype=torch.long, device=device)
            for k in LATENT_TABLES
        }

    def to_json(self) -> dict:
        """JSON form (``results/model/index.json``): names -> rows, and every scan's rows."""
        return {
            "subjects": list(self.subjects),
            "expressions": list(self.expressions),
            "hairstyles": list(self.hairstyles),
            "color_hairstyles": list(self.color_hairstyles),
            "scans": {
                s: dict(self.meta[s], color_hairstyle=color_hairstyle(self.meta[s]["hairstyle"]))
                | self.rows(s)
                | {"row": i}
                for i, s in enumerate(self.scans)
            },
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> LatentIndex:
        meta = {
            s: {k: v[k] for k in ("subject", "expression", "hairstyle")}
            for s, v in data["scans"].items()
        }
        return cls(
            subjects=tuple(data["subjects"]),
            expressions=tuple(data["expressions"]),
            scans=tuple(sorted(meta)),
            meta=meta,
            hairstyles=tuple(data["hairstyles"]),
            color_hairstyles=tuple(data["color_hairstyles"]),
        )


# ---------------------------------------------------------------------------------------------
# Data


@dataclass
class TrainData:
    """All training samples in memory; per scan ``points`` (N_k, 3), ``sdf`` (N_k,),
    ``rgb`` (N_k, 3), and ``landmarks`` (n, 16, 3) with NaN rows for covered ears."""

    scans: list[str]
    points: list[torch.Tensor]
    sdf: list[torch.Tensor]
    rgb: list[torch.Tensor]
    landmarks: torch.Tensor


def load_training_data(index: LatentIndex, sample_paths: Mapping[str, str | os.PathLike]):
    """Read ``results/samples/{scan}.npz`` of every training scan of ``index``."""
    missing = [s for s in index.scans if s not in sample_paths]
    if missing:
        raise ValueError(f"sample_paths lacks training scans {missing}")
    pts, sdf, rgb, lms = [], [], [], []
    for scan in index.scans:
        d = io.read_npz(sample_paths[scan])
        for key in ("points", "sdf", "rgb", "landmarks"):
            if key not in d:
                raise ValueError(f"samples of scan {scan!r} lack key {key!r}")
        n = len(d["points"])
        if d["points"].shape != (n, 3) or d["sdf"].shape != (n,) or d["rgb"].shape != (n, 3):
            raise ValueError(f"samples of scan {scan!r}: points/sdf/rgb shapes disagree")
        if n == 0 or d["landmarks"].shape != (16, 3):
            raise ValueError(f"samples of scan {scan!r}: no points or landmarks not (16, 3)")
        pts.append(torch.from_numpy(np.asarray(d["points"], np.float32)))
        sdf.append(torch.from_numpy(np.asarray(d["sdf"], np.float32)))
        rgb.append(torch.from_numpy(np.asarray(d["rgb"], np.float32)))
        lms.append(np.asarray(d["landmarks"], np.float32))
    return TrainData(list(index.scans), pts, sdf, rgb, torch.from_numpy(np.stack(lms)))


def _generator(*key: int) -> torch.Generator:
    state = np.random.SeedSequence([int(k) for k in key]).generate_state(2)
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))


def epoch_batches(n_scans: int, batch: int, seed: int, epoch: int) -> list[list[int]]:
    """One epoch's mini-batches of scan rows: a seeded permutation cut into ``batch``-sized
    pieces, the last one filled up from the start of the permutation (all equally big)."""
    perm = torch.randperm(n_scans, generator=_generator(seed, 1, epoch)).tolist()
    n_batches = math.ceil(n_scans / batch)
    padded = perm + perm[: n_batches * batch - n_scans]
    return [padded[i * batch : (i + 1) * batch] for i in range(n_batches)]


def gather_batch(
    data: TrainData,
    rows: list[int],
    slots: list[int],
    samples: int,
    key: tuple[int, ...],
    device: torch.device,
) -> dict[str, torch.Tensor]:
    """``samples`` random samples (with replacement) of each scan in ``rows``.

    The scan in slot ``slots[i]`` of a global batch draws from a generator seeded by
    ``key + (slot,)``, so the draw does not depend on how the batch is split over processes.
    Returns points (B, S, 3), sdf (B, S), rgb (B, S, 3), landmarks (B, 16, 3), scan_rows (B,).
    """
    pts, sdf, rgb = [], [], []
    for r, slot in zip(rows, slots, strict=True):
        idx = torch.randint(len(data.points[r]), (samples,), generator=_generator(*key, slot))
        pts.append(data.points[r][idx])
        sdf.append(data.sdf[r][idx])
        rgb.append(data.rgb[r][idx])
    return {
        "points": torch.stack(pts).to(device),
        "sdf": torch.stack(sdf).to(device),
        "rgb": torch.stack(rgb).to(device),
        "landmarks": data.landmarks[rows].to(device),
        "scan_rows": torch.tensor(rows, dtype=torch.long, device=device),
    }


# ---------------------------------------------------------------------------------------------
# The trainable whole and one step


class TrainModule(nn.Module):
    """Model + latent tables + learnable ear points (n_scans, 2, 3): what Adam optimises and
    DDP wraps. ``forward`` computes the full training loss of one (local) mini-batch."""

    def __init__(self, model: I3DMM, latents: LatentTables, ear_points: torch.Tensor):
        super().__init__()
        self.model = model
        self.latents = latents
        self.ear_points = nn.Parameter(ear_points.clone())

    def forward(
        self,
        batch: Mapping[str, torch.Tensor],
        ids: Mapping[str, torch.Tensor],
        weights: LossWeights,
        latent_scale: float,
        gather: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """batch from :func:`gather_batch`, ids from :meth:`LatentIndex.ids` -> total, terms.

        The K scans' points and their 16 landmarks go through DeformNet in one batched pass;
        ``gather`` (DDP) collects the mapped landmarks of all processes for the pairwise loss.
        """
        z_geo, z_col = self.latents.codes(dict(ids))
        points = batch["points"]
        s = points.shape[1]
        lms = fill_covered_ears(batch["landmarks"], self.ear_points[batch["scan_rows"]])
        x = torch.cat([points, lms], dim=1)  # (B, S + 16, 3)
        delta_all = self.model.deform(x, z_geo)
        x_ref = x + delta_all
        pts_ref = x_ref[:, :s]
        lm_ref = x_ref[:, s:]
        if gather is not None:
            lm_ref = gather(lm_ref)
        return total_loss(
            weights,
            self.model.reference_sdf(pts_ref),
            batch["sdf"],
            self.model.color(pts_ref, z_col),
            batch["rgb"],
            delta_all[:, :s],
            z_geo,
            z_col,
            landmarks_ref=lm_ref,
            latent_scale=latent_scale,
        )


def autocast_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype for ``precision`` on ``device`` (None = fp32, no autocast)."""
    if precision not in ("auto", "bf16", "fp32"):
        raise ValueError(f"precision must be auto, bf16 or fp32, got {precision!r}")
    return None if precision == "fp32" else torch.bfloat16


def train_step(
    module: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: Mapping[str, torch.Tensor],
    ids: Mapping[str, torch.Tensor],
    weights: LossWeights,
    latent_scale: float = 1.0,
    amp_dtype: torch.dtype | None = torch.bfloat16,
    gather: Callable[[torch.Tensor], torch.Tensor] | None = None,
    code_bound: float = 0.0,
) -> dict[str, torch.Tensor]:
    """One optimiser step on one mini-batch: forward (autocast ``amp_dtype``), backward, Adam,
    code-bound projection. ``module`` is a :class:`TrainModule` or its DDP wrapper.
    Returns the detached loss terms (see :func:`i3dmm.losses.total_loss`)."""
    device = batch["points"].device
    optimizer.zero_grad(set_to_none=True)
    with torch.autocast(
        device.type, dtype=amp_dtype or torch.float32, enabled=amp_dtype is not None
    ):
        total, terms = module(batch, ids, weights, latent_scale, gather)
    total.backward()
    optimizer.step()
    if code_bound > 0:
        getattr(module, "module", module).latents.renormalize_(code_bound)
    return terms


def pretrain_reference(
    model: I3DMM,
    data: TrainData,
    row: int,
    cfg: TrainConfig,
    device: torch.device,
    amp_dtype: torch.dtype | None,
    progress: bool = False,
) -> list[float]:
    """Fit RefNet alone to one scan (the paper's initialisation): clamped-L1 SDF loss of
    f_r(x), ``cfg.pretrain_steps`` Adam steps of ``cfg.pretrain_samples`` samples.
    Returns the per-step losses."""
    from tqdm import tqdm

    opt = torch.optim.Adam(model.ref_net.parameters(), lr=cfg.pretrain_lr)
    losses = []
    bar = tqdm(range(cfg.pretrain_steps), desc="pretrain RefNet", disable=not progress)
    for step in bar:
        b = gather_batch(data, [row], [0], cfg.pretrain_samples, (cfg.seed, 2, step), device)
        opt.zero_grad(set_to_none=True)
        with torch.autocast(
            device.type, dtype=amp_dtype or torch.float32, enabled=amp_dtype is not None
        ):
            loss = sdf_loss(model.reference_sdf(b["points"]), b["sdf"], cfg.loss.clamp)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if step % 20 == 0:
            bar.set_postfix(sdf=f"{losses[-1]:.4g}")
    return losses


def make_optimizer(module: TrainModule, cfg: TrainConfig) -> torch.optim.Adam:
    """Adam with the official code's three groups: nets, latents + ear points, RefNet."""
    nets = list(module.model.deform_net.parameters()) + list(module.model.color_net.parameters())
    codes = list(module.latents.parameters()) + [module.ear_points]
    return torch.optim.Adam(
        [
            {"params": nets, "lr": cfg.lr_net, "name": "net"},
            {"params": codes, "lr": cfg.lr_latent, "name": "latent"},
            {"params": list(module.model.ref_net.parameters()), "lr": cfg.lr_ref, "name": "ref"},
        ]
    )


def learning_rates(cfg: TrainConfig, epoch: int) -> dict[str, float]:
    """Step schedule: initial * factor ** (epoch // interval), per group (epoch from 0)."""
    f = cfg.lr_factor ** (epoch // cfg.lr_interval)
    return {"net": cfg.lr_net * f, "latent": cfg.lr_latent * f, "ref": cfg.lr_ref * f}


def latent_scale(cfg: TrainConfig, epoch: int) -> float:
    """Multiplier of w_r at ``epoch``: linear warm-up ramp times 1/S if per-sample."""
    ramp = 1.0 if cfg.latent_ramp_epochs == 0 else min(1.0, (epoch + 1) / cfg.latent_ramp_epochs)
    return ramp / (cfg.samples_per_scan if cfg.latent_per_sample else 1.0)


def total_epochs(cfg: TrainConfig) -> int:
    """Epochs of the whole run: ``epochs``, twice that for the sequential schedule."""
    return cfg.epochs * (2 if cfg.schedule == "sequential" else 1)


def epoch_phase(cfg: TrainConfig, epoch: int) -> tuple[str, int, LossWeights]:
    """(phase, epoch within the phase, loss weights) of ``epoch`` under ``cfg.schedule``.

    Phases: "joint"; or "geometry" (no colour loss) then "color" (colour loss only).
    """
    if cfg.schedule == "joint":
        return "joint", epoch, cfg.loss
    if epoch < cfg.epochs:
        return "geometry", epoch, dataclasses.replace(cfg.loss, color=0.0)
    w = dataclasses.replace(cfg.loss, sdf=0.0, deform=0.0, landmark=0.0)
    return "color", epoch - cfg.epochs, w


def freeze_geometry_(module: TrainModule, frozen: bool) -> None:
    """(Un)freeze RefNet, DeformNet, the geometry codes and the ear points (in place)."""
    geo = [module.model.ref_net, module.model.deform_net]
    geo += [getattr(module.latents, n) for n in ("geo_id", "geo_ex", "geo_h")]
    for part in geo:
        part.requires_grad_(not frozen)
    module.ear_points.requires_grad_(not frozen)


def initial_ear_points(landmarks: torch.Tensor) -> torch.Tensor:
    """(n, 16, 3) landmarks with NaN rows -> (n, 2, 3) start of the learnable ear points: the
    mean of each ear's annotated landmarks over all scans where it is visible (0 if none)."""
    out = []
    for ear in (LEFT_EAR, RIGHT_EAR):
        pts = landmarks[:, ear].reshape(-1, 3)
        ok = ~torch.isnan(pts).any(-1)
        out.append(pts[ok].mean(0) if ok.any() else torch.zeros(3))
    return torch.stack(out).expand(len(landmarks), 2, 3).clone()


def choose_pretrain_scan(index: LatentIndex, cfg: TrainConfig) -> str:
    """The RefNet pretraining scan: ``cfg.pretrain_scan`` or the first training scan with
    ``cfg.pretrain_expression`` (else the first training scan)."""
    if cfg.pretrain_scan:
        if cfg.pretrain_scan not in index.meta:
            raise ValueError(f"train.pretrain_scan {cfg.pretrain_scan!r} is not a training scan")
        return cfg.pretrain_scan
    for scan in index.scans:
        if index.meta[scan]["expression"] == cfg.pretrain_expression:
            return scan
    log.warning(
        "no training scan has expression %r; pretraining on %s",
        cfg.pretrain_expression,
        index.scans[0],
    )
    return index.scans[0]


# ---------------------------------------------------------------------------------------------
# Distributed helpers (torchrun sets WORLD_SIZE / RANK / LOCAL_RANK)


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def enabled(self) -> bool:
        return self.world > 1


def setup_distributed(device: torch.device | str | None = None) -> DistInfo:
    """Initialise the process group under torchrun (NCCL on CUDA, gloo on CPU).

    Without torchrun (``WORLD_SIZE`` unset or 1): one process, ``device`` or CUDA if available.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(device)
    if world <= 1:
        return DistInfo(0, 1, device)
    import torch.distributed as dist

    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device.type == "cuda":
        device = torch.device("cuda", local)
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return DistInfo(dist.get_rank(), dist.get_world_size(), device)


class _AllGather(torch.autograd.Function):
    """Concatenate every process's (B, ...) tensor along dim 0; the backward sums the
    gradients of all processes and returns this process's slice (works on gloo)."""

    @staticmethod
    def forward(ctx, t):
        import torch.distributed as dist

        parts = [torch.empty_like(t) for _ in range(dist.get_world_size())]
        dist.all_gather(parts, t.contiguous())
        ctx.rank, ctx.size = dist.get_rank(), t.shape[0]
        return torch.cat(parts, dim=0)

    @staticmethod
    def backward(ctx, grad):
        import torch.distributed as dist

        grad = grad.contiguous().clone()
        dist.all_reduce(grad)
        return grad[ctx.rank * ctx.size : (ctx.rank + 1) * ctx.size]


def _all_gather_autograd(t: torch.Tensor) -> torch.Tensor:
    return _AllGather.apply(t)


def _mean_over_ranks(t: torch.Tensor, dist_info: DistInfo) -> torch.Tensor:
    if not dist_info.enabled:
        return t
    import torch.distributed as dist

    t = t.clone()
    dist.all_reduce(t)
    return t / dist_info.world


def _max_weight_difference(module: nn.Module, dist_info: DistInfo) -> float:
    """Largest |w - w_rank0| over all parameters and ranks (0 when the ranks agree)."""
    if not dist_info.enabled:
        return 0.0
    import torch.distributed as dist

    worst = torch.zeros((), device=dist_info.device)
    for p in module.parameters():
        ref = p.detach().clone()
        dist.broadcast(ref, 0)
        worst = torch.maximum(worst, (p.detach() - ref).abs().max())
    dist.all_reduce(worst, op=dist.ReduceOp.MAX)
    return float(worst)


# ---------------------------------------------------------------------------------------------
# Checkpoints


_RESUME_INDIFFERENT = ("threads", "processes", "checkpoint_every", "epochs")


def _config_copy(model_cfg: ModelConfig, train_cfg: TrainConfig) -> dict:
    return {"model": to_mapping(model_cfg), "train": to_mapping(train_cfg)}


def _resumable(ckpt: Mapping[str, Any], config: dict, index: LatentIndex) -> bool:
    def strip(c):
        return {
            "model": c["model"],
            "train": {k: v for k, v in c["train"].items() if k not in _RESUME_INDIFFERENT},
        }

    return (
        ckpt.get("format") == CHECKPOINT_FORMAT
        and strip(ckpt["config"]) == strip(config)
        and ckpt["index"] == index.to_json()
        and ckpt["epoch"] <= config["train"]["epochs"]
    )


def _checkpoint(
    module: TrainModule,
    optimizer: torch.optim.Optimizer,
    epoch: int,
    config: dict,
    index: LatentIndex,
    history: list[dict],
    pretrain: list[float],
    pretrain_scan: str,
) -> dict:
    return {
        "format": CHECKPOINT_FORMAT,
        "epoch": epoch,
        "model": module.model.state_dict(),
        "latents": module.latents.state_dict(),
        "ear_points": module.ear_points.detach().cpu().clone(),
        "optimizer": optimizer.state_dict(),
        "config": config,
        "index": index.to_json(),
        "history": list(history),
        "pretrain": list(pretrain),
        "pretrain_scan": pretrain_scan,
    }


@dataclass
class Checkpoint:
    """A trained model loaded by :func:`load_checkpoint` (eval mode, on ``device``).

    ``latents`` holds the trained tables, ``ear_points`` (n_scans, 2, 3), ``index`` maps sheet
    names to rows, ``config`` = {"model": ..., "train": ...} as trained, ``history`` the
    per-epoch losses.
    """

    model: I3DMM
    latents: LatentTables
    index: LatentIndex
    config: dict
    ear_points: torch.Tensor
    history: list[dict]
    epoch: int

    def codes(self, scans: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Trained codes of training scans: z_geo (B, Dg), z_col (B, Dc)."""
        device = self.ear_points.device
        with torch.no_grad():
            return self.latents.codes(self.index.ids(list(scans), device))

    def mean_codes(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean over the training scans of their codes: z_geo (Dg,), z_col (Dc,)."""
        z_geo, z_col = self.codes(list(self.index.scans))
        return z_geo.mean(0), z_col.mean(0)

    def mean_table_rows(self) -> dict[str, torch.Tensor]:
        """Mean row of every latent table: {geo_id: (D,), ...} (e.g. to start a fit)."""
        return {k: getattr(self.latents, k).weight.detach().mean(0) for k in LATENT_TABLES}


def load_checkpoint(path: str | os.PathLike, device: torch.device | str = "cpu") -> Checkpoint:
    """Load ``results/model/model.pt`` (or a resume checkpoint) as a :class:`Checkpoint`."""
    data = io.load_torch(path, map_location=str(device))
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{str(path)!r} is not an i3dmm checkpoint (format {CHECKPOINT_FORMAT})")

    model_cfg = from_mapping(ModelConfig, data["config"]["model"])
    index = LatentIndex.from_json(data["index"])
    model = I3DMM(model_cfg)
    model.load_state_dict(data["model"])
    latents = LatentTables(
        len(index.subjects),
        len(index.expressions),
        len(index.hairstyles),
        len(index.color_hairstyles),
        model_cfg,
    )
    latents.load_state_dict(data["latents"])
    model.to(device).eval()
    latents.to(device).eval()
    return Checkpoint(
        model=model,
        latents=latents,
        index=index,
        config=data["config"],
        ear_points=data["ear_points"].to(device),
        history=data["history"],
        epoch=data["epoch"],
    )


# ---------------------------------------------------------------------------------------------
# Outputs


def losses_table(history: list[dict], pretrain: list[float]) -> pd.DataFrame:
    """losses.csv: one row per pretraining step (phase ``pretrain``, sdf only) and one per
    training epoch (phase ``joint``, or ``geometry``/``color`` for the sequential schedule: all
    terms, learning rate, seconds)."""
    rows = [{"phase": "pretrain", "epoch": i, "sdf": v, "total": v} for i, v in enumerate(pretrain)]
    rows += [{"phase": "joint", **h} for h in history]  # sequential rows carry their phase
    cols = ["phase", "epoch", *LOSS_TERMS, "lr_net", "seconds"]
    return pd.DataFrame(rows, columns=cols)


def plot_losses(history: list[dict], pretrain: list[float]):
    """Loss curves (log scale): RefNet pretraining and the joint terms per epoch."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4))
    ax0, ax1 = fig.subplots(1, 2)
    if pretrain:
        ax0.semilogy(pretrain)
    ax0.set(title="RefNet pretraining", xlabel="step", ylabel="SDF L1")
    if history:
        ep = [h["epoch"] for h in history]
        for term in LOSS_TERMS:
            vals = [h[term] for h in history]
            if any(v > 0 for v in vals):
                ax1.semilogy(ep, vals, label=term)
        ax1.legend()
    ax1.set(title="joint training (unweighted terms)", xlabel="epoch")
    return fig


def write_outputs(out_dir: Path, ckpt: dict) -> None:
    """model.pt, index.json, losses.csv, loss.png under ``out_dir`` (atomic writers)."""
    io.save_torch(out_dir / "model.pt", ckpt)
    io.write_json(out_dir / "index.json", ckpt["index"])
    io.write_table(out_dir / "losses.csv", losses_table(ckpt["history"], ckpt["pretrain"]))
    io.save_figure(out_dir / "loss.png", plot_losses(ckpt["history"], ckpt["pretrain"]))


# ---------------------------------------------------------------------------------------------
# The whole training


@dataclass
class TrainResult:
    history: list[dict]
    pretrain: list[float]
    pretrain_scan: str
    seconds: float
    resumed_from: int | None
    ddp_max_weight_diff: float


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
    """Pretrain RefNet, train jointly, write ``out_dir``/{model.pt, index.json, losses.csv,
    loss.png}. ``resume_path`` gets a checkpoint every ``cfg.checkpoint_every`` epochs; a run
    finding a compatible one there continues from it (and removes it when done).
    Under ``torchrun`` each process takes ``K / world`` scans of every mini-batch (DDP).
    ``on_epoch_end(epoch, row)`` is called after every epoch (tests use it to interrupt).
    """
    from tqdm import tqdm

    start_time = time.perf_counter()
    cfg.check()
    model_cfg.check()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    dist_info = setup_distributed(device)
    device = dist_info.device
    rank0 = dist_info.rank == 0
    out_dir, resume_path = Path(out_dir), Path(resume_path)
    amp = autocast_dtype(cfg.precision, device)

    index = LatentIndex.from_sheet(sheet)
    data = load_training_data(index, sample_paths)
    n = len(index.scans)
    k = min(cfg.scans_per_batch, n)
    if cfg.schedule == "sequential" and dist_info.enabled:
        raise ValueError("train.schedule 'sequential' runs in one process (train.processes: 1)")
    if k % dist_info.world:
        raise ValueError(
            f"train.scans_per_batch ({k} used) must be divisible by the {dist_info.world} processes"
        )
    config = _config_copy(model_cfg, cfg)
    model = I3DMM(model_cfg, seed=cfg.seed)
    latents = LatentTables(
        len(index.subjects),
        len(index.expressions),
        len(HAIRSTYLES),
        len(COLOR_HAIRSTYLES),
        model_cfg,
        seed=cfg.seed + 1,
    )
    module = TrainModule(model, latents, initial_ear_points(data.landmarks)).to(device)
    optimizer = make_optimizer(module, cfg)
    pretrain_scan = choose_pretrain_scan(index, cfg)

    ckpt = io.load_torch(resume_path, str(device)) if resume_path.exists() else None
    resumed_from = None
    if ckpt is not None and _resumable(ckpt, config, index):
        module.model.load_state_dict(ckpt["model"])
        module.latents.load_state_dict(ckpt["latents"])
        with torch.no_grad():
            module.ear_points.copy_(ckpt["ear_points"])
        optimizer.load_state_dict(ckpt["optimizer"])
        start_epoch, history, pretrain = ckpt["epoch"], list(ckpt["history"]), ckpt["pretrain"]
        resumed_from = start_epoch
        log.info("resuming from %s at epoch %d", resume_path, start_epoch)
    else:
        if ckpt is not None:
            log.warning("ignoring %s: other config, scans or format", resume_path)
        log.info("pretraining RefNet on %s (%d steps)", pretrain_scan, cfg.pretrain_steps)
        row = index.scans.index(pretrain_scan)
        pretrain = pretrain_reference(model, data, row, cfg, device, amp, progress and rank0)
        start_epoch, history = 0, []
        if rank0:
            io.save_torch(
                resume_path,
                _checkpoint(module, optimizer, 0, config, index, history, pretrain, pretrain_scan),
            )

    ddp = module
    gather = None
    if dist_info.enabled:
        from torch.nn.parallel import DistributedDataParallel

        ddp = DistributedDataParallel(
            module, device_ids=[device] if device.type == "cuda" else None
        )
        gather = _all_gather_autograd
    counts = {
        k_: sum(p.numel() for p in getattr(model, k_).parameters())
        for k_ in ("ref_net", "deform_net", "color_net")
    }
    log.info(
        "parameters %s; %d training scans, K=%d x S=%d, %d process(es), %s, amp=%s",
        counts,
        n,
        k,
        cfg.samples_per_scan,
        dist_info.world,
        device,
        amp,
    )

    per_rank = k // dist_info.world
    epochs = total_epochs(cfg)
    bar = tqdm(
        range(start_epoch, epochs),
        desc="train",
        disable=not (progress and rank0),
        initial=start_epoch,
        total=epochs,
    )
    for epoch in bar:
        t0 = time.perf_counter()
        phase, phase_epoch, weights = epoch_phase(cfg, epoch)
        freeze_geometry_(module, phase == "color")
        lrs = learning_rates(cfg, phase_epoch)
        for group in optimizer.param_groups:
            group["lr"] = lrs[group["name"]]
        scale = latent_scale(cfg, phase_epoch)
        sums = torch.zeros(len(LOSS_TERMS), dtype=torch.float64)
        batches = epoch_batches(n, k, cfg.seed, epoch)
        for b, rows in enumerate(batches):
            lo = dist_info.rank * per_rank
            mine, slots = rows[lo : lo + per_rank], list(range(lo, lo + per_rank))
            batch = gather_batch(
                data, mine, slots, cfg.samples_per_scan, (cfg.seed, 3, epoch, b), device
            )
            ids = index.ids([index.scans[r] for r in mine], device)
            terms = train_step(
                ddp, optimizer, batch, ids, weights, scale, amp, gather, cfg.code_bound
            )
            vec = torch.stack(
                [terms.get(t, torch.zeros((), device=device)).float() for t in LOSS_TERMS]
            )
            sums += _mean_over_ranks(vec, dist_info).double().cpu()
        means = (sums / len(batches)).tolist()
        row = {
            **({"phase": phase} if cfg.schedule == "sequential" else {}),
            "epoch": epoch,
            **dict(zip(LOSS_TERMS, means, strict=True)),
            "lr_net": lrs["net"],
            "seconds": time.perf_counter() - t0,
        }
        history.append(row)
        bar.set_postfix(sdf=f"{row['sdf']:.4g}", total=f"{row['total']:.4g}")
        done = epoch + 1
        if rank0 and (done % cfg.checkpoint_every == 0 or done == epochs):
            log.info("epoch %d: %s", epoch, {t: f"{row[t]:.4g}" for t in LOSS_TERMS})
            ck = _checkpoint(
                module, optimizer, done, config, index, history, pretrain, pretrain_scan
            )
            io.save_torch(resume_path, ck)
            io.write_table(out_dir / "losses.csv", losses_table(history, pretrain))
        if on_epoch_end is not None:
            on_epoch_end(epoch, row)

    diff = _max_weight_difference(module, dist_info)
    if rank0:
        ck = _checkpoint(module, optimizer, epochs, config, index, history, pretrain, pretrain_scan)
        ck["ddp_max_weight_diff"] = diff
        ck["processes"] = dist_info.world
        write_outputs(out_dir, ck)
        if resume_path.exists():
            resume_path.unlink()
    return TrainResult(
        history, pretrain, pretrain_scan, time.perf_counter() - start_time, resumed_from, diff
    )

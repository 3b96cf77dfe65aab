"""Training settings: the ``train`` section of the config as a frozen dataclass."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from i3dmm.geometry.frame import mm_to_units
from i3dmm.model.losses import LossWeights
from i3dmm.model.precision import Precision


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (config section ``train``); the defaults are the demo's values.

    The paper's values (``config/paper.yaml``): mini-batches of 64 scans, 1000 epochs, lr 5e-4
    halved every 250 epochs; official code: 16384 samples per scan, latents 1e-3, RefNet 1e-4
    while training jointly.
    """

    #: Seed of the network/latent initialisation and of all sampling.
    seed: int = 0
    #: Joint-training epochs (paper: 1000).
    epochs: int = 200
    #: K, scans per mini-batch (paper: 64); capped at the number of training scans.
    scans_per_batch: int = 8
    #: S, random samples drawn per scan and batch, half with SDF > 0 and half with SDF <= 0
    #: (DeepSDF/official loader). The scan's 16 landmarks enter the SDF loss (target 0) on top
    #: of them (official: 16384 rows per scan, of which the last 16 are the landmarks).
    samples_per_scan: int = 2048
    #: Ours (0 = off, as the official code): this many more training scans per step (seeded
    #: draw among the others) whose 16 landmarks alone, no samples, go through DeformNet and
    #: join the pairwise landmark term: (K + E)(K + E - 1) / 2 landmark pairs per step for the
    #: price of 16 points per extra scan (official: K = 64, 2016 pairs).
    landmark_scans: int = 0
    #: Learning rate of DeformNet and ColorNet (paper: 5e-4).
    lr_net: float = 5e-4
    #: Learning rate of the latent tables and ear points (official: 1e-3).
    lr_latent: float = 1e-3
    #: Learning rate of RefNet during joint training (official: 1e-4).
    lr_ref: float = 1e-4
    #: Epochs between learning-rate decays (paper: 250).
    lr_interval: int = 80
    #: Decay factor (paper: 0.5).
    lr_factor: float = 0.5
    #: RefNet pretraining steps on the pretraining scan (0 = none). The official code trains
    #: RefNet alone on the one-scan reference split, one batch per epoch, for the spec's
    #: NumEpochs (1001 in headModel/specs.json).
    pretrain_steps: int = 200
    #: Samples per pretraining step (half SDF > 0, half <= 0; plus the scan's visible
    #: landmarks at SDF 0, as in training).
    pretrain_samples: int = 16384
    #: Learning rate of the pretraining (official: 5e-4) ...
    pretrain_lr: float = 5e-4
    #: ... multiplied by ``lr_factor`` every this many steps (official: 250 epochs of one step;
    #: the demo's 200 steps therefore run at a constant rate).
    pretrain_lr_interval: int = 250
    #: Scan id for the pretraining; "" picks the first training scan (sorted) whose expression
    #: is ``pretrain_expression``, or the first training scan when none has it.
    pretrain_scan: str = ""
    #: Expression of the pretraining scan (paper: a mouth-open scan).
    pretrain_expression: str = "mouth_open"
    #: Write the resume checkpoint every this many epochs (and at the end).
    checkpoint_every: int = 20
    #: Epochs over which w_r ramps up linearly, w_r min(1, epoch / ramp) with epochs counted
    #: from 1 (official: 100; 0 = no ramp). The latent term itself is the mean over the
    #: batch's scans of ||z_geo|| + ||z_col|| (:func:`i3dmm.model.losses.latent_loss`).
    latent_ramp_epochs: int = 100
    #: Project latent rows onto the ball of this radius after each step (0 = off). The official
    #: code bounds the rows at 1 with ``nn.Embedding(max_norm=1)`` (renormalised on lookup).
    code_bound: float = 1.0
    #: "auto" = bf16 autocast with fp32 master weights where the device runs bf16 natively
    #: (CUDA, CPUs with AMX or AVX512-BF16; :func:`i3dmm.model.precision.native_bf16`), fp32
    #: elsewhere; "bf16" = bf16 autocast always; "fp32" = no autocast.
    precision: Precision = "auto"
    #: Torch CPU threads (0 = leave torch's default); the rule passes its thread count.
    threads: int = 0
    #: Processes for ``torchrun`` (DDP: gloo on CPU, NCCL on CUDA); the rule reads this.
    processes: int = 1
    #: Loss weights and SDF clamp (``loss.clamp`` in model units).
    loss: LossWeights = field(default_factory=LossWeights)
    #: The SDF clamp t in millimetres (official: 0.1 units of its frame, about 27 mm): the
    #: trainer converts it with the training samples' ``mm_per_unit`` into ``loss.clamp``, so
    #: the clamp is one physical size whatever the frame. None: ``loss.clamp`` as given.
    clamp_mm: float | None = 27.0
    #: "joint" (the paper): everything trains together. "sequential" (the paper's ablation
    #: without joint training; the official code's geometry-only then colour-only runs):
    #: ``epochs`` epochs of RefNet + DeformNet + geometry codes without the colour loss, then
    #: ``epochs`` epochs of ColorNet + colour codes alone with the geometry frozen.
    schedule: Literal["joint", "sequential"] = "joint"

    def with_clamp_in_units(self, mm_per_unit: float | None) -> TrainConfig:
        """This config with ``loss.clamp`` = ``clamp_mm`` in units of a frame of
        ``mm_per_unit`` mm per unit (unchanged when ``clamp_mm`` is None)."""
        if self.clamp_mm is None:
            return self
        if mm_per_unit is None:
            raise ValueError(
                "train.clamp_mm needs samples that record mm_per_unit (re-run the sample rule)"
            )
        clamp = mm_to_units(self.clamp_mm, mm_per_unit)
        return dataclasses.replace(self, loss=dataclasses.replace(self.loss, clamp=clamp))

    def check(self) -> None:
        positive = (
            "epochs",
            "scans_per_batch",
            "samples_per_scan",
            "lr_interval",
            "pretrain_samples",
            "pretrain_lr_interval",
            "checkpoint_every",
            "processes",
        )
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"train.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr_net", "lr_latent", "lr_ref", "pretrain_lr", "lr_factor"):
            if not getattr(self, name) > 0:
                raise ValueError(f"train.{name} must be > 0, got {getattr(self, name)}")
        for name in ("pretrain_steps", "latent_ramp_epochs", "threads", "landmark_scans"):
            if getattr(self, name) < 0:
                raise ValueError(f"train.{name} must be >= 0, got {getattr(self, name)}")
        if self.code_bound < 0:
            raise ValueError(f"train.code_bound must be >= 0, got {self.code_bound}")
        if self.clamp_mm is not None and not self.clamp_mm > 0:
            raise ValueError(f"train.clamp_mm must be > 0 or null, got {self.clamp_mm}")
        if self.loss.clamp <= 0:
            raise ValueError(f"train.loss.clamp must be > 0, got {self.loss.clamp}")
        if self.loss.deform_grad_every < 1:
            raise ValueError(
                f"train.loss.deform_grad_every must be >= 1, got {self.loss.deform_grad_every}"
            )

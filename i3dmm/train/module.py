"""The trainable whole (networks, latent tables, ear points), one optimiser step, the schedules.

Adam with the official code's three learning rates as parameter groups (networks ``lr_net``,
latents + ear points ``lr_latent``, RefNet ``lr_ref``), all multiplied by ``lr_factor`` every
``lr_interval`` epochs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

import torch
from torch import nn

from i3dmm.contract import LEFT_EAR, RIGHT_EAR
from i3dmm.model.latents import LatentTables
from i3dmm.model.losses import (
    LossWeights,
    deformation_gradient_loss,
    fill_covered_ears,
    total_loss,
)
from i3dmm.model.networks import I3DMM
from i3dmm.train.config import TrainConfig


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
        latent_ramp: float,
        gather: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """batch from :func:`i3dmm.train.data.gather_batch`, ids from
        :meth:`i3dmm.model.checkpoint.LatentIndex.ids` -> total, terms.

        The K scans' S points and their 16 landmarks (covered ears: the learnable points) go
        through DeformNet in one batched pass (two with the deformation-gradient term on every
        k-th sample, :meth:`_deform`). As in the official code (``reshapeForCentroids``)
        the landmarks also enter the SDF loss with target 0 and the deformation term, not the
        colour loss. ``gather`` (DDP) collects the mapped landmarks of all processes for the
        pairwise loss. ``ids`` and the batch's ``landmarks`` may hold E more scans than its
        samples (``train.landmark_scans``): their landmarks alone join the pairwise term.
        """
        z_all, z_col = self.latents.codes(dict(ids))
        points, sdf, rgb = batch["points"], batch["sdf"], batch["rgb"]
        k = points.shape[0]  # scans with samples; any further rows: landmark-only scans
        z_geo, z_col = z_all[:k], z_col[:k]
        s = points.shape[1]
        lms_all = fill_covered_ears(batch["landmarks"], self.ear_points[batch["scan_rows"]])
        lms = lms_all[:k]
        x, delta, grad_term, order = self._deform(points, lms, z_geo, weights)
        if order is not None:  # the samples in x's order (per-point losses are means)
            sdf, rgb = sdf[:, order], rgb[:, order]
        x_ref = x + delta
        sdf_gt = torch.cat([sdf, sdf.new_zeros(lms.shape[:2])], dim=1)
        lm_ref = x_ref[:, s:]
        if len(lms_all) > k:  # landmark-only scans join the pairwise term
            extra = lms_all[k:]
            lm_ref = torch.cat([lm_ref, extra + self.model.deform(extra, z_all[k:])])
        if gather is not None:
            lm_ref = gather(lm_ref)
        return total_loss(
            weights,
            self.model.reference_sdf(x_ref),
            sdf_gt,
            self.model.color(x_ref[:, :s], z_col),
            rgb,
            delta,
            z_geo,
            z_col,
            landmarks_ref=lm_ref,
            latent_ramp=latent_ramp,
            deform_grad=grad_term,
        )

    def _deform(self, points, lms, z_geo, weights: LossWeights):
        """DeformNet on the K scans' samples (K, S, 3) and landmarks (K, 16, 3) with codes
        ``z_geo`` -> x (K, S + 16, 3), delta (K, S + 16, 3), the deformation-gradient term (None
        when off) and the order (S,) of the samples in x (None: as given).

        One batched pass, or, with the term on every k-th sample only, those first through
        their own pass, so that the double backward covers them alone."""
        s, every = points.shape[1], weights.deform_grad_every
        if weights.deform_grad > 0 and every > 1 and s > 1:
            order = gradient_first(s, every, points.device)
            points = points[:, order]
            n = len(range(0, s, every))
            head = points[:, :n].detach().requires_grad_(True)
            delta_head = self.model.deform(head, z_geo)
            rest = torch.cat([points[:, n:], lms], dim=1)
            delta = torch.cat([delta_head, self.model.deform(rest, z_geo)], dim=1)
            x = torch.cat([head, rest], dim=1)
            return x, delta, deformation_gradient_loss(head, delta_head), order
        if weights.deform_grad > 0:  # the gradient term differentiates delta by the points
            points = points.detach().requires_grad_(True)
        x = torch.cat([points, lms], dim=1)
        delta = self.model.deform(x, z_geo)
        grad_term = None
        if weights.deform_grad > 0:  # official: on the S samples, not the landmarks
            grad_term = deformation_gradient_loss(points, delta[:, :s])
        return x, delta, grad_term, None


def gradient_first(samples: int, every: int, device=None) -> torch.Tensor:
    """A permutation (samples,) long of the sample indices: every ``every``-th sample (0,
    every, 2 every, ...) first, then the others in their order."""
    idx = torch.arange(samples, device=device)
    pick = idx % every == 0
    return torch.cat([idx[pick], idx[~pick]])


def train_step(
    module: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: Mapping[str, torch.Tensor],
    ids: Mapping[str, torch.Tensor],
    weights: LossWeights,
    latent_ramp: float = 1.0,
    amp_dtype: torch.dtype | None = torch.bfloat16,
    gather: Callable[[torch.Tensor], torch.Tensor] | None = None,
    code_bound: float = 0.0,
) -> dict[str, torch.Tensor]:
    """One optimiser step on one mini-batch: forward (autocast ``amp_dtype``), backward, Adam,
    code-bound projection. ``module`` is a :class:`TrainModule` or its DDP wrapper;
    ``latent_ramp`` multiplies w_r (:func:`latent_ramp`).
    Returns the detached loss terms (see :func:`i3dmm.model.losses.total_loss`)."""
    device = batch["points"].device
    optimizer.zero_grad(set_to_none=True)
    with torch.autocast(
        device.type, dtype=amp_dtype or torch.float32, enabled=amp_dtype is not None
    ):
        total, terms = module(batch, ids, weights, latent_ramp, gather)
    total.backward()
    optimizer.step()
    if code_bound > 0:
        getattr(module, "module", module).latents.renormalize_(code_bound)
    return terms


def make_optimizer(module: TrainModule, cfg: TrainConfig) -> torch.optim.Adam:
    """Adam with the official code's three rates as groups: nets, latents + ear points, RefNet."""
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


def latent_ramp(cfg: TrainConfig, epoch: int) -> float:
    """Multiplier of w_r at ``epoch`` (from 0): min(1, (epoch + 1) / ramp), the official
    ``min(1, epoch / 100)`` with epochs counted from 1; 1 without a ramp."""
    if cfg.latent_ramp_epochs == 0:
        return 1.0
    return min(1.0, (epoch + 1) / cfg.latent_ramp_epochs)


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

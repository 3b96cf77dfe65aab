"""Fitting the trained model to a test scan (paper section 4.1, "Reconstruction").

The network is frozen; only the scan's geometry and colour codes ``z_geo``, ``z_col`` are
optimised with Adam on the scan's SDF + colour samples, minimising the training loss without
the landmark term (geometry, deformation, colour, latent regulariser:
:func:`i3dmm.model.losses.total_loss`). As in the official code (``fit_i3DMM_to_mesh.py``) each
step draws a random subset of the samples, the two codes have their own Adam optimiser, the
learning rate drops by ``lr_decay`` once, at ``lr_decay_at`` of the iterations, and the latent
term is w_r (mean(z_geo^2) + mean(z_col^2)) (:func:`i3dmm.model.losses.fit_latent_loss`).
The other terms are the training ones (the official fitting code averages its colour L1 over
the 3 channels as well as the points, a third of the training term; ours keeps the training
term).

Start: the official code starts from random codes N(0, 0.01^2) (``fit.init: normal``). Ours by
default (``mean``, ``hairstyle``) starts from the mean training codes, a point of the learned
code distribution that the hairstyle starts (``hairstyle``, face completion) build on. On
a small model trained on analytic spheres both starts end within 1 % of each other's loss
(80 and 400 iterations); on head scans the difference is not measured. Restarts perturb the
start; the best fit is kept.

Staying where the model was trained (ours, off by default and in config/paper.yaml): the
training code bound per table part (``code_bound``), a Gaussian prior of the trained latent
tables (``prior``) and a landmark term (``landmark``, a departure from the paper), see
:mod:`i3dmm.inference.fit_terms`. The paper's step size is 5e-4 (section 4.1); the official
fitting code calls its ``reconstruct`` with lr 5e-3 over 800 iterations (default ``--iters``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from i3dmm.model.losses import LossWeights, fit_latent_loss, total_loss
from i3dmm.model.precision import autocast as autocast_ctx

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FitConfig:
    """Latent fitting settings (section ``fit`` of the config)."""

    #: Adam iterations per restart (official code: 800).
    iterations: int = 80
    #: Samples drawn per iteration (official code: 16384).
    samples_per_step: int = 2048
    #: Initial learning rate (official code: 5e-3 for 800 iterations, paper: 5e-4; the demo's
    #: 10x fewer iterations take a 10x larger rate than the official, so the codes can travel
    #: as far) ...
    lr: float = 5e-2
    #: ... multiplied by lr_decay once at lr_decay_at * iterations (official: 0.1 at 0.5).
    lr_decay: float = 0.1
    lr_decay_at: float = 0.5
    #: Number of fits from perturbed starts; the one with the lowest final loss is kept.
    restarts: int = 1
    #: Std of the start perturbation of restarts after the first (the first starts unperturbed).
    restart_std: float = 0.01
    #: Samples used to compare restarts and starts (a fixed subset, same for every restart).
    eval_samples: int = 8192
    #: Start: "mean" = the mean training codes; "hairstyle" = also try the mean codes with the
    #: hairstyle parts (geo_h, col_h) replaced by each trained hairstyle's rows, and start from
    #: the candidate with the lowest loss on the eval samples (one forward pass each);
    #: "normal" = random codes N(0, init_std^2) as the official code.
    init: Literal["mean", "hairstyle", "normal"] = "hairstyle"
    #: Std of the "normal" start (official: 0.01).
    init_std: float = 0.01
    #: bf16 autocast for the network passes where the device runs bf16 natively (training's
    #: "auto"); fp32 elsewhere and when false.
    autocast: bool = True
    #: Seed of the sample draws, the "normal" start and the restart perturbations.
    seed: int = 0
    #: Ours (0 = off, as the paper and official code): after every step each part of the codes
    #: (geo_id, geo_ex, geo_h, col_id, col_h) is projected onto the ball of this radius, the
    #: bound training keeps every table row in (train.code_bound).
    code_bound: float = 0.0
    #: Ours (0 = off): weight of a Gaussian prior from the trained latent tables, added for
    #: each code as prior x (z - mean)^T cov^-1 (z - mean) / D (i3dmm.model.prior.CodePrior;
    #: per table the rows' mean and covariance, block diagonal). 3e-6 (ours) on the demo kept
    #: the fits nearer the trained codes: face correspondence about 40% better than rigid
    #: (bench/README.md, "fit_variants") ...
    prior: float = 3e-6
    #: ... whose covariance gets prior_floor x the rows' mean variance on its diagonal: leaving
    #: the span of the trained rows costs 1 / prior_floor times more than moving within it.
    prior_floor: float = 0.01
    #: Ours, a departure from the paper (0 = off): weight of a landmark term, the mean distance
    #: (model units) of the scan's visible landmarks, mapped to the reference, from where the
    #: training scans' landmarks land there on average (needs a model that stores them).
    landmark: float = 0.0

    def check(self) -> None:
        if self.iterations < 1 or self.samples_per_step < 1 or self.eval_samples < 1:
            raise ValueError("fit.iterations, fit.samples_per_step, fit.eval_samples must be >= 1")
        if self.lr <= 0 or not 0 < self.lr_decay <= 1 or not 0 <= self.lr_decay_at <= 1:
            raise ValueError("fit.lr must be > 0, fit.lr_decay in (0, 1], lr_decay_at in [0, 1]")
        if self.restarts < 1 or self.restart_std < 0 or self.init_std < 0:
            raise ValueError("fit.restarts must be >= 1, fit.restart_std and init_std >= 0")
        if self.code_bound < 0 or self.prior < 0 or self.landmark < 0:
            raise ValueError("fit.code_bound, fit.prior and fit.landmark must be >= 0")
        if not self.prior_floor > 0:
            raise ValueError(f"fit.prior_floor must be > 0, got {self.prior_floor}")


@dataclass(frozen=True)
class FitResult:
    """A fitted scan: codes (D_geo,), (D_col,), per-iteration loss terms of the kept restart,
    each restart's final loss, and the wall time."""

    z_geo: torch.Tensor
    z_col: torch.Tensor
    history: list[dict[str, float]]
    restart_losses: list[float]
    seconds: float


@dataclass(frozen=True)
class FitSamples:
    """One scan's samples on the fitting device: x (N, 3), sdf (N,), rgb (N, 3)."""

    x: torch.Tensor
    sdf: torch.Tensor
    rgb: torch.Tensor

    def __len__(self) -> int:
        return len(self.x)


def _loss(model, weights, x, sdf, rgb, zg, zc, autocast, device):
    """The fitting loss of codes zg (D_geo,), zc (D_col,) on x (N, 3), sdf (N,), rgb (N, 3)."""
    with autocast_ctx(device, autocast):
        out = model(x[None], zg[None], zc[None])
    return total_loss(
        weights,
        out["sdf"].float(),
        sdf[None],
        out["rgb"].float(),
        rgb[None],
        out["delta"].float(),
        zg[None],
        zc[None],
        latent_term=fit_latent_loss,
    )


def fit_inputs(model, points, sdf, rgb, z_geo_init, z_col_init, device: torch.device):
    """Check and convert: points (N, 3), sdf (N,), rgb (N, 3), codes (D_geo,), (D_col,) ->
    (:class:`FitSamples` on ``device``, z_geo_init, z_col_init as float32 CPU tensors)."""
    points = np.asarray(points, dtype=np.float32)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"points must be a non-empty (N, 3) array, got {points.shape}")
    n = len(points)
    sdf = np.asarray(sdf, dtype=np.float32).reshape(-1)
    rgb = np.asarray(rgb, dtype=np.float32)
    if sdf.shape != (n,):
        raise ValueError(f"sdf must be ({n},), got {sdf.shape}")
    if rgb.shape != (n, 3):
        raise ValueError(f"rgb must be ({n}, 3), got {rgb.shape}")
    z_geo_init = torch.as_tensor(z_geo_init, dtype=torch.float32).reshape(-1)
    z_col_init = torch.as_tensor(z_col_init, dtype=torch.float32).reshape(-1)
    for name, z, dim in (
        ("z_geo_init", z_geo_init, getattr(model, "geo_dim", None)),
        ("z_col_init", z_col_init, getattr(model, "col_dim", None)),
    ):
        if dim is not None and z.shape != (dim,):
            raise ValueError(f"{name} must have shape ({dim},), got {tuple(z.shape)}")
    samples = FitSamples(*(torch.from_numpy(a).to(device) for a in (points, sdf, rgb)))
    return samples, z_geo_init.cpu(), z_col_init.cpu()


def _objective(model, weights, data: FitSamples, cfg: FitConfig, code_losses, dev):
    """objective(idx, zg, zc) -> (loss, terms): the fitting loss (+ each of ``code_losses``,
    name -> f(z_geo, z_col), logged under its name) on the samples ``idx``."""

    def objective(idx, zg, zc):
        x, s, c = data.x[idx], data.sdf[idx], data.rgb[idx]
        loss, terms = _loss(model, weights, x, s, c, zg, zc, cfg.autocast, dev)
        for name, fn in code_losses.items():
            extra = fn(zg, zc)
            loss = loss + extra
            terms = dict(terms, **{name: extra.detach()}, total=loss.detach())
        return loss, terms

    return objective


def fit_once(objective, zg0, zc0, n: int, cfg: FitConfig, gen, dev, label: int = 0, project=None):
    """One Adam run from codes zg0 (D_geo,), zc0 (D_col,) over samples 0..n-1 ->
    (z_geo, z_col, per-iteration terms); each iteration draws ``samples_per_step`` indices.
    ``project(zg, zc)``, if given, constrains the codes in place after the start and every
    step."""
    zg = zg0.clone().to(dev).requires_grad_(True)
    zc = zc0.clone().to(dev).requires_grad_(True)
    if project is not None:
        project(zg, zc)
    opts = [torch.optim.Adam([zg], lr=cfg.lr), torch.optim.Adam([zc], lr=cfg.lr)]
    decay_step = int(round(cfg.lr_decay_at * cfg.iterations))
    per_step = min(cfg.samples_per_step, n)
    history = []
    for it in range(cfg.iterations):
        if it == decay_step and cfg.lr_decay != 1.0:
            for group in (g for opt in opts for g in opt.param_groups):
                group["lr"] = cfg.lr * cfg.lr_decay
        idx = torch.randint(0, n, (per_step,), generator=gen).to(dev)
        loss, terms = objective(idx, zg, zc)
        for opt in opts:
            opt.zero_grad(set_to_none=True)
        loss.backward()
        for opt in opts:
            opt.step()
        if project is not None:
            project(zg, zc)
        history.append({k: float(v) for k, v in terms.items()})
        if it % 50 == 0 or it == cfg.iterations - 1:
            log.info("restart %d iteration %d loss %.5f", label, it, history[-1]["total"])
    return zg.detach().cpu(), zc.detach().cpu(), history


def fit_latents(
    model: torch.nn.Module,
    points: np.ndarray,
    sdf: np.ndarray,
    rgb: np.ndarray,
    z_geo_init: torch.Tensor,
    z_col_init: torch.Tensor,
    cfg: FitConfig,
    weights: LossWeights,
    device: str = "cpu",
    code_loss: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
    code_losses: dict[str, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] | None = None,
) -> FitResult:
    """Optimise one scan's codes with the network frozen.

    ``points`` (N, 3) model frame, ``sdf`` (N,), ``rgb`` (N, 3) in [0, 1] (a scan's samples),
    ``z_geo_init`` (D_geo,), ``z_col_init`` (D_col,) the start. ``code_loss(z_geo, z_col) ->
    scalar`` (1-D codes), if given, is added to the loss (e.g. the hairstyle regulariser of
    face completion, :func:`i3dmm.apps.completion.hairstyle_regularizer`), as is each of
    ``code_losses`` (name -> the same kind of function, logged under its name; the terms of
    :func:`i3dmm.inference.fit_terms.code_terms`). ``cfg.code_bound`` > 0 projects each part of
    the codes (the model's table sizes) onto that ball after every step. With several restarts
    the one with the lowest loss on ``eval_samples`` fixed samples is kept.
    Returns a :class:`FitResult` with codes on the CPU.
    """
    from i3dmm.inference.fit_terms import part_projection

    dev = torch.device(device)
    data, zg0, zc0 = fit_inputs(model, points, sdf, rgb, z_geo_init, z_col_init, dev)
    model = model.to(dev).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    losses = dict(code_losses or {}) | ({"code": code_loss} if code_loss is not None else {})
    objective = _objective(model, weights, data, cfg, losses, dev)
    project = part_projection(model.cfg, cfg.code_bound) if cfg.code_bound > 0 else None
    gen = torch.Generator().manual_seed(cfg.seed)
    eval_idx = torch.randperm(len(data), generator=gen)[: cfg.eval_samples].to(dev)
    start = time.perf_counter()
    best, restart_losses = None, []
    for r in range(cfg.restarts):
        noise_g = torch.randn(zg0.shape, generator=gen) * cfg.restart_std * (r > 0)
        noise_c = torch.randn(zc0.shape, generator=gen) * cfg.restart_std * (r > 0)
        zg, zc, history = fit_once(objective, zg0 + noise_g, zc0 + noise_c, len(data), cfg, gen,
                                   dev, r, project)  # fmt: skip
        if cfg.restarts == 1:  # nothing to compare: skip the extra pass
            final = history[-1]["total"]
        else:
            with torch.no_grad():
                final = float(objective(eval_idx, zg.to(dev), zc.to(dev))[0])
        restart_losses.append(final)
        if best is None or final < best[0]:
            best = (final, zg, zc, history)
    _, zg, zc, history = best
    return FitResult(zg, zc, history, restart_losses, time.perf_counter() - start)


def pick_device() -> str:
    """``"cuda"`` when a GPU is visible, else ``"cpu"``."""
    return "cuda" if torch.cuda.is_available() else "cpu"


def fit_start(ckpt, samples: dict, cfg: FitConfig, weights: LossWeights, device: str = "cpu"):
    """The start codes z_geo (D_geo,), z_col (D_col,) of ``cfg.init`` (CPU tensors)."""
    z_geo, z_col = ckpt.mean_codes()
    if cfg.init == "normal":
        gen = torch.Generator().manual_seed(cfg.seed)
        z_geo = torch.randn(z_geo.shape, generator=gen) * cfg.init_std
        z_col = torch.randn(z_col.shape, generator=gen) * cfg.init_std
    elif cfg.init == "hairstyle":
        starts = [(z_geo, z_col)] + hairstyle_starts(ckpt, z_geo, z_col)
        losses = start_losses(ckpt.model, samples, starts, cfg, weights, device)
        z_geo, z_col = starts[int(np.argmin(losses))]
        log.info("start losses (mean, then trained hairstyles): %s", np.round(losses, 5).tolist())
    return z_geo.cpu(), z_col.cpu()


def fit_checkpoint(ckpt, samples: dict[str, np.ndarray], cfg: FitConfig, device: str = "cpu"):
    """Fit a trained model (:class:`i3dmm.model.checkpoint.Checkpoint`) to one scan's samples.

    ``samples`` holds ``points`` (N, 3), ``sdf`` (N,), ``rgb`` (N, 3) (a samples npz; and
    ``landmarks`` (16, 3) for ``cfg.landmark``). Starts at :func:`fit_start`; the loss weights
    are the ones the model was trained with; ``cfg.prior`` and ``cfg.landmark`` add the terms
    of :func:`i3dmm.inference.fit_terms.code_terms`.
    Returns a :class:`FitResult`.
    """
    for key in ("points", "sdf", "rgb"):
        if key not in samples:
            raise ValueError(f"samples lack {key!r}")
    from i3dmm.inference.fit_terms import code_terms

    weights = ckpt.loss_weights()
    z_geo, z_col = fit_start(ckpt, samples, cfg, weights, device)
    points, sdf, rgb = samples["points"], samples["sdf"], samples["rgb"]
    terms = code_terms(ckpt, samples.get("landmarks"), cfg, device)
    return fit_latents(ckpt.model, points, sdf, rgb, z_geo, z_col, cfg, weights, device=device,
                       code_losses=terms)  # fmt: skip


def hairstyle_starts(ckpt, z_geo: torch.Tensor, z_col: torch.Tensor) -> list:
    """The mean codes ``z_geo`` (D_geo,), ``z_col`` (D_col,) with their hairstyle parts set to
    each hairstyle the model was trained on -> list of (z_geo, z_col)."""
    from i3dmm.contract import color_hairstyle

    trained = sorted({m["hairstyle"] for m in ckpt.index.meta.values()})
    out = []
    for hair in trained:
        zg, zc = z_geo.clone(), z_col.clone()
        geo_h = ckpt.latents.split_geo(zg)["geo_h"]
        col_h = ckpt.latents.split_col(zc)["col_h"]
        with torch.no_grad():
            geo_h.copy_(ckpt.latents.geo_h.weight[ckpt.index.hairstyles.index(hair)])
            row = ckpt.index.color_hairstyles.index(color_hairstyle(hair))
            col_h.copy_(ckpt.latents.col_h.weight[row])
        out.append((zg.detach(), zc.detach()))
    return out


def start_losses(model, samples, starts, cfg: FitConfig, weights, device="cpu"):
    """The fitting loss of each start ``(z_geo, z_col)`` on the fixed eval samples -> list."""
    n = len(samples["points"])
    gen = torch.Generator().manual_seed(cfg.seed)
    idx = torch.randperm(n, generator=gen)[: cfg.eval_samples].numpy()
    dev = torch.device(device)
    x = torch.as_tensor(np.asarray(samples["points"], np.float32)[idx], device=dev)
    s = torch.as_tensor(np.asarray(samples["sdf"], np.float32).reshape(-1)[idx], device=dev)
    c = torch.as_tensor(np.asarray(samples["rgb"], np.float32)[idx], device=dev)
    model = model.to(dev).eval()
    out = []
    with torch.no_grad():
        for zg, zc in starts:
            loss, _ = _loss(model, weights, x, s, c, zg.to(dev), zc.to(dev), cfg.autocast, dev)
            out.append(float(loss))
    return out


def latents_record(scan: str, result: FitResult, cfg: FitConfig) -> dict:
    """What ``results/fits/{scan}/latents.pt`` holds: codes, restart losses, time, config."""
    from i3dmm.config import to_mapping

    return {
        "scan": scan,
        "z_geo": result.z_geo,
        "z_col": result.z_col,
        "restart_losses": result.restart_losses,
        "seconds": result.seconds,
        "final": result.history[-1] if result.history else {},
        "config": to_mapping(cfg),
    }

"""The fitting terms that keep a fit where the model was trained (ours; all off by default in
config/paper.yaml, whose fit is the paper's): the code bound, the Gaussian prior of the trained
latent tables, the landmark term. :func:`code_terms` builds them for
:func:`i3dmm.inference.fit.fit_latents` from a checkpoint and a :class:`FitConfig`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
import torch

from i3dmm.model.prior import COL_PARTS, GEO_PARTS, NoSpreadError, bound_parts_, code_priors

log = logging.getLogger(__name__)

CodeTerm = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def part_projection(model_cfg, bound: float):
    """project(zg, zc): each table part of z_geo (D_geo,) and z_col (D_col,) onto the ball of
    radius ``bound``, in place (sizes from a :class:`i3dmm.model.networks.ModelConfig`)."""
    geo = [getattr(model_cfg, f"{k}_dim") for k in GEO_PARTS]
    col = [getattr(model_cfg, f"{k}_dim") for k in COL_PARTS]

    def project(zg: torch.Tensor, zc: torch.Tensor) -> None:
        bound_parts_(zg.data, geo, bound)
        bound_parts_(zc.data, col, bound)

    return project


def prior_term(ckpt, weight: float, floor: float, device="cpu") -> CodeTerm:
    """weight x (Mahalanobis^2 / D of z_geo + that of z_col) under the Gaussians of the trained
    latent tables (:func:`i3dmm.model.prior.code_priors`)."""
    geo, col = code_priors(ckpt.latents, ckpt.index, floor)
    geo = type(geo)(geo.mean.to(device), geo.precision.to(device))
    col = type(col)(col.mean.to(device), col.precision.to(device))

    def term(zg: torch.Tensor, zc: torch.Tensor) -> torch.Tensor:
        return weight * (geo.loss(zg) + col.loss(zc))

    return term


def landmark_term(model, landmarks, reference: torch.Tensor, weight: float, device="cpu"):
    """weight x the mean over the scan's visible landmarks of |x + delta(x, z_geo) - r| (model
    units): ``landmarks`` (16, 3) model frame (NaN rows: covered ears, left out), ``reference``
    (16, 3) where training maps them (:meth:`i3dmm.model.checkpoint.Checkpoint.
    reference_landmarks`)."""
    lm = torch.as_tensor(np.asarray(landmarks, np.float32))
    ref = torch.as_tensor(reference, dtype=torch.float32)
    if lm.shape != (16, 3) or ref.shape != (16, 3):
        raise ValueError(f"landmarks and reference must be (16, 3), got {lm.shape}, {ref.shape}")
    keep = torch.isfinite(lm).all(-1) & torch.isfinite(ref).all(-1)
    if not keep.any():
        raise ValueError("the scan has no visible landmark for the landmark term")
    lm, ref = lm[keep].to(device), ref[keep].to(device)

    def term(zg: torch.Tensor, zc: torch.Tensor) -> torch.Tensor:
        mapped = lm + model.deform(lm, zg)
        return weight * (mapped - ref).norm(dim=-1).mean()

    return term


def code_terms(ckpt, landmarks, cfg, device="cpu") -> dict[str, CodeTerm]:
    """The terms ``cfg`` (a :class:`i3dmm.inference.fit.FitConfig`) switches on: ``prior``
    (cfg.prior > 0) and ``landmark`` (cfg.landmark > 0; ``landmarks`` (16, 3) the scan's, in
    the model frame; ValueError when missing)."""
    terms: dict[str, CodeTerm] = {}
    if cfg.prior > 0:
        try:
            terms["prior"] = prior_term(ckpt, cfg.prior, cfg.prior_floor, device)
        except NoSpreadError as e:  # e.g. a model of one training scan: nothing to hold to
            log.warning("fit.prior %g left out: %s", cfg.prior, e)
    if cfg.landmark > 0:
        if landmarks is None:
            raise ValueError("fit.landmark > 0 needs the scan's landmarks (samples 'landmarks')")
        ref = ckpt.reference_landmarks()
        terms["landmark"] = landmark_term(ckpt.model, landmarks, ref, cfg.landmark, device)
    return terms

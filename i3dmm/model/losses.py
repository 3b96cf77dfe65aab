"""The paper's loss terms, each a small pure function, and their weighted sum.

Each term is returned unweighted; :func:`total_loss` applies the weights of
:class:`LossWeights` (defaults from the official code, tarun738/i3DMM ``specs.json``: w_g 1,
w_c 0.25, w_lm 1, w_s 1e-4, w_r 1e-4). As in the official code every per-point term is a mean
over the batch's points (its sums are divided by the number of samples), and the latent
regulariser is the mean over the batch's scans of ||z_geo|| + ||z_col|| (the official code
repeats each scan's codes for its S samples, sums the B x S norms and divides by B x S).
Training and fitting call the same :func:`total_loss`; fitting passes no landmarks and, as the
official fitting code (``fit_i3DMM_to_mesh.py``), the latent term :func:`fit_latent_loss`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from i3dmm.contract import LEFT_EAR, RIGHT_EAR


@dataclass(frozen=True)
class LossWeights:
    """Weights and constants of the loss (part of the ``train`` config section)."""

    #: w_g, geometry (clamped L1 on the SDF).
    sdf: float = 1.0
    #: w_c, colour L1 (official ``colorLossWeight``).
    color: float = 0.25
    #: w_lm, pairwise landmark loss (official ``centroidSupervisionRegularizer``).
    landmark: float = 1.0
    #: w_s, deformation magnitude (official ``XYZMapRegularizationLambda``).
    deform: float = 1e-4
    #: w_r, latent L2 regulariser (official ``CodeRegularizationLambda``).
    latent: float = 1e-4
    #: Weight of the deformation-gradient term :func:`deformation_gradient_loss` (official
    #: ``latentXYZGradientRegularizer``, 0 in the official specs.json and config/paper.yaml;
    #: 0 = off). Ours 1e-3: on the demo it made the test fits' face correspondence better in
    #: mean and both Chamfers smaller (bench/README.md, "fit_variants").
    deform_grad: float = 1e-3
    #: The deformation-gradient term on every k-th sample of each scan (1 = all, as the
    #: official code). Ours 4: on the demo a training step 4.1 -> 2.6-2.8 s (fp32; without the
    #: term 2.5-2.7) with the same tables (bench/README.md, "fit_variants").
    deform_grad_every: int = 4
    #: t, symmetric SDF clamp (paper: 0.1).
    clamp: float = 0.1


def sdf_loss(pred: torch.Tensor, gt: torch.Tensor, clamp: float) -> torch.Tensor:
    """Mean of |cl(pred, t) - cl(gt, t)| with cl(x, t) = min(t, max(x, -t)); any equal shapes."""
    if pred.shape != gt.shape:
        raise ValueError(f"pred {tuple(pred.shape)} and gt {tuple(gt.shape)} differ in shape")
    if clamp <= 0:
        raise ValueError(f"clamp must be > 0, got {clamp}")
    return (pred.clamp(-clamp, clamp) - gt.clamp(-clamp, clamp)).abs().mean()


def color_loss(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """L1 over the 3 channels, mean over points: (..., 3), (..., 3) -> scalar."""
    if pred.shape != gt.shape or pred.shape[-1] != 3:
        raise ValueError(f"pred {tuple(pred.shape)} and gt {tuple(gt.shape)} must be (..., 3)")
    return (pred - gt).abs().sum(-1).mean()


def deformation_loss(delta: torch.Tensor) -> torch.Tensor:
    """Mean Euclidean length of the displacements: (..., 3) -> scalar."""
    if delta.shape[-1] != 3:
        raise ValueError(f"delta must have shape (..., 3), got {tuple(delta.shape)}")
    return delta.norm(dim=-1).mean()


def deformation_gradient_loss(x: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """Mean over points of |d(delta_x + delta_y + delta_z) / dx|_2: the official
    ``latentXYZGradientRegularizer`` term (the gradient of the summed displacement components
    with respect to the query point, i.e. the norm of J^T 1 for the Jacobian J = d delta / dx,
    not its Frobenius norm).

    ``x`` (..., 3) the query points (``requires_grad``), ``delta`` (..., 3) computed from them.
    The gradient graph is kept (``create_graph``), so the term trains the network; the official
    code computes it without, which makes its gradient zero there.
    """
    if delta.shape != x.shape or x.shape[-1] != 3:
        raise ValueError(f"x {tuple(x.shape)} and delta {tuple(delta.shape)} must be (..., 3)")
    if not x.requires_grad:
        raise ValueError("x must require grad (set it before computing delta)")
    (grad,) = torch.autograd.grad(delta.sum(), x, create_graph=True)
    return (grad.square().sum(-1) + 1e-12).sqrt().mean()


def latent_loss(z_geo: torch.Tensor, z_col: torch.Tensor) -> torch.Tensor:
    """Mean over scans of ||z_geo||_2 + ||z_col||_2: (B, Dg), (B, Dc) -> scalar."""
    if z_geo.ndim != 2 or z_col.ndim != 2 or z_geo.shape[0] != z_col.shape[0]:
        raise ValueError(
            f"z_geo {tuple(z_geo.shape)} and z_col {tuple(z_col.shape)} must be (B, D) alike"
        )
    return (z_geo.norm(dim=-1) + z_col.norm(dim=-1)).mean()


def fit_latent_loss(z_geo: torch.Tensor, z_col: torch.Tensor) -> torch.Tensor:
    """The fitting regulariser of the official code: mean(z_geo^2) + mean(z_col^2), the means
    over each code's entries (and over the B scans): (B, Dg), (B, Dc) -> scalar."""
    if z_geo.ndim != 2 or z_col.ndim != 2 or z_geo.shape[0] != z_col.shape[0]:
        raise ValueError(
            f"z_geo {tuple(z_geo.shape)} and z_col {tuple(z_col.shape)} must be (B, D) alike"
        )
    return z_geo.square().mean(-1).mean() + z_col.square().mean(-1).mean()


def fill_covered_ears(landmarks: torch.Tensor, ear_points: torch.Tensor) -> torch.Tensor:
    """Replace the NaN rows of covered ears by the scan's learnable ear point.

    ``landmarks`` (B, 16, 3) with NaN rows where an ear is covered, ``ear_points`` (B, 2, 3)
    (left, right) -> (B, 16, 3): each of the 4 rows of a covered ear becomes that ear's point
    (so a covered ear is compressed to one point in the reference).
    """
    if landmarks.ndim != 3 or landmarks.shape[1:] != (16, 3):
        raise ValueError(f"landmarks must have shape (B, 16, 3), got {tuple(landmarks.shape)}")
    if ear_points.shape != (landmarks.shape[0], 2, 3):
        raise ValueError(f"ear_points must have shape (B, 2, 3), got {tuple(ear_points.shape)}")
    stand_in = torch.cat(
        [
            landmarks[:, : LEFT_EAR.start],
            ear_points[:, 0:1].expand(-1, LEFT_EAR.stop - LEFT_EAR.start, -1),
            ear_points[:, 1:2].expand(-1, RIGHT_EAR.stop - RIGHT_EAR.start, -1),
        ],
        dim=1,
    )
    covered = torch.isnan(landmarks).any(dim=-1, keepdim=True)
    return torch.where(covered, stand_in.to(landmarks.dtype), landmarks)


def landmark_loss(deformed: torch.Tensor) -> torch.Tensor:
    """Pairwise landmark loss on landmarks mapped to the reference (x + delta).

    ``deformed`` (B, L, 3) -> mean over the L landmarks of the mean over scan pairs i < j of
    ||p_i^l - p_j^l||_2 (the official "new weighting"); 0 for B < 2. Covered ears must have
    been replaced by :func:`fill_covered_ears` before deforming.
    """
    if deformed.ndim != 3 or deformed.shape[-1] != 3:
        raise ValueError(f"deformed must have shape (B, L, 3), got {tuple(deformed.shape)}")
    b = deformed.shape[0]
    if b < 2:
        return deformed.sum() * 0.0
    i, j = torch.triu_indices(b, b, offset=1, device=deformed.device)
    diff = deformed[i] - deformed[j]  # (pairs, L, 3)
    # sqrt of a clamped square: no NaN gradient when two landmarks coincide exactly
    dist = (diff.square().sum(-1) + 1e-12).sqrt()
    return dist.mean()


def total_loss(
    weights: LossWeights,
    sdf_pred: torch.Tensor,
    sdf_gt: torch.Tensor,
    rgb_pred: torch.Tensor,
    rgb_gt: torch.Tensor,
    delta: torch.Tensor,
    z_geo: torch.Tensor,
    z_col: torch.Tensor,
    landmarks_ref: torch.Tensor | None = None,
    latent_ramp: float = 1.0,
    latent_term: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] = latent_loss,
    deform_grad: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The weighted sum of all terms and the dict of the unweighted, detached terms.

    ``sdf_pred``/``sdf_gt`` (B, N'), ``rgb_pred``/``rgb_gt`` (B, N, 3), ``delta`` (B, N', 3)
    (training: N' = N samples + the 16 landmarks with SDF target 0), ``z_geo`` (B, Dg),
    ``z_col`` (B, Dc) (the codes of the batch's scans), ``landmarks_ref`` (B', 16, 3)
    landmarks mapped to the reference or None (fitting: no landmark term), ``latent_ramp``
    multiplies w_r (the warm-up ramp), ``latent_term`` is the regulariser
    (:func:`latent_loss` in training, :func:`fit_latent_loss` in fitting).
    ``deform_grad`` the value of :func:`deformation_gradient_loss` or None (not computed).
    Terms: ``sdf``, ``color``, ``deform``, ``latent``, ``landmark``, ``deform_grad``, ``total``.
    """
    terms = {
        "sdf": sdf_loss(sdf_pred, sdf_gt, weights.clamp),
        "color": color_loss(rgb_pred, rgb_gt),
        "deform": deformation_loss(delta),
        "latent": latent_term(z_geo, z_col),
    }
    total = (
        weights.sdf * terms["sdf"]
        + weights.color * terms["color"]
        + weights.deform * terms["deform"]
        + weights.latent * latent_ramp * terms["latent"]
    )
    if landmarks_ref is not None:
        terms["landmark"] = landmark_loss(landmarks_ref)
        total = total + weights.landmark * terms["landmark"]
    if deform_grad is not None:
        terms["deform_grad"] = deform_grad
        total = total + weights.deform_grad * deform_grad
    terms = {k: v.detach() for k, v in terms.items()}
    terms["total"] = total.detach()
    return total, terms

"""Where the training codes are: a Gaussian of the latent tables, the code bound per table, the
reference landmarks, and how much of a code lies outside the training codes' span.

A fitted code that leaves the region of the training codes leaves the region where DeformNet
was taught correspondence (by the landmark term, on training scans only). These are the tools
that keep a fit there (:mod:`i3dmm.inference.fit`) and that measure whether it stayed.
All of them are ours: the official fitting code uses only w_r mean(z^2) (a N(0, I) prior).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from i3dmm.model.losses import fill_covered_ears

#: The parts of each code, in the order of ``z_geo = [geo_id, geo_ex, geo_h]``, ``z_col``.
GEO_PARTS: tuple[str, ...] = ("geo_id", "geo_ex", "geo_h")
COL_PARTS: tuple[str, ...] = ("col_id", "col_h")


@dataclass(frozen=True)
class CodePrior:
    """A Gaussian N(mean, cov) of one code (z_geo or z_col): ``mean`` (D,), ``precision`` (D, D)
    = cov^-1 (block diagonal over the code's tables)."""

    mean: torch.Tensor
    precision: torch.Tensor

    def __post_init__(self):
        d = self.mean.shape
        if len(d) != 1 or self.precision.shape != (d[0], d[0]):
            raise ValueError(
                f"CodePrior: mean must be (D,) and precision (D, D), got {tuple(d)}, "
                f"{tuple(self.precision.shape)}"
            )

    def loss(self, z: torch.Tensor) -> torch.Tensor:
        """Squared Mahalanobis distance over the code length, (z - mean)^T P (z - mean) / D:
        (D,) or (B, D) -> scalar (mean over B). A code drawn from the prior scores 1 on
        average; this is the official mean(z^2) with z whitened by the training codes."""
        if z.shape[-1] != len(self.mean):
            raise ValueError(f"code must have {len(self.mean)} entries, got {tuple(z.shape)}")
        e = z.reshape(-1, len(self.mean)) - self.mean.to(z)
        return ((e @ self.precision.to(z)) * e).sum(-1).mean() / len(self.mean)


class NoSpreadError(ValueError):
    """The trained rows are all alike (e.g. a model of one training scan): no Gaussian."""


def table_gaussian(rows: Sequence[torch.Tensor], floor: float) -> CodePrior:
    """The Gaussian of a code made of independent parts, one (N_k, D_k) table of trained rows
    per part -> :class:`CodePrior` of the (sum D_k)-d code.

    Each part gets its rows' mean and covariance (divided by N_k - 1; 0 for one row) plus
    ``floor`` x the mean variance of all parts' entries on its diagonal, so that directions the
    training rows do not span are allowed but cost 1 / floor times more than a spanned one.
    """
    if not rows:
        raise ValueError("table_gaussian needs at least one table")
    if not floor > 0:
        raise ValueError(f"floor must be > 0, got {floor}")
    rows = [torch.as_tensor(r, dtype=torch.float64) for r in rows]
    for k, r in enumerate(rows):
        if r.ndim != 2 or len(r) == 0:
            raise ValueError(f"table {k} must be a non-empty (N, D) array, got {tuple(r.shape)}")
    covs = [torch.cov(r.T, correction=1) if len(r) > 1 else torch.zeros(r.shape[1], r.shape[1])
            for r in rows]  # fmt: skip
    covs = [c.reshape(r.shape[1], r.shape[1]) for c, r in zip(covs, rows, strict=True)]
    mean_var = float(torch.cat([c.diagonal() for c in covs]).mean())
    if not mean_var > 0:
        raise NoSpreadError("the trained rows have no spread: a prior needs two different rows")
    cov = torch.block_diag(*covs) + floor * mean_var * torch.eye(sum(r.shape[1] for r in rows))
    mean = torch.cat([r.mean(0) for r in rows])
    return CodePrior(mean.float(), torch.linalg.inv(cov).float())


def trained_rows(latents, index) -> dict[str, torch.Tensor]:
    """The rows of each latent table that some training scan uses: {table: (N_k, D_k)}.

    ``latents`` a :class:`i3dmm.model.latents.LatentTables`, ``index`` its
    :class:`i3dmm.model.checkpoint.LatentIndex` (rows nobody trained stay at their random
    start and are left out)."""
    used: dict[str, set[int]] = {k: set() for k in GEO_PARTS + COL_PARTS}
    for scan in index.scans:
        for k, row in index.rows(scan).items():
            used[k].add(row)
    with torch.no_grad():
        return {k: getattr(latents, k).weight[sorted(v)].detach().cpu() for k, v in used.items()}


def code_priors(latents, index, floor: float) -> tuple[CodePrior, CodePrior]:
    """Gaussian priors of z_geo and z_col from the trained latent tables (:func:`table_gaussian`
    over :func:`trained_rows`)."""
    rows = trained_rows(latents, index)
    return (
        table_gaussian([rows[k] for k in GEO_PARTS], floor),
        table_gaussian([rows[k] for k in COL_PARTS], floor),
    )


@torch.no_grad()
def bound_parts_(z: torch.Tensor, dims: Sequence[int], bound: float) -> torch.Tensor:
    """Project each part of a code (D,) (parts of sizes ``dims``, in order) onto the ball of
    radius ``bound``, in place (the training code bound, per table row); returns ``z``."""
    if sum(dims) != z.shape[-1]:
        raise ValueError(f"parts {list(dims)} do not add up to the code length {z.shape[-1]}")
    if not bound > 0:
        raise ValueError(f"bound must be > 0, got {bound}")
    start = 0
    for d in dims:
        part = z[..., start : start + d]
        norm = part.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        part.mul_(torch.clamp(bound / norm, max=1.0))
        start += d
    return z


@torch.no_grad()
def reference_landmarks(
    model, z_geo: torch.Tensor, landmarks: torch.Tensor, ear_points: torch.Tensor
) -> torch.Tensor:
    """Where the training scans' landmarks land in the reference: (16, 3), the mean over scans
    of x + delta(x, z_geo) (covered ears: the scan's learnable ear point, as in training).

    ``z_geo`` (N, Dg), ``landmarks`` (N, 16, 3) with NaN rows for covered ears, ``ear_points``
    (N, 2, 3), all of the same N training scans."""
    if landmarks.ndim != 3 or landmarks.shape[1:] != (16, 3) or len(landmarks) != len(z_geo):
        raise ValueError(f"landmarks must be ({len(z_geo)}, 16, 3), got {tuple(landmarks.shape)}")
    dev = next(model.parameters()).device
    lms = fill_covered_ears(landmarks.float().to(dev), ear_points.float().to(dev))
    ref = lms + model.deform(lms, z_geo.float().to(dev))
    return ref.mean(0).cpu()


def span_share(codes: torch.Tensor, train_codes: torch.Tensor, tol: float = 1e-6) -> torch.Tensor:
    """Share of each code's offset from the training mean that lies outside the span of the
    training codes' offsets: |P_perp e|^2 / |e|^2 for e = code - mean (a fraction of the
    squared length; 0 inside the span, 1 orthogonal to it).

    ``codes`` (M, D), ``train_codes`` (N, D) -> (M,); singular values below ``tol`` x the
    largest do not count as spanned directions."""
    codes = torch.as_tensor(codes, dtype=torch.float64).reshape(-1, train_codes.shape[-1])
    train = torch.as_tensor(train_codes, dtype=torch.float64)
    mean = train.mean(0)
    _, s, vh = torch.linalg.svd(train - mean, full_matrices=False)
    basis = vh[s > tol * s.max()] if len(s) and s.max() > 0 else vh[:0]
    e = codes - mean
    inside = (e @ basis.T) @ basis
    total = e.square().sum(-1).clamp_min(1e-30)
    return ((e - inside).square().sum(-1) / total).float()

"""The five latent tables of the paper (geoId, geoEx, geoH, colId, colH) as embeddings.

``z_geo = [geo_id, geo_ex, geo_h]`` (B, Dg) and ``z_col = [col_id, col_h]`` (B, Dc); the sizes
come from :class:`i3dmm.model.config.ModelConfig`.
"""

from __future__ import annotations

import torch
from torch import nn

from i3dmm.model.config import LATENT_TABLES, ModelConfig


class LatentTables(nn.Module):
    """The five latent tables of the paper, as embeddings.

    ``geo_id`` and ``col_id`` have one row per training subject, ``geo_ex`` one per expression,
    ``geo_h`` one per geometric hairstyle (short, long, cap1, cap2), ``col_h`` one per colour
    hairstyle (nocap, cap1, cap2). Rows are initialised N(0, ``init_std``) from ``seed``.
    """

    def __init__(
        self,
        n_subjects: int,
        n_expressions: int,
        n_hairstyles: int,
        n_color_hairstyles: int,
        cfg: ModelConfig,
        seed: int = 0,
    ):
        super().__init__()
        sizes = {
            "geo_id": n_subjects,
            "geo_ex": n_expressions,
            "geo_h": n_hairstyles,
            "col_id": n_subjects,
            "col_h": n_color_hairstyles,
        }
        for name, n in sizes.items():
            if n < 1:
                raise ValueError(f"latent table {name!r} needs at least one row, got {n}")
        gen = torch.Generator().manual_seed(seed)
        self.dims = {name: getattr(cfg, f"{name}_dim") for name in LATENT_TABLES}
        for name in LATENT_TABLES:
            table = nn.Embedding(sizes[name], self.dims[name])
            with torch.no_grad():
                table.weight.copy_(
                    torch.randn(sizes[name], self.dims[name], generator=gen) * cfg.latent_init_std
                )
            setattr(self, name, table)
        self.geo_dim = cfg.geo_dim
        self.col_dim = cfg.col_dim

    def codes(self, ids: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Row indices per table (each (B,) long, keys ``LATENT_TABLES``) -> z_geo (B, Dg), z_col.

        ``z_geo = [geo_id, geo_ex, geo_h]`` and ``z_col = [col_id, col_h]``.
        """
        missing = [k for k in LATENT_TABLES if k not in ids]
        if missing:
            raise ValueError(f"ids lacks latent tables {missing}")
        parts = {k: getattr(self, k)(ids[k]) for k in LATENT_TABLES}
        z_geo = torch.cat([parts["geo_id"], parts["geo_ex"], parts["geo_h"]], dim=-1)
        z_col = torch.cat([parts["col_id"], parts["col_h"]], dim=-1)
        return z_geo, z_col

    def split_geo(self, z_geo: torch.Tensor) -> dict[str, torch.Tensor]:
        """(..., Dg) -> {geo_id, geo_ex, geo_h} views."""
        return _split(z_geo, ["geo_id", "geo_ex", "geo_h"], self.dims, "z_geo")

    def split_col(self, z_col: torch.Tensor) -> dict[str, torch.Tensor]:
        """(..., Dc) -> {col_id, col_h} views."""
        return _split(z_col, ["col_id", "col_h"], self.dims, "z_col")

    @torch.no_grad()
    def renormalize_(self, bound: float) -> None:
        """Project every row onto the ball of radius ``bound`` (DeepSDF's code bound)."""
        for name in LATENT_TABLES:
            w = getattr(self, name).weight
            norm = w.norm(dim=1, keepdim=True).clamp_min(1e-12)
            w.mul_(torch.clamp(bound / norm, max=1.0))


def _split(z: torch.Tensor, names: list[str], dims: dict[str, int], what: str):
    total = sum(dims[n] for n in names)
    if z.shape[-1] != total:
        raise ValueError(f"{what} must have last dimension {total}, got {tuple(z.shape)}")
    out, start = {}, 0
    for n in names:
        out[n] = z[..., start : start + dims[n]]
        start += dims[n]
    return out

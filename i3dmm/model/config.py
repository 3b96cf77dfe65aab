"""Network and latent sizes: the ``model`` section of the config as a frozen dataclass."""

from __future__ import annotations

from dataclasses import dataclass

#: The five latent tables: geometry identity, expression, hairstyle; colour identity, hairstyle.
LATENT_TABLES: tuple[str, ...] = ("geo_id", "geo_ex", "geo_h", "col_id", "col_h")


@dataclass(frozen=True)
class ModelConfig:
    """Network and latent sizes (config section ``model``); defaults are the CPU demo size.

    The paper's sizes are in ``config/paper.yaml``: RefNet 3 x 512, DeformNet 8 x 1024,
    ColorNet 9 x 1024, 128 per latent table, 6 frequencies.
    """

    #: Positional-encoding frequencies F (sin/cos of 2^k x, k < F, plus x): P = 3 + 6 F inputs.
    n_frequencies: int = 6
    #: Hidden widths of RefNet f_r(x) -> SDF (paper: 3 x 512).
    ref_hidden: tuple[int, ...] = (256, 256, 256)
    #: Hidden widths of DeformNet f_s(x, z_geo) -> delta (paper: 8 x 1024).
    deform_hidden: tuple[int, ...] = (512, 512, 512, 512, 512, 512)
    #: Hidden-layer indices whose input also gets [z_geo, encoding] (official: (4,)).
    deform_latent_in: tuple[int, ...] = (3,)
    #: Hidden widths of ColorNet f_c(x + delta, z_col) -> RGB (paper: 9 x 1024).
    color_hidden: tuple[int, ...] = (512, 512, 512, 512, 512, 512)
    #: Hidden-layer indices whose input also gets [z_col, encoding] (official: (4,)).
    color_latent_in: tuple[int, ...] = (3,)
    #: Latent sizes of the five tables (official code: 128 each).
    geo_id_dim: int = 64
    geo_ex_dim: int = 64
    geo_h_dim: int = 64
    col_id_dim: int = 64
    col_h_dim: int = 64
    #: Weight normalisation (w = g v / |v| per output row) on every layer; the official code
    #: normalises every hidden layer but not the output layer.
    weight_norm: bool = True
    #: tanh on the RefNet output (official code); SDF targets are clamped at 0.1 anyway.
    ref_tanh: bool = True
    #: Std of the normal initialisation of the latent codes (official: 1 / sqrt(384)).
    latent_init_std: float = 0.051

    def check(self) -> None:
        if self.n_frequencies < 0:
            raise ValueError(f"model.n_frequencies must be >= 0, got {self.n_frequencies}")
        for name in ("ref_hidden", "deform_hidden", "color_hidden"):
            dims = getattr(self, name)
            if not dims or any(d < 1 for d in dims):
                raise ValueError(f"model.{name} must be a non-empty list of widths >= 1: {dims}")
        for name, hidden in (
            ("deform_latent_in", self.deform_hidden),
            ("color_latent_in", self.color_hidden),
        ):
            bad = [i for i in getattr(self, name) if not 0 < i < len(hidden)]
            if bad:
                raise ValueError(f"model.{name} must index hidden layers 1..{len(hidden) - 1}")
        for name in LATENT_TABLES:
            if getattr(self, f"{name}_dim") < 1:
                raise ValueError(f"model.{name}_dim must be >= 1")
        if self.latent_init_std < 0:
            raise ValueError("model.latent_init_std must be >= 0")

    @property
    def geo_dim(self) -> int:
        return self.geo_id_dim + self.geo_ex_dim + self.geo_h_dim

    @property
    def col_dim(self) -> int:
        return self.col_id_dim + self.col_h_dim

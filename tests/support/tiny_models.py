"""A tiny I3DMM configuration shared by tests that need a real (untrained) network."""

from i3dmm.model.networks import ModelConfig

LATENT_DIMS = {f"{k}_dim": 4 for k in ("geo_id", "geo_ex", "geo_h", "col_id", "col_h")}


def tiny_config(ref_width: int = 16, **overrides) -> ModelConfig:
    """2 frequencies, two 16-wide hidden layers per net (RefNet ``ref_width``), 4-d codes."""
    base = dict(
        n_frequencies=2,
        ref_hidden=(ref_width, ref_width),
        deform_hidden=(16, 16),
        deform_latent_in=(1,),
        color_hidden=(16, 16),
        color_latent_in=(1,),
        **LATENT_DIMS,
    )
    return ModelConfig(**(base | overrides))

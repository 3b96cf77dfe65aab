"""Adapter: samples + model.pt -> i3dmm.inference.fit.fit_checkpoint -> latents.pt + losses.csv."""

import pandas as pd
import torch

from i3dmm import io
from i3dmm.config import from_mapping
from i3dmm.inference.fit import FitConfig, fit_checkpoint, latents_record, pick_device
from i3dmm.log import setup_logging
from i3dmm.model.checkpoint import load_checkpoint

log = setup_logging(snakemake.log[0], "fit")
torch.set_num_threads(snakemake.threads)
cfg = from_mapping(FitConfig, snakemake.params.cfg, prefix="fit.")
device = pick_device()
result = fit_checkpoint(
    load_checkpoint(snakemake.input.model, device),
    io.read_npz(snakemake.input.samples),
    cfg,
    device,
)
log.info(
    "fitted %s in %.1f s on %s, final loss %s",
    snakemake.wildcards.scan,
    result.seconds,
    device,
    result.history[-1],
)
io.save_torch(snakemake.output.latents, latents_record(snakemake.wildcards.scan, result, cfg))
io.write_table(snakemake.output.losses, pd.DataFrame(result.history))

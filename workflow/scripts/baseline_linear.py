"""Adapter: linear 3DMM file + test preprocessed head -> i3dmm.evaluate.linear -> PLY."""

import numpy as np

from i3dmm import io
from i3dmm.config import from_mapping
from i3dmm.evaluate.linear import linear_baseline, linear_model
from i3dmm.evaluate.metrics import EvaluateConfig
from i3dmm.log import setup_logging

log = setup_logging(snakemake.log[0], "baseline_linear")
cfg = from_mapping(EvaluateConfig, snakemake.params.cfg, prefix="evaluate.")
model = linear_model(io.read_npz(snakemake.input.model))
lm = np.asarray(io.read_json(snakemake.input.landmarks)["landmarks"], dtype=float)
texture = io.read_npz(snakemake.input.head_texture)
mesh, fit = linear_baseline(model, io.load_mesh(snakemake.input.head), lm, cfg, texture)
log.info(
    "linear model: %d vertices, %d modes; scale %.5f; mean closest-point distance per "
    "iteration: %s",
    len(model.mean),
    len(model.std),
    fit.scale,
    np.round(fit.history, 5).tolist(),
)
io.write_mesh(snakemake.output.mesh, mesh)

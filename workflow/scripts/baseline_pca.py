"""Adapter: PCA model + test preprocessed head -> i3dmm.evaluate.linear.pca_baseline -> PLY."""

import numpy as np

from i3dmm import io
from i3dmm.config import from_mapping
from i3dmm.evaluate.baselines import PcaModel
from i3dmm.evaluate.linear import pca_baseline
from i3dmm.evaluate.metrics import EvaluateConfig
from i3dmm.log import setup_logging

log = setup_logging(snakemake.log[0], "baseline_pca")
cfg = from_mapping(EvaluateConfig, snakemake.params.cfg, prefix="evaluate.")
model = PcaModel.from_arrays(io.read_npz(snakemake.input.model))
lm = np.asarray(io.read_json(snakemake.input.landmarks)["landmarks"], dtype=float)
texture = io.read_npz(snakemake.input.head_texture)
mesh, fit = pca_baseline(model, io.load_mesh(snakemake.input.head), lm, cfg, texture)
log.info("ICP mean closest-point distance per iteration: %s", np.round(fit.history, 5).tolist())
io.write_mesh(snakemake.output.mesh, mesh)

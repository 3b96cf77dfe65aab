"""Adapter: test + training heads -> i3dmm.evaluate.steps.run_nearest -> PLY + JSON."""

from i3dmm.config import from_mapping
from i3dmm.evaluate.metrics import EvaluateConfig
from i3dmm.evaluate.steps import run_nearest
from i3dmm.log import setup_logging

setup_logging(snakemake.log[0], "baseline_nearest")
run_nearest(
    scan=snakemake.wildcards.scan,
    head=snakemake.input.head,
    landmarks=snakemake.input.landmarks,
    train=list(snakemake.params.train),
    train_heads=list(snakemake.input.train_heads),
    train_landmarks=list(snakemake.input.train_landmarks),
    cfg=from_mapping(EvaluateConfig, snakemake.params.cfg, prefix="evaluate."),
    out_mesh=snakemake.output.mesh,
    out_info=snakemake.output.info,
)

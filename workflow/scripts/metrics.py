"""Adapter: a test head and one method's mesh -> i3dmm.evaluate.steps.run_metrics -> CSV."""

from i3dmm.config import from_mapping
from i3dmm.evaluate.metrics import EvaluateConfig
from i3dmm.evaluate.steps import run_metrics
from i3dmm.log import setup_logging

setup_logging(snakemake.log[0], "metrics")
run_metrics(
    scan=snakemake.wildcards.scan,
    method=snakemake.wildcards.method,
    head=snakemake.input.head,
    head_texture=snakemake.input.head_texture,
    landmarks=snakemake.input.landmarks,
    transform=snakemake.input.transform,
    pred=snakemake.input.pred,
    cfg=from_mapping(EvaluateConfig, snakemake.params.cfg, prefix="evaluate."),
    out=snakemake.output[0],
)

"""Adapter: training raw meshes + truth -> i3dmm.evaluate.steps.run_pca_model -> npz."""

from i3dmm.config import from_mapping
from i3dmm.evaluate.metrics import EvaluateConfig
from i3dmm.evaluate.steps import run_pca_model
from i3dmm.log import setup_logging

setup_logging(snakemake.log[0], "pca_model")
run_pca_model(
    train=list(snakemake.params.train),
    raw=list(snakemake.input.raw),
    truth=list(snakemake.input.truth),
    transforms=list(snakemake.input.transforms),
    heads=list(snakemake.input.heads),
    template=snakemake.input.template,
    template_json=snakemake.input.template_json,
    cfg=from_mapping(EvaluateConfig, snakemake.params.cfg, prefix="evaluate."),
    out=snakemake.output.model,
)

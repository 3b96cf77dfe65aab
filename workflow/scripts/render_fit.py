"""Adapter: a test scan + every method's mesh -> i3dmm.evaluate.steps.run_render_fit -> PNG."""

from i3dmm.evaluate.steps import run_render_fit
from i3dmm.log import setup_logging

setup_logging(snakemake.log[0], "render_fit")
run_render_fit(
    scan=snakemake.wildcards.scan,
    head=snakemake.input.head,
    methods=list(snakemake.params.methods),
    preds=list(snakemake.input.preds),
    size=snakemake.params.size,
    out=snakemake.output[0],
)

"""Adapter: per-scan metric CSVs -> i3dmm.evaluate.steps.run_tables -> csv/md/html/png."""

from i3dmm.evaluate.steps import run_tables
from i3dmm.log import setup_logging

setup_logging(snakemake.log[0], "tables")
run_tables(
    metrics=list(snakemake.input.metrics),
    transforms=list(snakemake.input.transforms),
    failed=list(snakemake.params.failed),
    fscore_mm=list(snakemake.params.fscore_mm),
    out_csv=snakemake.output.csv,
    out_md=snakemake.output.md,
    out_html=snakemake.output.html,
    out_png=snakemake.output.png,
)

"""Adapter: training samples -> i3dmm.train.launch.run_train -> model.pt, index, losses."""

from i3dmm.log import setup_logging
from i3dmm.train.launch import run_train

setup_logging(snakemake.log[0], "i3dmm.train.loop")
run_train(
    model=snakemake.params.model,
    train=snakemake.params.train,
    scans=snakemake.params.scans,
    samples=list(snakemake.input.samples),
    out_model=snakemake.output.model,
    resume=snakemake.params.resume,
    threads=snakemake.threads,
    log_path=snakemake.log[0],
)

"""Adapter: lifted landmarks + cropped heads of the training scans -> results/align/*.json."""

from i3dmm.config import from_mapping
from i3dmm.log import setup_logging
from i3dmm.preprocess.align import AlignConfig
from i3dmm.preprocess.steps import run_align

log = setup_logging(snakemake.log[0], "align")
cfg = from_mapping(AlignConfig, snakemake.params.cfg, prefix="preprocess.align.")
run_align(
    scans=list(snakemake.params.scans),
    lifted_paths=list(snakemake.input.landmarks),
    cropped_paths=list(snakemake.input.cropped),
    cfg=cfg,
    outs=list(snakemake.output.records),
    summary_out=snakemake.output.summary,
    patches_out=snakemake.output.patches,
)

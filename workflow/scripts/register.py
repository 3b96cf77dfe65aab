"""Adapter: a test scan's landmarks, cropped head + the training alignment -> its record.

A scan error writes the scan's failure record (the tables then leave the scan out)."""

from i3dmm.config import from_mapping
from i3dmm.log import setup_logging
from i3dmm.preprocess.align import AlignConfig
from i3dmm.preprocess.failures import recording_failure
from i3dmm.preprocess.steps import run_register

log = setup_logging(snakemake.log[0], "register")
p = snakemake.params
cfg = from_mapping(AlignConfig, p.cfg, prefix="preprocess.align.")
scan = snakemake.wildcards.scan
with recording_failure(p.failure, scan, "register", p.raw, {"cfg": p.cfg, "code": p.code}):
    run_register(
        scan=scan,
        lifted_path=snakemake.input.landmarks,
        cropped_path=snakemake.input.cropped,
        summary_path=snakemake.input.summary,
        patches_path=snakemake.input.patches,
        cfg=cfg,
        out=snakemake.output[0],
    )

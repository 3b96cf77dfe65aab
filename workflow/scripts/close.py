"""Adapter: cropped head + alignment record -> results/preprocessed/{scan}/ (watertight head).

A scan error writes the scan's failure record (the next run leaves the scan out)."""

from i3dmm.config import from_mapping
from i3dmm.contract import ScanError
from i3dmm.log import setup_logging
from i3dmm.preprocess.closing import CloseConfig
from i3dmm.preprocess.failures import failed_upstream, recording_failure
from i3dmm.preprocess.steps import run_close

log = setup_logging(snakemake.log[0], "close")
p = snakemake.params
cfg = from_mapping(CloseConfig, p.cfg, prefix="preprocess.close.")
scan = snakemake.wildcards.scan
if failed_upstream(list(snakemake.input)):
    raise ScanError(scan, f"failed before closing (failure record {p.failure}): left out")
with recording_failure(p.failure, scan, "close", p.raw, {"cfg": p.cfg, "code": p.code}):
    run_close(
        scan=scan,
        cropped_path=snakemake.input.cropped,
        lifted_path=snakemake.input.landmarks,
        align_path=snakemake.input.align,
        cfg=cfg,
        out_head=snakemake.output.head,
        out_transform=snakemake.output.transform,
        out_landmarks=snakemake.output.landmarks,
        cropped_texture=snakemake.input.cropped_texture,
        out_texture=snakemake.output.texture,
        test_scan=bool(p.test),
    )

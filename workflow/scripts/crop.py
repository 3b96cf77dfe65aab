"""Adapter: raw mesh + lifted landmarks -> results/cropped/{scan}.ply + its texture file.

An empty landmarks file (the scan failed before) gives empty outputs; a scan error writes the
scan's failure record (and, for an excluded training scan, empty outputs)."""

from i3dmm.config import from_mapping
from i3dmm.log import setup_logging
from i3dmm.preprocess.crop import CropConfig
from i3dmm.preprocess.failures import failed_upstream, recording_failure, write_placeholders
from i3dmm.preprocess.steps import run_crop

log = setup_logging(snakemake.log[0], "crop")
p = snakemake.params
cfg = from_mapping(CropConfig, p.cfg, prefix="preprocess.crop.")
scan = snakemake.wildcards.scan
outputs = list(snakemake.output) if p.exclude else []
if failed_upstream([snakemake.input.landmarks]):
    log.warning("%s: failed before cropping (failure record %s): left out", scan, p.failure)
    write_placeholders(list(snakemake.output))
else:
    with recording_failure(p.failure, scan, "crop", p.raw, {"cfg": p.cfg, "code": p.code}, outputs):
        run_crop(
            scan=scan,
            mesh_path=snakemake.input.mesh,
            lifted_path=snakemake.input.landmarks,
            cfg=cfg,
            out=snakemake.output[0],
            out_texture=snakemake.output.texture,
        )

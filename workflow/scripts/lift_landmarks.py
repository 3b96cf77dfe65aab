"""Adapter: raw mesh + landmarks JSON -> results/landmarks/{scan}.json (16 landmarks, mm).

A scan error writes the scan's failure record; a training scan then finishes with an empty
output (left out of alignment) when failed training scans are excluded."""

from i3dmm.config import from_mapping
from i3dmm.log import setup_logging
from i3dmm.preprocess.failures import recording_failure
from i3dmm.preprocess.landmarks import LandmarkConfig
from i3dmm.preprocess.steps import run_lift

log = setup_logging(snakemake.log[0], "lift_landmarks")
p = snakemake.params
cfg = from_mapping(LandmarkConfig, p.cfg)
scan = snakemake.wildcards.scan
outputs = list(snakemake.output) if p.exclude else []
with recording_failure(
    p.failure, scan, "lift_landmarks", p.raw, {"cfg": p.cfg, "code": p.code}, outputs
):
    run_lift(
        scan=scan,
        mesh_path=snakemake.input.mesh,
        landmarks_path=snakemake.input.landmarks,
        cfg=cfg,
        out=snakemake.output[0],
    )

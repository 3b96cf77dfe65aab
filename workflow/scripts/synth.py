"""Adapter: the synth config section -> i3dmm.synthetic.steps.run_synth -> scans.tsv + files."""

from i3dmm.config import from_mapping
from i3dmm.log import setup_logging
from i3dmm.synthetic.generator import SynthConfig
from i3dmm.synthetic.steps import run_synth

setup_logging(snakemake.log[0], "synth")
run_synth(cfg=from_mapping(SynthConfig, snakemake.params.cfg), out_sheet=snakemake.output.sheet)

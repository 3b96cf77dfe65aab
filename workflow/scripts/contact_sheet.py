"""Adapter: scan sheet -> i3dmm.synthetic.steps.run_contact_sheet -> contact_sheet.png."""

from i3dmm.log import setup_logging
from i3dmm.synthetic.steps import run_contact_sheet

setup_logging(snakemake.log[0], "contact_sheet")
run_contact_sheet(sheet=snakemake.input.sheet, out=snakemake.output.png)

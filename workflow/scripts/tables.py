"""Adapter: per-scan metric CSVs -> i3dmm.evaluate.tables -> reconstruction.csv/.md/.html."""

from i3dmm import io
from i3dmm.evaluate.tables import collect, html, markdown, table_figure
from i3dmm.log import setup_logging

log = setup_logging(snakemake.log[0], "tables")
table = collect(io.read_table(p) for p in snakemake.input.metrics)
io.write_table(snakemake.output.csv, table)
thresholds = tuple(snakemake.params.fscore_mm)
failed = list(snakemake.params.failed)
for f in failed:
    log.warning("left out of the tables: %s (%s) failed in %s: %s", *f.values())
io.write_text(snakemake.output.md, markdown(table, thresholds, failed))
io.write_text(snakemake.output.html, html(table, thresholds, failed))
io.save_figure(snakemake.output.png, table_figure(table, thresholds))
log.info("\n%s", markdown(table, thresholds))

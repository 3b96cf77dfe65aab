"""Adapter: per-scan metric CSVs -> i3dmm.evaluate.tables -> reconstruction.csv/.md/.html."""

from i3dmm import io
from i3dmm.evaluate.tables import collect, html, markdown, table_figure, with_outside_share
from i3dmm.log import setup_logging

log = setup_logging(snakemake.log[0], "tables")
table = collect(io.read_table(p) for p in snakemake.input.metrics)
shares = {}
for path in snakemake.input.transforms:
    record = io.read_json(path)
    shares[record["scan"]] = record.get("outside_share", 0.0)
io.write_table(snakemake.output.csv, with_outside_share(table, shares))
thresholds = tuple(snakemake.params.fscore_mm)
failed = list(snakemake.params.failed)
for f in failed:
    log.warning("left out of the tables: %s (%s) failed in %s: %s", *f.values())
io.write_text(snakemake.output.md, markdown(table, thresholds, failed))
io.write_text(snakemake.output.html, html(table, thresholds, failed))
io.save_figure(snakemake.output.png, table_figure(table, thresholds))
log.info("\n%s", markdown(table, thresholds))

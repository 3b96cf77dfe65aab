"""Adapter: per-variant metric CSVs + fit meshes -> i3dmm.ablation -> ablation.csv/.md/.png."""

import numpy as np
import pandas as pd

from i3dmm import io
from i3dmm.ablation import VARIANT_LABELS, ablation_markdown, ablation_table
from i3dmm.log import setup_logging
from i3dmm.tables import comparison_image

log = setup_logging(snakemake.log[0], "ablation")
variants, scans = snakemake.params.variants, snakemake.params.scans
paths = np.array(snakemake.input.metrics).reshape(len(variants), len(scans))
grouped = zip(variants, paths, strict=True)
tables = {v: pd.concat([io.read_table(f) for f in files]) for v, files in grouped}
inp = snakemake.input
extra = {}
if inp.correspondence:  # generator truth: correspondence and landmark transfer rows
    extra["correspondence"] = dict(zip(variants, map(io.read_json, inp.correspondence)))
    extra["transfer"] = dict(zip(variants, map(io.read_table, inp.transfer)))
table = ablation_table(tables, **extra)
io.write_table(snakemake.output.csv, table)
io.write_text(snakemake.output.md, ablation_markdown(table))
meshes = np.array(snakemake.input.meshes).reshape(len(variants), len(scans))
rows = []
for j, (scan, head) in enumerate(zip(scans, snakemake.input.heads, strict=True)):
    tiles = [(f"scan {scan}", io.load_mesh(head))]
    tiles += [(VARIANT_LABELS[v], io.load_mesh(meshes[i, j])) for i, v in enumerate(variants)]
    rows.append(comparison_image(tiles, snakemake.params.size))
io.write_image(snakemake.output.png, np.concatenate(rows, axis=0))
log.info("\n%s", ablation_markdown(table))

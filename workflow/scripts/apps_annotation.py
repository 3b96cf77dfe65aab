"""Adapter: test fits (+ truth) -> i3dmm.apps.run_annotation -> labelled scans, figure, table."""

import torch

from i3dmm.apps import AppsConfig, run_annotation
from i3dmm.config import from_mapping
from i3dmm.fit import pick_device
from i3dmm.log import setup_logging

setup_logging(snakemake.log[0], "apps")
torch.set_num_threads(snakemake.threads)
inp, out, par = snakemake.input, snakemake.output, snakemake.params
kinds = {"latents": "latents", "mesh": "meshes", "transform": "transforms"}
kinds |= {"landmarks": "landmarks", "raw": "raw"}
scans = {s: {k: inp[v][i] for k, v in kinds.items()} for i, s in enumerate(par.scans)}
truths = dict(zip(par.scans, inp.truth, strict=True)) if len(inp.truth) else {}
meshes = dict(zip(par.scans, out.meshes, strict=True))
cfg = from_mapping(AppsConfig, par.cfg, prefix="apps.")
run_annotation(inp.model, par.source, scans, truths, meshes, out.png, out.table, cfg, pick_device())

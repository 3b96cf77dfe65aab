# Paper-scale configuration (sizes and schedules of Yenamandra et al. 2021 and the official code).
# Use with `snakemake --configfile config/paper.yaml --config scans=PATH/scans.tsv`.

# The scan sheet (TSV, see config/README.md). The demo generates it with `snakemake synth`.
scans: results/synth/scans.tsv

# Synthetic raw scans (i3dmm.synthetic): only used by the `synth` rule.
synth:
  out: results/synth
  seed: 0

# Landmark lifting and detection (issue 3).
landmarks: {}

# Cropping, rigid alignment, hole closing, normalisation (issue 3).
preprocess: {}

# SDF + colour samples (issue 4).
sampling: {}

# Networks and latents (issue 5).
model: {}

# Training (issue 5).
train: {}

# Fitting test scans (issue 6).
fit: {}

# Mesh extraction (issue 6).
extract: {}

# Metrics and tables (issue 6).
evaluate: {}

# Applications (issue 7).
apps: {}

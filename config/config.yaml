# Demo configuration: small enough for a 2-core CPU. config/paper.yaml holds the paper's sizes.
# Every stage reads only its own section. Paths are relative to the working directory.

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

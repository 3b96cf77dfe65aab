# The demo: the project's synthetic scans at a size for a 2-core CPU. The library's defaults
# (the frozen dataclass of each section, one per stage) are the demo's values, so this file
# holds only what is not a default. `i3dmm config` prints every key with its default and its
# meaning; config/paper.yaml and config/cpu.yaml are overlays (`--configfile`) on these values.
# Paths are relative to the working directory.

# The scan sheet (TSV, see config/README.md). The demo generates it with `snakemake synth`.
scans: results/synth/scans.tsv

# Ablation study (`snakemake ablations`): each variant overrides one switch of the other
# sections; everything else is shared with the full model.
ablations:
  uniform_sampling: {sampling: {landmark_ratio: 0.0}}  # no landmark-based sampling
  no_landmark_loss: {train: {loss: {landmark: 0.0}}}  # no pairwise landmark supervision
  sequential: {train: {schedule: sequential}}  # geometry first, then ColorNet alone

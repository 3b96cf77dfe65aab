# CPU-hour configuration: 8x the demo's training points for ~40 training scans. An overlay on
# the demo's values: only what differs is here.
#   snakemake --cores 2 --configfile config/cpu.yaml ...
#   .venv/bin/python bench/quality.py --config config/cpu.yaml

# The paper's 500k SDF samples per scan (the demo: 200k).
sampling:
  num_samples: 500000

# 8x the demo's training points: 4x the epochs at 2x the points per scan, the learning-rate
# halvings at the same fractions of the run, 2.5x the RefNet pretraining.
train:
  epochs: 800
  samples_per_scan: 4096
  lr_interval: 320
  pretrain_steps: 500
  checkpoint_every: 50
  latent_ramp_epochs: 200

# 2.5x the fitting iterations at 2x the samples, the learning rate scaled back with them.
fit:
  iterations: 200
  samples_per_step: 4096
  lr: 2.0e-2

# The paper's extraction grid: 1.7 mm cells at the demo frame's 220 mm per unit.
extract:
  resolution: 256

# Paper-scale configuration (sizes and schedules of Yenamandra et al. 2021 and the official code),
# an overlay on the defaults: `snakemake --configfile config/paper.yaml --config scans=PATH/scans.tsv`.
# It pins the paper's values of the model, sampling, training, fitting and extraction (also where
# they equal the demo's); elsewhere it lists only what differs. `i3dmm config` explains each key.

# The scan sheet (TSV, see config/README.md). The demo generates it with `snakemake synth`.
scans: results/synth/scans.tsv

# Synthetic raw scans (i3dmm.synthetic): only used by the `synth` rule.
synth:
  # Subjects (the paper: 58 training and 6 test identities, ~50k vertices per scan).
  n_train_subjects: 58
  n_test_subjects: 6
  # Expressions of each training subject in its own hairstyle (first = the neutral one), and
  # of the test subjects (never seen in training).
  train_expressions: [neutral, mouth_open, smile, frown, puff, disgust]
  test_expressions: [surprise, pucker, jaw_left, jaw_right]
  # Mesh and image sizes: vertices per scan (+-10%), texture side, front photo.
  vertices: 50000
  texture_size: 2048
  image_width: 512
  image_height: 640

# Cropping, rigid alignment, hole closing, normalisation.
preprocess:
  crop:
    # A flat end (ours; null: none): nothing more than neck_end_mm below the eye corners (their
    # centroid, along the head's up axis) is kept, so every head ends at the same place in the
    # model's frame whatever its neck or expression (applies with or without neck_cut).
    neck_end_mm: null
  align:
    # Also use the ear landmarks in the pairwise Procrustes problems (paper: face only).
    use_ears: false
    eye_span_units: 0.3287
    scale_step_mm: 1.0
    # A scan keeps its previous transform (and close does not re-run) unless its landmarks
    # moved more than tol_mm or its rotation more than tol_deg.
    tol_mm: 0.05
    tol_deg: 0.01
  qa:
    # Pixel size of each QA view (front, side) and columns of the QA grid.
    size: 256

# SDF + colour samples.
sampling:
  # 500k samples per scan; uniform : landmark = 1 : 3; sigma = 0.005 x bounding-box diagonal
  # (paper, section "Mesh Sampling"). Wide level, cube share, radius: official code (see
  # i3dmm/sampling/points.py for the reasoning); the radius is its 0.15 units at 270 mm per unit.
  num_samples: 500000
  landmark_ratio: 3.0
  landmark_radius_mm: 40.5
  ear_spheres: false
  noise_std: 0.005
  noise_std_wide: 0.02
  wide_fraction: 0.5
  cube_fraction: 0.06
  cube_half_size: 1.0
  sign_rays: 3
  require_watertight: true
  seed: 0

# Networks and latents: paper "Network Architecture"; the rest from the official code.
model:
  n_frequencies: 6
  ref_hidden: [512, 512, 512]
  deform_hidden: [1024, 1024, 1024, 1024, 1024, 1024, 1024, 1024]
  deform_latent_in: [4]
  color_hidden: [1024, 1024, 1024, 1024, 1024, 1024, 1024, 1024, 1024]
  color_latent_in: [4]
  geo_id_dim: 128
  geo_ex_dim: 128
  geo_h_dim: 128
  col_id_dim: 128
  col_h_dim: 128
  weight_norm: true
  ref_tanh: true
  latent_init_std: 0.051  # 1 / sqrt(384)

# Training: paper "Training Details"; per-group rates and the rest from the official code.
train:
  seed: 0
  epochs: 1000
  scans_per_batch: 64
  samples_per_scan: 16384
  landmark_scans: 0  # ours (extra landmark-only scans per step); official: none
  lr_net: 0.0005
  lr_latent: 0.001
  lr_ref: 0.0001
  lr_interval: 250
  lr_factor: 0.5
  pretrain_steps: 1001  # official: NumEpochs (headModel/specs.json) of one step each
  pretrain_samples: 16384
  pretrain_lr: 0.0005
  pretrain_lr_interval: 250
  pretrain_scan: ""
  pretrain_expression: mouth_open
  checkpoint_every: 50
  latent_ramp_epochs: 100
  code_bound: 1.0
  precision: auto
  threads: 0
  processes: 1
  # deform_grad: the official latentXYZGradientRegularizer (0 in its specs.json), mean over
  # samples of |d(sum of delta)/dx|; ours backpropagates it (the official computes it without
  # a graph, so its gradient is zero there); deform_grad_every 1: on every sample, as there.
  loss: {sdf: 1.0, color: 0.25, landmark: 1.0, deform: 0.0001, latent: 0.0001, deform_grad: 0.0,
         deform_grad_every: 1}
  # SDF clamp t in mm (the official 0.1 units at ~270 mm per unit), converted with the
  # frame's mm_per_unit into loss.clamp; null = loss.clamp in model units.
  clamp_mm: 27.0

# Fitting test scans: Adam on z_geo, z_col with the network frozen (i3dmm.inference.fit).
fit:
  # Iterations per restart and samples drawn per iteration (official code: 800 x 16384).
  iterations: 800
  samples_per_step: 16384
  # Learning rate, multiplied once by lr_decay at lr_decay_at of the iterations (official:
  # 5e-3, x0.1 at one half; the paper's text says 5e-4).
  lr: 5.0e-3
  lr_decay: 0.1
  lr_decay_at: 0.5
  # Fits from perturbed starts (the first unperturbed); the best is kept.
  restarts: 1
  restart_std: 0.01
  # Fixed subset of samples on which restarts and starts are compared.
  eval_samples: 8192
  # Start: "mean" training codes (ours), "hairstyle": also try each trained hairstyle (ours),
  # "normal": N(0, init_std^2) (official code). Latent term: w_r (mean(z_geo^2) + mean(z_col^2))
  # (official fitting code).
  init: mean
  init_std: 0.01
  # bf16 autocast for the network passes where the device has native bf16 (as training's auto).
  autocast: true
  seed: 0
  # Staying where the model was trained (ours; 0 = off, as the paper and the official code).
  # code_bound: each part of the codes (geo_id, geo_ex, geo_h, col_id, col_h) projected onto
  # this ball after every step (training keeps its rows in train.code_bound). prior: weight of
  # a Gaussian of the trained latent tables (per table the rows' mean and covariance, plus
  # prior_floor x their mean variance on the diagonal), prior x Mahalanobis^2 / length, for
  # each code. landmark: weight of the mean distance (model units) of the scan's landmarks,
  # mapped to the reference, from where training maps its scans' landmarks (a departure from
  # the paper, whose fit has no landmark term; needs a model that stores its landmarks).
  code_bound: 0.0
  prior: 0.0
  prior_floor: 0.01
  landmark: 0.0

# Mesh extraction: coarse-to-fine marching cubes (i3dmm.inference.extract).
extract:
  # Grid cells per axis over [-bound, bound]^3 (paper: 256) and of the first, dense level.
  resolution: 256
  coarse_resolution: 32
  bound: 1.0
  # Refine cells whose corners come within band cell diagonals of the zero level (>= 1).
  band: 1.5
  # Distance (model units) beyond which the network's SDF is not metric; null = the clamp the
  # model was trained with (train.clamp_mm in its frame, read from the checkpoint); 0 = exact.
  sdf_clamp: null
  largest_component: false  # the paper's plain marching cubes
  # Points per network call, and bf16 autocast (where native, as training's auto).
  batch_points: 65536
  autocast: true

# Metrics and tables: Chamfer, F-score, colour; baselines (i3dmm.evaluate).
evaluate:
  # Points sampled on each surface (paper: 150000) and their seed.
  points: 150000
  # Points per surface used to pick the nearest training scan (baseline b, an oracle: chosen by
  # its Chamfer distance to the test scan itself, aligned to the test landmarks).
  nearest_points: 30000

# Applications. The paper gives the sampling recipe and the gamma; figure sizes are ours.
apps:
  grid_components: 3
  grid_sigmas: [-3.0, -1.5, 0.0, 1.5, 3.0]
  n_samples: 20
  max_points: 20000
  image_size: 512
  renderer: spheretrace      # on a GPU the networks are traced at full precision
  trace:
    max_steps: 128
    epsilon: 0.0002

# Ablation study (`snakemake ablations`): each variant overrides one switch.
ablations:
  uniform_sampling: {sampling: {landmark_ratio: 0.0}}
  no_landmark_loss: {train: {loss: {landmark: 0.0}}}
  sequential: {train: {schedule: sequential}}

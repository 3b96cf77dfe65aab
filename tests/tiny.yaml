# A tiny configuration for the end-to-end workflow test (merged over config/config.yaml):
# 2 training subjects x 2 scans, 1 test scan; networks and budgets cut to seconds.
synth:
  n_train_subjects: 2
  n_test_subjects: 1
  train_expressions: [neutral, mouth_open]
  test_expressions: [smile]
  extra_hairstyles: []
  extra_long: false
  vertices: 20000
  texture_size: 256
  image_width: 384
  image_height: 480
  cm_fraction: 0.25
  face_3d_fraction: 0.25
sampling:
  num_samples: 20000
model:
  ref_hidden: [32, 32]
  deform_hidden: [64, 64, 64]
  deform_latent_in: [1]
  color_hidden: [64, 64, 64]
  color_latent_in: [1]
  geo_id_dim: 8
  geo_ex_dim: 8
  geo_h_dim: 8
  col_id_dim: 8
  col_h_dim: 8
train:
  epochs: 60
  samples_per_scan: 512
  pretrain_steps: 200
  pretrain_samples: 4096
  checkpoint_every: 20
  lr_interval: 40
fit:
  iterations: 10
  samples_per_step: 512
  eval_samples: 512
extract:
  resolution: 32
  coarse_resolution: 8
evaluate:
  points: 2000
  nearest_points: 500
  pca_components: 2
  pca_iterations: 2
apps:
  n_samples: 1
  grid_components: 1
  grid_sigmas: [2.0]
  completion_hairstyles: [short]
  image_size: 16
  max_points: 500
  trace:
    max_steps: 16

# Paper-scale configuration (sizes and schedules of Yenamandra et al. 2021 and the official code).
# Use with `snakemake --configfile config/paper.yaml --config scans=PATH/scans.tsv`.

# The scan sheet (TSV, see config/README.md). The demo generates it with `snakemake synth`.
scans: results/synth/scans.tsv

# Synthetic raw scans (i3dmm.synthetic): only used by the `synth` rule.
synth:
  out: results/synth
  seed: 0
  # Subjects (the paper: 58 training and 6 test identities, ~50k vertices per scan).
  n_train_subjects: 58
  n_test_subjects: 6
  # Expressions of each training subject in its own hairstyle (first = the neutral one), and
  # of the test subjects (never seen in training).
  train_expressions: [neutral, mouth_open, smile, frown, puff, disgust]
  test_expressions: [surprise, pucker, jaw_left, jaw_right]
  # Extra neutral scans of every training subject in these hairstyles.
  extra_hairstyles: [cap1, cap2]
  # Every 3rd subject has long hair; odd short-haired training subjects get a neutral long scan.
  long_every: 3
  extra_long: true
  # Mesh and image sizes: vertices per scan (+-10%), texture side, front photo.
  vertices: 50000
  texture_size: 2048
  image_width: 512
  image_height: 640
  # Surface noise (mm, along the normal) on skin and in hair.
  noise_mm: 0.25
  hair_noise_mm: 1.2
  # Random rigid pose of each raw scan.
  max_rotation_deg: 30.0
  max_translation_mm: 100.0
  # Landmark noise: 2D detections (px per coordinate) and 3D annotations (mm).
  face_2d_noise_px: 1.0
  landmark_noise_mm: 1.0
  # Fractions of scans in centimetres, with face_3d instead of face_2d, with nothing (detect).
  cm_fraction: 0.1
  face_3d_fraction: 0.1
  detect_fraction: 0.0
  # Up to this many small disconnected debris pieces (floaters 4-40 mm off the surface, half
  # of them around the head) per scan.
  debris: 4
  # Head tilt on the neck (degrees, uniform per scan): [most extended, most flexed]; > 0 bends
  # the chin towards the chest. Bust proportions (neck length, shoulder height, trapezius) are
  # drawn per subject from adult ranges (i3dmm/synthetic/shape.py BUST_RANGES, with sources).
  head_tilt_deg: [-12.0, 20.0]
  # Scanner defects: the fraction of scans with each (exactly round(fraction * scans), picked
  # at random per class). Holes are 1 or 2 small openings; topological defects sit on the head.
  defects:
    nostril_holes: 0.5          # both nostrils open
    ear_holes: 0.4              # both ear canals (conchae) open
    chin_hole: 0.3              # a hole under the chin
    crown_hole: 0.25            # a hole in the hair at the top of the head
    neck_openings: 0.15         # 2-3 extra openings in the neck besides the bust bottom
    closed_bottom: 0.15         # bust bottom capped: watertight unless it has holes
    nonmanifold_edges: 0.25     # 1-4 edges with three faces (fins)
    nonmanifold_vertices: 0.25  # 1-3 stray triangles touching the surface at one vertex
    duplicate_faces: 0.2        # 5-40 repeated faces
    degenerate_faces: 0.3       # 5-30 zero-area faces
    flipped_patches: 0.15       # 1-2 patches (8-20 mm) with reversed winding

# Landmark lifting and detection.
landmarks:
  # Plausible distance (mm) between the outer eye corners; outside it the scan's 'units' are
  # wrong or it is not a head.
  eye_span_mm: [40.0, 160.0]
  # Plausible bounding-box diagonal (mm) of a raw scan (head, neck and shoulders).
  mesh_size_mm: [120.0, 2500.0]
  # Face landmarks whose 2nd singular value is below this fraction of the 1st are collinear.
  collinear_tol: 0.05
  # Upsampling steps of dlib's face detector (only for scans without face_2d/face_3d).
  detector_upsample: 1

# Cropping, rigid alignment, hole closing, normalisation.
preprocess:
  crop:
    # Keep the connected piece holding the nose tip, and pieces with >= this fraction of its
    # faces (1.0: that piece only).
    min_piece_fraction: 1.0
    # Fewer vertices than this after cropping is an error.
    min_vertices: 500
    # Besides the paper's plane (chin + v/2, normal v), a second cut at the neck (ours; false:
    # the plane only): the narrowest section between neck_search_mm below the chin (every
    # neck_step_mm, perpendicular to the head's up axis, smallest half width across) is the
    # neck; below it only what lies inside the ellipse around its centre (semi-axes
    # neck_margin x its half width and its depths behind and in front of the centre) and at
    # most neck_length_mm below it is kept (shoulders, trapezius, collars and hair on the
    # shoulders go; the throat, under the chin's front, stays down to the plane).
    neck_cut: true
    neck_search_mm: [10.0, 90.0]
    neck_step_mm: 5.0
    neck_margin: 1.0
    neck_slack_mm: 0.1  # added to each semi-axis: the narrowest section itself stays
    neck_length_mm: 100.0
    # A flat end (ours; null: none): nothing more than neck_end_mm below the eye corners (their
    # centroid, along the head's up axis) is kept, so every head ends at the same place in the
    # model's frame whatever its neck or expression (applies with or without neck_cut).
    neck_end_mm: null
    # The cut's axis: the head's up axis tilted forward or back by up to neck_tilt_deg (steps
    # of 5), the tilt whose closed sections down to neck_axis_depth_mm below the neck are
    # smallest (a head tilted on its neck).
    neck_tilt_deg: 30.0
    neck_axis_depth_mm: 30.0
  align:
    # Model origin = centroid of the mean face's 8 landmarks + this offset (mm; x left, y up,
    # z forward), near the centre of the head.
    origin_offset_mm: [0.0, -10.0, -85.0]
    # Also use the ear landmarks in the pairwise Procrustes problems (paper: face only).
    use_ears: false
    # Rotation about x (degrees) from the eye/mouth frame to the head's longitudinal axis.
    pitch_deg: 0.0
    # The frame's scale. mm_per_unit: millimetres per model unit (null = computed). The
    # official frame: eye_span_units puts the mean face's outer eye corners 0.3287 units apart,
    # as in the official reference face (tarun738/i3DMM model/centroids.txt); on the
    # generator's heads that is about 270 mm per unit. Every size below that the official code
    # gives in its units is configured in mm at that scale. The origin stays ours
    # (origin_offset_mm, near the head's centre): the official reference face's landmark
    # centroid lies at (0.007, -0.181, 0.342) units, i.e. the official origin is about 50 mm
    # above and 90 mm behind it, which with our longer neck crop would push the neck towards
    # the cube's floor (ours: generator heads within about +-0.6 units).
    mm_per_unit: null
    eye_span_units: 0.3287
    # Only when neither mm_per_unit nor eye_span_units is set: free space kept inside
    # [-1, 1]^3 when mm_per_unit is computed (the training heads reach 1 - cube_margin), and
    # its rounding step (here it rounds the eye-span scale). A test head up to 1 / (1 - cube_margin) times
    # the largest training head's reach still fits: 0.17 -> 1.20, 20% larger along any axis.
    # The room costs resolution: mm_per_unit grows by 1 / (1 - cube_margin), and with it every
    # size given in model units (the SDF clamp, a voxel of the extraction grid = 2 x
    # mm_per_unit / resolution mm).
    cube_margin: 0.17
    scale_step_mm: 1.0
    # A scan keeps its previous transform (and close does not re-run) unless its landmarks
    # moved more than tol_mm or its rotation more than tol_deg.
    tol_mm: 0.05
    tol_deg: 0.01
    # Refinement after the landmark alignment (an addition to the paper, which aligns by
    # landmarks only): "icp" = robust point-to-plane ICP between every pair of scans on the
    # rigid face (a ball of refine_radius x eye-chin distance around the eyes and nose,
    # refine_depth of it behind), re-synchronised with weights (confidence^power); test scans
    # are refined against every training scan. "none" = landmarks only. On the demo set it
    # takes the same-head error from median 0.33 / max 1.33 deg to 0.13 / 0.34 deg.
    refine: icp
    refine_radius: 0.45
    refine_depth: 0.2
    refine_voxel_mm: 2.0
    refine_kernel_mm: 2.0
    refine_max_dist_mm: 6.0
    refine_iterations: 30
    refine_weight_power: 2.0
  close:
    # The flat neck patch lies this far (mm) below the lowest vertex.
    patch_drop_mm: 0.5
    # Vertices closer than this (mm) are merged (texture seams) before closing.
    merge_tol_mm: 1.0e-4
    # Repair (pymeshlab, before closing): connected pieces with fewer than this fraction of the
    # largest piece's faces are floaters and dropped (1.0: the largest piece only).
    min_piece_fraction: 1.0
    # Holes other than the neck (nostrils, ear canals, under the chin, top of the hair) are
    # filled up to this perimeter (mm); a larger one is an error naming the scan.
    max_hole_mm: 250.0
    # A boundary loop longer than max_hole_mm reaching within this distance (mm) of the
    # lowest point is another neck opening and gets its own wall and patch.
    neck_band_mm: 15.0
  qa:
    # Pixel size of each QA view (front, side) and columns of the QA grid.
    size: 256
    cols: 6
    # Scans whose face landmarks lie further than this (mm, RMS) from the mean face after
    # alignment are flagged (residual_ok false) in results/qa/preprocess.tsv.
    max_residual_mm: 15.0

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
  # a graph, so its gradient is zero there).
  loss: {sdf: 1.0, color: 0.25, landmark: 1.0, deform: 0.0001, latent: 0.0001, deform_grad: 0.0}
  # SDF clamp t in mm (the official 0.1 units at ~270 mm per unit), converted with the
  # frame's mm_per_unit into loss.clamp; null = loss.clamp in model units.
  clamp_mm: 27.0

# Fitting test scans: Adam on z_geo, z_col with the network frozen (i3dmm.fit).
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

# Mesh extraction: coarse-to-fine marching cubes (i3dmm.extract).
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
  # Keep only the largest connected piece (ours; off = the paper's plain marching cubes). On
  # the demo's 4 test fits it takes the full-head Chamfer from 3.221 to 3.092 mm (face 1.796
  # -> 1.803): it drops floating pieces under the neck cut.
  largest_component: false
  # Points per network call, and bf16 autocast (where native, as training's auto).
  batch_points: 65536
  autocast: true

# Metrics and tables: Chamfer, F-score, colour; baselines (i3dmm.metrics, baselines).
evaluate:
  # Points sampled on each surface (paper: 150000) and their seed.
  points: 150000
  seed: 0
  # F-score thresholds (mm): the paper's 0.01 units at the official frame's scale (270 mm per
  # unit on the generator's heads), then two more.
  fscore_threshold_mm: 2.7
  fscore_mm: [1.0, 2.5]
  # Face region: within face_radius x (eye-chin distance) of the face landmarks' centroid and at
  # most face_depth x (eye-chin distance) behind it; the mouth interior (within mouth_radius x
  # mouth width of the mouth centre and more than mouth_depth x width behind it) is left out.
  face_radius: 0.9
  face_depth: 0.35
  mouth_radius: 0.6
  mouth_depth: 0.1
  # Points per surface used to pick the nearest training scan (baseline b, an oracle: chosen by
  # its Chamfer distance to the test scan itself, aligned to the test landmarks).
  nearest_points: 30000
  # PCA baseline (c), built from the generator's dense truth correspondences and started from
  # the test landmarks: components, ICP iterations, landmark weight w_l (supplementary: 0.1,
  # also used by baseline d), Tikhonov weight on the coefficients, and the generator's truth
  # folder with the template correspondences ("" = no PCA baseline, e.g. for real scans).
  pca_components: 10
  pca_iterations: 30
  pca_landmark_weight: 0.1
  pca_regularisation: 1.0e-3
  truth: results/synth/truth
  # Linear 3DMM baseline (d), also for real scans: a model file (npz: mean (V,3), modes
  # (K,V,3) scaled by their std, faces (F,3), landmarks: 8 face [+ 8 ear] vertex ids;
  # optional color_mean, color_modes; see i3dmm/evaluate/linear.py), fitted by landmarks +
  # ICP on scale, pose and coefficients ("" = off); ICP iterations, Tikhonov weight on sum w^2.
  linear_model: ""
  linear_iterations: 60
  linear_regularisation: 1.0e-3

# Applications. The paper gives the sampling recipe and the gamma; figure sizes are ours.
apps:
  grid_components: 3
  grid_sigmas: [-3.0, -1.5, 0.0, 1.5, 3.0]
  n_samples: 20
  sample_geo_id_std: 0.1
  sample_col_id_std: 0.1
  sample_expression_std: 0.25
  max_points: 20000
  image_size: 512
  renderer: spheretrace      # on a GPU the networks are traced at full precision
  trace:
    max_steps: 128
    epsilon: 0.0002
    gamma: 0.65

# Ablation study (`snakemake ablations`): each variant overrides one switch.
ablations:
  uniform_sampling: {sampling: {landmark_ratio: 0.0}}
  no_landmark_loss: {train: {loss: {landmark: 0.0}}}
  sequential: {train: {schedule: sequential}}

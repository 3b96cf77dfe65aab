$schema: "https://json-schema.org/draft/2020-12/schema"
description: >
  i3dmm workflow configuration: the top-level sections and their types. Each stage's section
  is checked in depth (unknown keys, types, ranges) by that stage's frozen dataclass when the
  workflow is parsed (i3dmm.settings.stage_configs); the dataclasses hold every default and
  document every key (`i3dmm config` prints them).
type: object
properties:
  scans:
    type: string
    description: Path of the scan sheet (TSV); mesh and landmark paths inside it are relative to it.
  synth:
    type: object
    description: Synthetic raw-scan generator (i3dmm.synthetic.generator.SynthConfig).
  landmarks:
    type: object
    description: Landmark lifting and detection (i3dmm.preprocess.landmarks.LandmarkConfig).
  preprocess:
    type: object
    description: Crop, alignment, closing, QA (i3dmm.preprocess.steps.PreprocessConfig).
  sampling:
    type: object
    description: SDF + colour samples (i3dmm.sampling.SamplingConfig).
  model:
    type: object
    description: Networks and latent sizes (i3dmm.model.networks.ModelConfig).
  train:
    type: object
    description: Training (i3dmm.train.config.TrainConfig).
  fit:
    type: object
    description: Fitting test scans (i3dmm.inference.fit.FitConfig).
  extract:
    type: object
    description: Mesh extraction (i3dmm.inference.extract.ExtractConfig).
  evaluate:
    type: object
    description: Metrics and baselines (i3dmm.evaluate.metrics.EvaluateConfig).
  apps:
    type: object
    description: Applications (i3dmm.apps.common.AppsConfig).
  ablations:
    type: object
    default: {}
    description: >
      Ablation variants (`snakemake ablations`): name -> overrides of other sections, e.g.
      {sampling: {landmark_ratio: 0.0}}; each should change exactly one switch.
    additionalProperties:
      type: object
required: [scans]
additionalProperties: false

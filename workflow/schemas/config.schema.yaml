$schema: "https://json-schema.org/draft/2020-12/schema"
description: >
  i3dmm workflow configuration. Top-level keys are validated here; each stage's section is
  checked in depth (unknown keys, types, ranges) by that stage's frozen dataclass in i3dmm.
type: object
properties:
  scans:
    type: string
    description: Path of the scan sheet (TSV); mesh and landmark paths inside it are relative to it.
  synth:
    type: object
    description: Synthetic raw-scan generator settings (i3dmm.synthetic.SynthConfig).
    properties:
      out:
        type: string
        default: results/synth
        description: Folder the generator writes scans.tsv, scans/ and truth/ into.
      seed:
        type: integer
        default: 0
        description: Seed of the generator; same seed, identical files.
  landmarks:
    type: object
    default: {}
    description: Landmark lifting and detection settings.
  preprocess:
    type: object
    default: {}
    description: Cropping, alignment, hole closing and normalisation settings.
  sampling:
    type: object
    default: {}
    description: SDF and colour sampling settings.
  model:
    type: object
    default: {}
    description: Network sizes and latent dimensions.
  train:
    type: object
    default: {}
    description: Training settings.
  fit:
    type: object
    default: {}
    description: Test-scan fitting settings.
  extract:
    type: object
    default: {}
    description: Mesh extraction settings.
  evaluate:
    type: object
    default: {}
    description: Metric settings.
  apps:
    type: object
    default: {}
    description: Application settings.
required: [scans]

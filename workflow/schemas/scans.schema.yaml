$schema: "https://json-schema.org/draft/2020-12/schema"
description: One row of the scan sheet (scans.tsv). Paths are relative to the sheet.
type: object
properties:
  scan:
    type: string
    pattern: "^[A-Za-z0-9_-]+$"
    description: Unique scan id; used in every output path.
  subject:
    type: string
    minLength: 1
    description: Subject id; scans of one subject share geoId and colId.
  expression:
    type: string
    minLength: 1
    description: Expression name; scans with one expression share geoEx.
  hairstyle:
    type: string
    enum: [short, long, cap1, cap2]
    description: Geometric hairstyle (geoH); colour hairstyle (colH) is nocap, cap1 or cap2.
  split:
    type: string
    enum: [train, test]
    description: train scans build the model; test scans are fitted and evaluated.
  mesh:
    type: string
    pattern: "\\.(obj|OBJ|ply|PLY|glb|GLB)$"
    description: Mesh file (OBJ+MTL+texture image, PLY with vertex colours, or GLB).
  landmarks:
    type: string
    pattern: "\\.json$"
    description: Landmarks JSON (see config/README.md).
required: [scan, subject, expression, hairstyle, split, mesh, landmarks]

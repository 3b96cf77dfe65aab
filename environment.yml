# Conda users: `conda env create -f environment.yml && conda activate i3dmm`.
# Binary-heavy packages come from conda-forge; the package itself (and the rest of its
# dependencies) is installed with pip from this checkout. CUDA users: install the pytorch
# build for their CUDA from pytorch's channel first, then `pip install -e . --no-deps`.
name: i3dmm
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - numpy
  - scipy
  - pandas
  - scikit-image
  - matplotlib
  - pyyaml
  - jsonschema
  - tqdm
  - rtree
  - trimesh
  - pip:
      - torch==2.13.0
      - open3d>=0.18
      - pymeshlab>=2023.12
      - snakemake>=9,<10
      - -e .[dev]

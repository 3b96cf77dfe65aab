#!/usr/bin/env bash
# Run by snakemake --use-conda after creating the environment.yml env, from the working
# directory (the repository root): install the i3dmm package itself.
set -euo pipefail
pip install --no-deps -e .

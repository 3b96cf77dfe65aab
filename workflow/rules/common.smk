import os
from pathlib import Path

import pandas as pd
from snakemake.utils import validate

from i3dmm.io import SHEET_COLUMNS, read_sheet

validate(config, schema="../schemas/config.schema.yaml")


def load_sheet(path):
    """The validated scan sheet, or an empty one if it does not exist yet (demo before synth)."""
    if not os.path.exists(path):
        return pd.DataFrame(columns=list(SHEET_COLUMNS)).set_index("scan", drop=False)
    sheet = read_sheet(path)
    validate(sheet, schema="../schemas/scans.schema.yaml")
    return sheet


SHEET = load_sheet(config["scans"])
ALL_SCANS = list(SHEET["scan"])
TRAIN_SCANS = list(SHEET.loc[SHEET["split"] == "train", "scan"])
TEST_SCANS = list(SHEET.loc[SHEET["split"] == "test", "scan"])


wildcard_constraints:
    scan=r"[A-Za-z0-9_-]+",


def scan_row(wildcards):
    return SHEET.loc[wildcards.scan]


def raw_inputs(wildcards):
    """A scan's raw files: mesh and landmarks JSON."""
    row = scan_row(wildcards)
    return {"mesh": row["mesh"], "landmarks": row["landmarks"]}


def lib(*modules):
    """Library source files a rule depends on, so editing them re-runs the rule."""
    root = Path(workflow.basedir).parent / "i3dmm"
    return [str(root / f"{m}.py") for m in modules]


def stage_config(name):
    """One stage's section of the config (rules get only what they use)."""
    return config.get(name, {}) or {}


# All rules set their conda directive to CONDA_ENV (the project's environment.yml; its post-deploy
# script installs the package). Local runs use the current environment.
CONDA_ENV = "../../environment.yml"


# ---- Target and input functions of each stage (snakemake --lint wants functions here,
# ---- not in the stage files). Each stage edits only its own block.


# -- synth --
def synth_targets():
    return ["results/qa/contact_sheet.png"] if ALL_SCANS else []


# -- preprocess --
def preprocess_targets():
    return []


# -- sample --
def sample_targets():
    return []


# -- train --
def train_targets():
    return []


# -- fit --
def fit_targets():
    return []


# -- evaluate --
def evaluate_targets():
    return []


# -- apps --
def apps_targets():
    return []

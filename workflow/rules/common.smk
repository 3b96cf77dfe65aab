# The config and the scan sheet, checked; wildcards; the shared path names and input functions.
# Stage-specific input functions are in inputs.smk, the target lists in targets.smk, the
# preprocessing status table in status.smk.
import os
import re
from pathlib import Path

import pandas as pd
from snakemake.utils import validate

from i3dmm.contract import SCAN_ID
from i3dmm.io import SHEET_COLUMNS, read_sheet
from i3dmm.io.paths import ResultPaths
from i3dmm.provenance import code_version as library_code_version
from i3dmm.settings import check_ablation_variants, stage_configs

validate(config, schema="../schemas/config.schema.yaml")


def stage_config(name):
    """One stage's section of the config as given (rules get only what they use; the scripts
    build the stage's dataclass from it, so missing keys take the dataclass defaults).
    """
    return config.get(name, {}) or {}


# Every stage section checked in depth (unknown keys, types, ranges) by its frozen dataclass
# at parse time, defaults filled in (i3dmm.settings).
STAGE_CONFIGS = stage_configs(config)
check_ablation_variants(config)

# Every result path that more than one place uses (i3dmm.io.paths).
RESULTS = ResultPaths()
MISSING_INPUT = RESULTS.missing
LIFTED = RESULTS.lifted
CROPPED = RESULTS.cropped
CROPPED_TEXTURE = RESULTS.cropped_texture
ALIGN_RECORD = RESULTS.align_record
ALIGN_SUMMARY = RESULTS.align_summary
HEAD = RESULTS.head
HEAD_LANDMARKS = RESULTS.head_landmarks
HEAD_TRANSFORM = RESULTS.head_transform
HEAD_TEXTURE = RESULTS.head_texture
SAMPLES = RESULTS.samples
MODEL = RESULTS.model
FIT_LATENTS = RESULTS.fit_latents
FIT_MESH = RESULTS.fit_mesh
ABLATION_MODEL = RESULTS.variant(MODEL, "{variant}")


def load_sheet(path):
    """The checked scan sheet (i3dmm.io.read_sheet), or an empty one if it does not exist yet
    (the demo before synth). A scan with missing files (its `missing` message) has its mesh
    and landmarks replaced by MISSING_INPUT: that scan's jobs wait on a job that fails with
    the message, and every other scan runs (with --keep-going) instead of the whole DAG
    stopping at a missing input."""
    if not os.path.exists(path):
        columns = [*SHEET_COLUMNS, "missing"]
        return pd.DataFrame(columns=columns).set_index("scan", drop=False)
    sheet = read_sheet(path)
    bad = sheet["missing"] != ""
    for col in ("mesh", "landmarks"):
        sheet.loc[bad, col] = [MISSING_INPUT.format(scan=s) for s in sheet.index[bad]]
    return sheet


SHEET = load_sheet(config["scans"])
# Every scan of the sheet; ALL/TRAIN/TEST_SCANS (failures.smk) leave out the failed ones.
SHEET_SCANS = list(SHEET["scan"])


wildcard_constraints:
    scan=SCAN_ID.pattern.strip("^$"),


def one_of(names):
    """Wildcard pattern matching exactly the given names (nothing if there are none)."""
    return "|".join(re.escape(s) for s in names) or "(?!)"


def test_scan_regex():
    """Wildcard pattern matching exactly the test scans (never 'summary')."""
    return one_of(TEST_SCANS)


# The workflow scripts (this file is workflow/rules/common.smk).
SCRIPTS_DIR = Path(str(workflow.current_basedir)).parent / "scripts"


def code_version(script):
    """The content hash of the library code a workflow script runs (i3dmm.provenance): a
    param, so editing a module re-runs exactly the rules that import it, while moving the
    project to another folder changes nothing."""
    return library_code_version(SCRIPTS_DIR / f"{script}.py")


# All rules set their conda directive to CONDA_ENV (the project's environment.yml; its post-deploy
# script installs the package). Local runs use the current environment.
CONDA_ENV = "../../environment.yml"


def scan_row(wildcards):
    return SHEET.loc[wildcards.scan]


def raw_inputs(wildcards):
    """A scan's raw files: mesh and landmarks JSON."""
    row = scan_row(wildcards)
    return {"mesh": row["mesh"], "landmarks": row["landmarks"]}


def preprocess_cfg(step):
    """One step's sub-section of the `preprocess` config section."""
    return stage_config("preprocess").get(step, {}) or {}


def align_record(wildcards):
    return ALIGN_RECORD.format(scan=wildcards.scan)


def train_scan_table():
    """The training scans' names (a param, so adding a test scan does not retrain)."""
    cols = ["scan", "subject", "expression", "hairstyle"]
    return SHEET.loc[TRAIN_SCANS, cols].to_dict("records")

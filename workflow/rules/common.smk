import os
from pathlib import Path

import pandas as pd
from snakemake.utils import validate

from i3dmm.contract import SCAN_ID
from i3dmm.io import SHEET_COLUMNS, read_sheet

validate(config, schema="../schemas/config.schema.yaml")


def stage_config(name):
    """One stage's section of the config (rules get only what they use)."""
    return config.get(name, {}) or {}


def validated_stage_configs():
    """Every stage section checked in depth (unknown keys, types, ranges) by its frozen
    dataclass, at parse time: the dataclasses are the one definition of each key."""
    from i3dmm.apps.common import AppsConfig
    from i3dmm.config import from_mapping
    from i3dmm.evaluate.metrics import EvaluateConfig
    from i3dmm.inference.extract import ExtractConfig
    from i3dmm.inference.fit import FitConfig
    from i3dmm.model.networks import ModelConfig
    from i3dmm.preprocess.landmarks import LandmarkConfig
    from i3dmm.preprocess.steps import PreprocessConfig
    from i3dmm.sampling import SamplingConfig
    from i3dmm.synthetic.generator import SynthConfig
    from i3dmm.train.config import TrainConfig

    classes = {
        "synth": SynthConfig,
        "landmarks": LandmarkConfig,
        "preprocess": PreprocessConfig,
        "sampling": SamplingConfig,
        "model": ModelConfig,
        "train": TrainConfig,
        "fit": FitConfig,
        "extract": ExtractConfig,
        "evaluate": EvaluateConfig,
        "apps": AppsConfig,
    }
    checked = {
        name: from_mapping(cls, stage_config(name), prefix=f"{name}.")
        for name, cls in classes.items()
    }
    check_ablation_configs(classes)
    return checked


def check_ablation_configs(classes):
    """Every ablation variant's sections merged into the config and checked like the stage
    sections, at parse time (not only when the variant's jobs run)."""
    from i3dmm.config import from_mapping
    from i3dmm.evaluate.ablation import variant_section

    variants = config.get("ablations") or {}
    for variant, override in variants.items():
        for section in override or {}:
            if section not in classes:
                raise ValueError(
                    f"ablations.{variant}: unknown config section {section!r}, "
                    f"expected one of {sorted(classes)}"
                )
            merged = variant_section(config, variants, variant, section)
            from_mapping(
                classes[section], merged, prefix=f"ablations.{variant}.{section}."
            )


STAGE_CONFIGS = validated_stage_configs()


# The output of the missing_input rule, standing in for the raw files of a scan whose sheet row
# names a file that does not exist, and its job fails with the sheet's message.
MISSING_INPUT = "results/missing/{scan}.flag"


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
# Every scan of the sheet; ALL/TRAIN/TEST_SCANS below leave out the failed ones (FAILED).
SHEET_SCANS = list(SHEET["scan"])


wildcard_constraints:
    scan=SCAN_ID.pattern.strip("^$"),


PREPROCESS_STATUS = "results/qa/preprocess_status.tsv"


def preprocess_steps(scan):
    """A scan's preprocessing steps in order: (rule name, output, log), the scan filled in."""
    align = rules.align if SHEET.loc[scan, "split"] == "train" else rules.register
    steps = [
        (rules.lift_landmarks, LIFTED),
        (rules.crop, CROPPED),
        # the per-scan record (the pattern of register's output; align writes them too)
        (align, rules.register.output[0]),
        (rules.close, HEAD),
        (rules.qa_render, rules.qa_render.output[0]),
    ]
    return [
        (r.rule.name, str(out).format(scan=scan), str(r.log[0]).format(scan=scan))
        for r, out in steps
    ]


def preprocess_status():
    """Write PREPROCESS_STATUS (each scan ok, failed at a step with its error, or not run)
    and log the failed scans: run by the onsuccess/onerror handlers after a run."""
    from snakemake.logging import logger

    from i3dmm.preprocess.qa import run_qa_status

    if not SHEET_SCANS:
        return
    failed = failed_scans()  # this run's failures recorded too
    table = run_qa_status(
        SHEET_SCANS,
        [SHEET.loc[s, "split"] for s in SHEET_SCANS],
        [SHEET.loc[s, "missing"] for s in SHEET_SCANS],
        [preprocess_steps(s) for s in SHEET_SCANS],
        PREPROCESS_STATUS,
        [failed.get(s) for s in SHEET_SCANS],
    )
    failed = table[table["status"] == "failed"]
    done = int((table["status"] == "ok").sum())
    logger.info(
        f"preprocessing: {done} of {len(table)} scans done ({PREPROCESS_STATUS})"
    )
    for row in failed.itertuples():
        logger.error(
            f"preprocessing of scan {row.scan!r} failed in {row.step}: {row.error}"
        )


def scan_row(wildcards):
    return SHEET.loc[wildcards.scan]


def raw_inputs(wildcards):
    """A scan's raw files: mesh and landmarks JSON."""
    row = scan_row(wildcards)
    return {"mesh": row["mesh"], "landmarks": row["landmarks"]}


# The workflow scripts (this file is workflow/rules/common.smk).
SCRIPTS_DIR = Path(str(workflow.current_basedir)).parent / "scripts"


def library_modules(script):
    """The ``i3dmm`` source files a workflow script runs: its imports and theirs (an AST walk,
    function-level imports included), as paths inside the installed package."""
    import ast

    import i3dmm

    root = Path(i3dmm.__file__).parent

    def module_file(name):
        path = root.joinpath(*name.split(".")[1:])
        for origin in (path / "__init__.py", path.with_suffix(".py")):
            if origin.is_file():
                return origin
        return None

    def imported(path, package):
        names = set()
        for node in ast.walk(ast.parse(Path(path).read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")[
                        : len(package.split(".")) - node.level + 1
                    ]
                    base = ".".join(parts + ([base] if base else []))
                names.add(base)
                names.update(f"{base}.{a.name}" for a in node.names)
        found = set()
        for name in names:
            if name == "i3dmm" or name.startswith("i3dmm."):
                parts = name.split(".")
                for k in range(1, len(parts) + 1):  # parent packages run their __init__
                    origin = module_file(".".join(parts[:k]))
                    if origin is not None:
                        found.add((".".join(parts[:k]), origin))
        return found

    todo = list(imported(SCRIPTS_DIR / script, "workflow.scripts"))
    seen = {}
    while todo:
        name, origin = todo.pop()
        if name in seen:
            continue
        seen[name] = origin
        package = name if origin.name == "__init__.py" else name.rpartition(".")[0]
        todo.extend(imported(origin, package))
    return seen


def code_version(script):
    """Content hash of the library code a script runs (a param: editing a module re-runs the
    rules that import it, while moving the project to another folder changes nothing).
    """
    import hashlib

    digest = hashlib.sha256()
    for name, origin in sorted(library_modules(f"{script}.py").items()):
        for part in (name.encode(), origin.read_bytes()):
            digest.update(hashlib.sha256(part).digest())
    return digest.hexdigest()[:16]


# Outputs that other rules read, named once (paths relative to the working directory).
MODEL = "results/model/model.pt"
HEAD = "results/preprocessed/{scan}/head.ply"
HEAD_LANDMARKS = "results/preprocessed/{scan}/landmarks.json"
HEAD_TRANSFORM = "results/preprocessed/{scan}/transform.json"
HEAD_TEXTURE = "results/preprocessed/{scan}/texture.npz"
SAMPLES = "results/samples/{scan}.npz"
LIFTED = "results/landmarks/{scan}.json"
CROPPED = "results/cropped/{scan}.ply"
CROPPED_TEXTURE = "results/cropped/{scan}_texture.npz"
ALIGN_SUMMARY = "results/align/summary.json"
FIT_LATENTS = "results/fits/{scan}/latents.pt"
FIT_MESH = "results/fits/{scan}/mesh.ply"
ABLATION_MODEL = "results/ablations/{variant}/model/model.pt"


# A per-scan step that fails on a scan writes its failure record here (i3dmm.preprocess.failures).
FAILURE_RECORD = "results/failed/{scan}.json"
# The steps that write failure records: (script, its `cfg` param).
FAILING_STEPS = {
    "lift_landmarks": stage_config("landmarks"),
    "crop": stage_config("preprocess").get("crop") or {},
    "register": stage_config("preprocess").get("align") or {},
    "close": stage_config("preprocess").get("close") or {},
}


def failed_scans():
    """Scans left out of this run, {scan: {"step", "error"}}: those with a current failure
    record, and those whose files are missing. A stale record (the scan's files or
    the step's settings changed) lets the scan back in: its empty placeholder outputs are
    removed so that its steps run again."""
    from i3dmm.preprocess.failures import current_failure

    settings = None
    out = {}
    for scan in SHEET_SCANS:
        row = SHEET.loc[scan]
        if row["missing"]:
            out[scan] = {"step": "inputs", "error": row["missing"]}
        path = FAILURE_RECORD.format(scan=scan)
        if scan in out or not os.path.exists(path):
            continue
        if settings is None:
            settings = {
                s: {"cfg": c, "code": code_version(s)} for s, c in FAILING_STEPS.items()
            }
        record = current_failure(path, [row["mesh"], row["landmarks"]], settings)
        if record is not None:
            out[scan] = {"step": record["step"], "error": record["error"]}
        else:
            for placeholder in (
                LIFTED,
                CROPPED,
                CROPPED_TEXTURE,
                "results/align/{scan}.json",
            ):
                placeholder = placeholder.format(scan=scan)
                if os.path.exists(placeholder) and os.path.getsize(placeholder) == 0:
                    os.remove(placeholder)
    return out


def exclude_failed_training_scans():
    return STAGE_CONFIGS["preprocess"].failed_training_scans == "exclude"


def left_out_scans():
    """FAILED: failed_scans(), without the training scans when the config says `stop`
    (a failed training scan then stays in, and its failure stops alignment and training).
    """
    failed = failed_scans()
    if exclude_failed_training_scans():
        return failed
    return {s: f for s, f in failed.items() if SHEET.loc[s, "split"] != "train"}


FAILED = left_out_scans()
# The alignment keeps a failed training scan among its inputs (the failed steps leave empty
# placeholders it skips), so that its jobs stay the same from one run to the next.
ALIGN_SCANS = [
    s
    for s in SHEET_SCANS
    if SHEET.loc[s, "split"] == "train" and FAILED.get(s, {}).get("step") != "inputs"
]
ALL_SCANS = [s for s in SHEET_SCANS if s not in FAILED]
TRAIN_SCANS = [s for s in ALL_SCANS if SHEET.loc[s, "split"] == "train"]
TEST_SCANS = [s for s in ALL_SCANS if SHEET.loc[s, "split"] == "test"]


def failure_record(wildcards):
    """Params of the steps that record failures: the scan's failure record, its raw files,
    and whether a failure finishes with placeholders (a training scan, failures excluded).
    """
    return FAILURE_RECORD.format(scan=wildcards.scan)


def raw_files(wildcards):
    return [SHEET.loc[wildcards.scan, "mesh"], SHEET.loc[wildcards.scan, "landmarks"]]


def exclude_on_failure(wildcards):
    train = SHEET.loc[wildcards.scan, "split"] == "train"
    return bool(train and exclude_failed_training_scans())


# All rules set their conda directive to CONDA_ENV (the project's environment.yml; its post-deploy
# script installs the package). Local runs use the current environment.
CONDA_ENV = "../../environment.yml"


# ---- Target and input functions of each stage (snakemake --lint wants functions here,
# ---- not in the stage files).


# -- synth --
def synth_targets():
    """The contact sheet; before the sheet exists, the sheet itself (the demo's `synth`)."""
    return ["results/qa/contact_sheet.png"] if ALL_SCANS else [config["scans"]]


# -- preprocess --
def _test_scan_regex():
    """Wildcard pattern matching exactly the test scans (never 'summary')."""
    return "|".join(re.escape(s) for s in TEST_SCANS) or "(?!)"


def preprocess_cfg(step):
    """One step's sub-section of the `preprocess` config section."""
    return stage_config("preprocess").get(step, {}) or {}


def align_record(wildcards):
    return f"results/align/{wildcards.scan}.json"


def preprocess_targets():
    if len(TRAIN_SCANS) < 2:
        return []
    return ["results/qa/preprocess_grid.png", "results/qa/preprocess.tsv"]


# -- sample --
def sample_targets():
    """One SDF + colour sample file per scan of the sheet (train and test)."""
    return expand(SAMPLES, scan=ALL_SCANS)


# -- train --
def train_targets():
    return [MODEL] if TRAIN_SCANS else []


def train_scan_table():
    """The training scans' names (a param, so adding a test scan does not retrain)."""
    cols = ["scan", "subject", "expression", "hairstyle"]
    return SHEET.loc[TRAIN_SCANS, cols].to_dict("records")


# -- fit --
def test_scan_regex():
    """Wildcard pattern matching exactly the test scans."""
    import re

    return "|".join(re.escape(s) for s in TEST_SCANS) or "(?!)"


def fit_targets():
    return expand(FIT_MESH, scan=TEST_SCANS)


# -- evaluate --
def eval_methods():
    """Methods in the reconstruction table: the fit and the baselines. The PCA baseline needs
    the generator's truth (template correspondences): it is left out for scans without it;
    the linear 3DMM baseline runs where evaluate.linear_model names a model file.
    """
    methods = ["i3dmm", "mean", "nearest"]
    truth = stage_config("evaluate").get("truth", "results/synth/truth")
    if truth and len(TRAIN_SCANS) >= 2 and os.path.exists(pca_truth("template.json")):
        methods.append("pca")
    if stage_config("evaluate").get("linear_model", ""):
        methods.append("linear")
    return methods


def failed_scan_list():
    """The scans left out of this run: scan, split, step, error (listed beside the tables)."""
    return [
        {"scan": s, "split": SHEET.loc[s, "split"], **FAILED[s]}
        for s in SHEET_SCANS
        if s in FAILED
    ]


def fscore_thresholds_mm():
    """The F-score thresholds (mm) of the table's three F-score columns."""
    ev = STAGE_CONFIGS["evaluate"]
    return [ev.fscore_threshold_mm, *ev.fscore_mm]


def pca_truth(name):
    """A file of the generator's truth folder (template correspondences of the PCA baseline)."""
    return f"{stage_config('evaluate').get('truth', 'results/synth/truth')}/{name}"


def prediction_path(scan, method):
    """The mesh (model frame, vertex colours) that `method` predicts for test scan `scan`."""
    return {
        "i3dmm": FIT_MESH.format(scan=scan),
        "mean": "results/baselines/mean/mesh.ply",
        "nearest": f"results/baselines/nearest/{scan}/mesh.ply",
        "pca": f"results/baselines/pca/{scan}/mesh.ply",
        "linear": f"results/baselines/linear/{scan}/mesh.ply",
    }[method]


def prediction_mesh(wildcards):
    return prediction_path(wildcards.scan, wildcards.method)


def all_predictions(wildcards):
    """Every method's mesh for one test scan, in eval_methods() order."""
    return [prediction_path(wildcards.scan, m) for m in eval_methods()]


def evaluate_targets():
    if not TEST_SCANS or not TRAIN_SCANS:
        return []
    return [
        "results/tables/reconstruction.csv",
        "results/tables/reconstruction.md",
        *[f"results/renders/{s}.png" for s in TEST_SCANS],
    ]


# -- apps --
def apps_config():
    """The validated apps section as an ``i3dmm.apps.AppsConfig`` (defaults filled in)."""
    return STAGE_CONFIGS["apps"]


APPS_VIEW = (
    "image_size",
    "distance",
    "fov_deg",
    "renderer",
    "mesh_resolution",
    "mesh_coarse_resolution",
    "trace",
)


def apps_params(*keys):
    """The given keys of the apps section (only those set: the rest take their defaults)."""
    section = stage_config("apps")
    return {k: section[k] for k in keys if k in section}


def apps_scan(key):
    """A configured scan of the apps section, or the first test scan."""
    return stage_config("apps").get(key) or (TEST_SCANS[0] if TEST_SCANS else "")


def apps_pairs():
    """Texture transfer pairs (source of the colours, target geometry)."""
    from i3dmm.apps.texture import default_pairs

    pairs = [tuple(p) for p in apps_config().texture_pairs]
    return pairs or default_pairs(
        TEST_SCANS, dict(zip(SHEET["scan"], SHEET["subject"]))
    )


def apps_truth(name):
    return f"{apps_config().truth}/{name}"


def apps_has_truth():
    """Generator truth for every test scan (>= 2): enables the correspondence evaluation and
    the landmark transfer errors. Real scans have none (or set apps.truth to "")."""
    return (
        bool(apps_config().truth)
        and len(TEST_SCANS) >= 2
        and all(os.path.exists(apps_truth(f"{s}.npz")) for s in TEST_SCANS)
    )


def apps_truth_files(ext):
    """The test scans' truth files (``ext`` npz or json), or none without truth."""
    return [apps_truth(f"{s}.{ext}") for s in TEST_SCANS] if apps_has_truth() else []


def apps_scan_files(scans, fits="results/fits"):
    """Per-scan inputs of the correspondence and annotation rules (flat lists by kind)."""
    return {
        "latents": [f"{fits}/{s}/latents.pt" for s in scans],
        "meshes": [f"{fits}/{s}/mesh.ply" for s in scans],
        "transforms": expand(HEAD_TRANSFORM, scan=scans),
        "landmarks": expand(HEAD_LANDMARKS, scan=scans),
        "raw": [SHEET.loc[s, "mesh"] for s in scans],
    }


def apps_edit_labels():
    from i3dmm.apps.latent import parse_edit

    return [parse_edit(s).label() for s in apps_config().edits]


def apps_completion_scans():
    scans = list(apps_config().completion_scans)
    return scans or TEST_SCANS[:1]


def apps_targets():
    if not TEST_SCANS or not TRAIN_SCANS:
        return []
    cfg = apps_config()
    edit_scan = apps_scan("edit_scan")
    targets = [
        *[f"results/apps/texture_transfer/{a}/to_{b}.png" for a, b in apps_pairs()],
        "results/apps/edit/components.png",
        f"results/apps/edit/{edit_scan}/edits.png",
        "results/apps/samples/samples.png",
        "results/apps/annotation/annotation.png",
    ]
    if apps_has_truth():
        targets.append("results/tables/correspondence.csv")
    targets += [f"results/apps/completion/{s}.png" for s in apps_completion_scans()]
    return targets


# -- ablations --
ABLATION_VARIANTS = list(config.get("ablations") or {})


def ablation_regex():
    return "|".join(re.escape(v) for v in ABLATION_VARIANTS) or "(?!)"


def ablation_section(variant, section):
    """One config section with the variant's one switch applied."""
    from i3dmm.evaluate.ablation import variant_section

    return variant_section(config, config.get("ablations") or {}, variant, section)


def ablation_train_samples(variant):
    """The variant's own training samples if it changes the sampling, else the shared ones."""
    if ablation_section(variant, "sampling") != stage_config("sampling"):
        return [f"results/ablations/{variant}/samples/{s}.npz" for s in TRAIN_SCANS]
    return expand(SAMPLES, scan=TRAIN_SCANS)


def ablation_metric_files():
    full = [f"results/metrics/{s}/i3dmm.csv" for s in TEST_SCANS]
    return full + [
        f"results/ablations/{v}/metrics/{s}/i3dmm.csv"
        for v in ABLATION_VARIANTS
        for s in TEST_SCANS
    ]


def ablation_meshes():
    full = expand(FIT_MESH, scan=TEST_SCANS)
    return full + [
        f"results/ablations/{v}/fits/{s}/mesh.ply"
        for v in ABLATION_VARIANTS
        for s in TEST_SCANS
    ]


def ablation_apps_files(variant, truth_ext):
    """Inputs of a variant's correspondence (truth npz) or annotation (truth json) job."""
    files = apps_scan_files(TEST_SCANS, f"results/ablations/{variant}/fits")
    files["model"] = ABLATION_MODEL.format(variant=variant)
    files["truth"] = apps_truth_files(truth_ext)
    return files


def ablation_truth_files(full, variant):
    """One file per variant (the full model first), e.g. correspondence summaries; none
    without the generator's truth."""
    if not apps_has_truth():
        return []
    return [full] + [variant.format(variant=v) for v in ABLATION_VARIANTS]


def ablation_targets():
    if not TEST_SCANS or not TRAIN_SCANS or not ABLATION_VARIANTS:
        return []
    return ["results/tables/ablation.csv", "results/tables/ablation.md"]

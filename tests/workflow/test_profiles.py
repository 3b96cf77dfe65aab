"""The cluster profile names rules that exist: Snakemake ignores a rule name in
``set-resources`` or ``set-threads`` that the workflow does not have, so that rule's jobs would
run with the defaults (one CPU, 30 minutes, no GPU)."""

import re
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]


def workflow_rules() -> set[str]:
    """Every rule name of the workflow, ``use rule ... as`` copies included."""
    names: set[str] = set()
    for path in [ROOT / "workflow/Snakefile", *sorted((ROOT / "workflow/rules").glob("*.smk"))]:
        text = path.read_text()
        names |= set(re.findall(r"^rule (\w+):", text, re.MULTILINE))
        names |= set(re.findall(r"^use rule \w+ as (\w+)", text, re.MULTILINE))
    return names


def slurm_profile() -> dict:
    return yaml.safe_load((ROOT / "workflow/profiles/slurm/config.yaml").read_text())


def test_the_slurm_profile_names_only_rules_of_the_workflow():
    rules, profile = workflow_rules(), slurm_profile()
    assert {"train", "fit", "extract_fit", "train_ablation", "sample"} <= rules
    for key in ("set-resources", "set-threads"):
        assert set(profile[key]) <= rules, f"{key}: no such rules {set(profile[key]) - rules}"


def test_training_fitting_and_extraction_get_a_gpu_and_their_threads_on_the_cluster():
    profile = slurm_profile()
    heavy = {r for r in workflow_rules() if r.startswith(("train", "fit", "extract"))}
    assert {"train_ablation", "fit_ablation", "extract_mean", "extract_ablation"} <= heavy
    for rule in heavy:
        resources = profile["set-resources"].get(rule, {})
        assert resources.get("gpu") == 1, rule
        assert profile["set-threads"].get(rule) == resources["cpus_per_task"], rule

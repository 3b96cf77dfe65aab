"""The whole workflow by subprocess: lint, dry runs, a tiny end-to-end run, nothing left to do."""

import shutil

import pandas as pd
import pytest

from i3dmm import io
from tests.support.workflow import ROOT, copy_project, planned_jobs, snakemake


def test_lint_is_clean(tmp_path):
    copy_project(tmp_path)
    out = snakemake(tmp_path, "--lint")
    assert "Congratulations, your workflow is in a good condition!" in out.stdout + out.stderr


def test_demo_before_synth_plans_only_the_generator(tmp_path):
    copy_project(tmp_path)
    assert planned_jobs(tmp_path, "synth") == {"synth": 1}
    # no sheet yet: the default target is the sheet, which the generator writes
    assert planned_jobs(tmp_path) == {"synth": 1, "all": 1}


def test_no_rule_names_a_path_with_an_empty_scan(tmp_path):
    """Before the sheet exists there are no test scans: no rule may build a path such as
    results/fits//latents.pt from the empty scan id (Snakemake warns of a double '/')."""
    copy_project(tmp_path)
    out = snakemake(tmp_path, "-n", "synth")
    assert "double '/'" not in out.stdout + out.stderr


@pytest.mark.parametrize("overlay", ["cpu.yaml", "paper.yaml"])
def test_each_shipped_config_parses_over_the_demo(tmp_path, overlay):
    """config/cpu.yaml (an overlay) and paper.yaml pass every stage's validation."""
    copy_project(tmp_path)
    assert planned_jobs(tmp_path, "synth", "--configfile", f"config/{overlay}") == {"synth": 1}


def test_bad_config_is_rejected(tmp_path):
    copy_project(tmp_path)
    out = snakemake(tmp_path, "-n", "--config", "scans=3", check=False)
    assert out.returncode != 0 and "scans" in out.stdout + out.stderr


def rules_importing(project, module: str, planned: set[str]) -> set[str]:
    """The rules among ``planned`` whose workflow script runs library ``module``."""
    import re

    from i3dmm.provenance import library_modules

    rules = set()
    for smk in (project / "workflow" / "rules").glob("*.smk"):
        for name, body in re.findall(r"(?ms)^rule (\w+):(.*?)(?=^rule |\Z)", smk.read_text()):
            script = re.search(r'script:\s*"\.\./scripts/(\w+\.py)"', body)
            if name in planned and script:
                path = project / "workflow" / "scripts" / script.group(1)
                if module in library_modules(path, "i3dmm", project / "i3dmm"):
                    rules.add(name)
    return rules


def test_ablation_variants_and_yaml_number_strings_are_checked_at_parse_time(tmp_path):
    copy_project(tmp_path)
    overlay = tmp_path / "config" / "overlay.yaml"
    overlay.write_text("train: {lr_net: 1e-4}\nablations: {sequential: {train: {shedule: x}}}\n")
    out = snakemake(tmp_path, "-n", "synth", "--configfile", str(overlay), check=False)
    text = out.stdout + out.stderr
    assert out.returncode != 0 and "ablations.sequential.train.shedule" in text
    overlay.write_text("train: {lr_net: 1e-4}\n")  # YAML 1.1 reads 1e-4 as a string
    assert planned_jobs(tmp_path, "synth", "--configfile", str(overlay)) == {"synth": 1}


@pytest.mark.slow
def test_tiny_end_to_end_run_then_nothing_to_do(tmp_path):
    copy_project(tmp_path)
    tiny = ["--configfile", str(tmp_path / "config" / "config.yaml"), str(ROOT / "tests/tiny.yaml")]
    snakemake(tmp_path, "synth", *tiny)
    sheet = io.read_sheet(tmp_path / "results/synth/scans.tsv")
    assert sorted(sheet["split"]) == ["test", "train", "train", "train", "train"]
    plan = planned_jobs(tmp_path, *tiny)
    assert plan["train"] == 1 and plan["align"] == 1 and plan["sample"] == 5
    snakemake(tmp_path, *tiny)
    for path in [
        "results/qa/contact_sheet.png",
        "results/qa/preprocess_grid.png",
        "results/model/model.pt",
        "results/model/loss.png",
        "results/tables/reconstruction.csv",
        "results/tables/reconstruction.md",
    ]:
        assert (tmp_path / path).stat().st_size > 0, path
    table = pd.read_csv(tmp_path / "results/tables/reconstruction.csv")
    assert set(table["method"]) >= {"i3dmm", "mean", "nearest"}
    assert table["chamfer_mm"].notna().all() and (table["chamfer_mm"] > 0).all()
    # a second run finds nothing to do
    assert planned_jobs(tmp_path, *tiny) == {}
    # ... and neither does a copy of the finished project in another folder (cp -a)
    moved = tmp_path.parent / f"{tmp_path.name}_moved"
    shutil.copytree(tmp_path, moved, symlinks=True)
    moved_cfg = [
        "--configfile",
        str(moved / "config" / "config.yaml"),
        str(ROOT / "tests/tiny.yaml"),
    ]
    assert planned_jobs(moved, *moved_cfg) == {}
    shutil.rmtree(moved)
    # editing a library module plans exactly the rules whose scripts import it, and undoing
    # the edit leaves nothing to do again
    module = tmp_path / "i3dmm" / "evaluate" / "tables.py"
    original = module.read_text()
    module.write_text(original + "\n# an edit\n")
    expected = rules_importing(tmp_path, "i3dmm.evaluate.tables", planned=set(plan))
    assert expected and set(planned_jobs(tmp_path, *tiny)) - {"all"} == expected
    module.write_text(original)
    assert planned_jobs(tmp_path, *tiny) == {}
    # a new test scan schedules only its own jobs (and the aggregations), never training
    test_row = sheet[sheet["split"] == "test"].iloc[0]
    new = test_row.copy()
    new["scan"] = test_row["scan"] + "_copy"
    for col in ("mesh", "landmarks"):
        src = tmp_path / "results/synth" / test_row[col]
        dst = src.parent.parent / new["scan"] / src.name
        shutil.copytree(src.parent, dst.parent, dirs_exist_ok=True)
    truth = tmp_path / "results/synth/truth"
    for suffix in (".json", ".npz"):  # the generator's truth, for the correspondence scores
        shutil.copy(truth / f"{test_row['scan']}{suffix}", truth / f"{new['scan']}{suffix}")
    raw = pd.read_csv(tmp_path / "results/synth/scans.tsv", sep="\t", dtype=str)
    row = raw[raw["scan"] == test_row["scan"]].iloc[0].copy()
    row["scan"] = new["scan"]
    row["mesh"] = row["mesh"].replace(test_row["scan"], new["scan"])
    row["landmarks"] = row["landmarks"].replace(test_row["scan"], new["scan"])
    io.write_sheet(tmp_path / "results/synth/scans.tsv", pd.concat([raw, row.to_frame().T]))
    plan = planned_jobs(tmp_path, *tiny)
    assert "train" not in plan and "align" not in plan
    assert plan["fit"] == 1 and plan["sample"] == 1 and plan["lift_landmarks"] == 1

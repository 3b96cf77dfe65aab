import importlib.util

import pandas as pd
import pytest
from workflow_utils import copy_project, planned_jobs

from i3dmm.ablation import ablation_markdown, ablation_table, merge_config, variant_section

VARIANTS = {
    "uniform_sampling": {"sampling": {"landmark_ratio": 0.0}},
    "no_landmark_loss": {"train": {"loss": {"landmark": 0.0}}},
}


def test_merge_changes_only_the_switch():
    base = {"loss": {"sdf": 1.0, "landmark": 1.0}, "epochs": 5}
    merged = merge_config(base, {"loss": {"landmark": 0.0}})
    assert merged == {"loss": {"sdf": 1.0, "landmark": 0.0}, "epochs": 5}
    assert base["loss"]["landmark"] == 1.0  # the base is not modified


def test_variant_sections():
    config = {"sampling": {"num_samples": 10}, "train": {"epochs": 3}}
    assert variant_section(config, VARIANTS, "uniform_sampling", "sampling") == {
        "num_samples": 10,
        "landmark_ratio": 0.0,
    }
    assert variant_section(config, VARIANTS, "uniform_sampling", "train") == {"epochs": 3}
    assert variant_section(config, VARIANTS, "i3dmm", "sampling") == {"num_samples": 10}
    with pytest.raises(ValueError, match="variant"):
        variant_section(config, VARIANTS, "nope", "train")


def _metrics(scan, chamfer, colour):
    return pd.DataFrame(
        [
            dict(
                scan=scan,
                method="i3dmm",
                region=r,
                chamfer_mm=chamfer * k,
                fscore=90.0,
                fscore_1mm=50.0,
                fscore_2_5mm=80.0,
                colour=colour,
            )  # fmt: skip
            for r, k in (("face", 1.0), ("full", 3.0))
        ]
    )


def test_table_means_face_region_and_bolds_the_best():
    tables = {
        "i3dmm": pd.concat([_metrics("a", 1.0, 0.06), _metrics("b", 2.0, 0.08)]),
        "uniform_sampling": pd.concat([_metrics("a", 2.0, 0.05), _metrics("b", 2.0, 0.05)]),
    }
    table = ablation_table(tables)
    assert list(table["variant"]) == ["uniform_sampling", "i3dmm"]
    assert table.set_index("variant").loc["i3dmm", "chamfer_mm"] == pytest.approx(1.5)
    md = ablation_markdown(table)
    assert "**1.5000**" in md and "**0.0500**" in md
    with pytest.raises(ValueError, match="unknown variants"):
        ablation_table({"other": tables["i3dmm"]})


def _demo_sheet(tmp):
    rows = []
    for s in ("a", "b"):
        for split in ("train", "test"):
            scan = f"{s}_{split}"
            rows.append(dict(scan=scan, subject=s + split, expression="neutral",
                             hairstyle="short", split=split, mesh=f"{scan}/m.obj",
                             landmarks=f"{scan}/l.json"))  # fmt: skip
            (tmp / "data" / scan).mkdir(parents=True)
            for f in ("m.obj", "l.json"):
                (tmp / "data" / scan / f).write_text("")
    pd.DataFrame(rows).to_csv(tmp / "data/scans.tsv", sep="\t", index=False)


def test_ablation_dry_run_adds_three_trainings_and_shares_preprocessing(tmp_path):
    copy_project(tmp_path, "data/scans.tsv")
    _demo_sheet(tmp_path)
    jobs = planned_jobs(tmp_path, "ablations")
    assert jobs["train_ablation"] == 3 and jobs["train"] == 1
    assert jobs["fit_ablation"] == 3 * 2 and jobs["fit"] == 2
    assert jobs["sample_ablation"] == 2  # uniform sampling: its own training samples only
    assert jobs["sample"] == 4 and jobs["close"] == 4 and jobs["align"] == 1  # computed once
    assert jobs["ablation_table"] == 1


@pytest.mark.skipif(
    importlib.util.find_spec("snakemake_executor_plugin_slurm") is None,
    reason="snakemake-executor-plugin-slurm not installed (pip install -e '.[slurm]')",
)
def test_slurm_profile_plans_the_same_jobs(tmp_path):
    copy_project(tmp_path, "data/scans.tsv")
    _demo_sheet(tmp_path)
    slurm = planned_jobs(tmp_path, "--profile", "workflow/profiles/slurm", "ablations")
    assert slurm == planned_jobs(tmp_path, "ablations")


def test_default_profile_parses_and_plans_the_same_jobs(tmp_path):
    copy_project(tmp_path, "data/scans.tsv")
    _demo_sheet(tmp_path)
    local = planned_jobs(tmp_path, "--workflow-profile", "workflow/profiles/default", "ablations")
    assert local and local == planned_jobs(tmp_path, "ablations")

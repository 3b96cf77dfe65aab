import importlib.util

import pandas as pd
import pytest

from i3dmm.evaluate.ablation import (
    ablation_markdown,
    ablation_table,
    merge_config,
    transfer_medians,
    variant_section,
)
from tests.support.workflow import copy_project, planned_jobs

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


def test_truth_rows_take_medians_without_the_identity_transfer():
    transfer = pd.DataFrame(
        {
            "source": ["a", "a", "a", "a", "a", "a"],
            "scan": ["a", "b", "b", "b", "c", "b"],
            "landmark": ["nose_tip", "nose_tip", "chin", "left_ear_top", "left_ear_top", "chin"],
            "error_mm": [100.0, 2.0, 4.0, 5.0, float("nan"), 50.0],
            "method": ["i3dmm"] * 5 + ["no_deformation"],
        }
    )
    assert transfer_medians(transfer) == {"face_transfer_mm": 3.0, "ear_transfer_mm": 5.0}
    tables = {"i3dmm": _metrics("a", 1.0, 0.06), "sequential": _metrics("a", 1.0, 0.06)}
    corr = {"i3dmm": {"cross": {"median": 3.0}}, "sequential": {"cross": {"median": 4.0}}}
    table = ablation_table(tables, correspondence=corr, transfer=dict.fromkeys(tables, transfer))
    assert list(table["correspondence_mm"]) == [4.0, 3.0]
    md = ablation_markdown(table)
    assert "| Correspondence (mm) ↓ | 4.0000 | **3.0000** |" in md
    assert "Ear landmark transfer (mm)" in md
    assert "Correspondence" not in ablation_markdown(ablation_table(tables))
    with pytest.raises(ValueError, match="correspondence must cover"):
        ablation_table(tables, correspondence={"i3dmm": corr["i3dmm"]})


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


def test_with_generator_truth_each_variant_also_gets_correspondences(tmp_path):
    copy_project(tmp_path, "data/scans.tsv")
    _demo_sheet(tmp_path)
    truth = tmp_path / "results/synth/truth"
    truth.mkdir(parents=True)
    for scan in ("a_test", "b_test"):
        for ext in ("npz", "json"):
            (truth / f"{scan}.{ext}").write_text("")
    jobs = planned_jobs(tmp_path, "ablations")
    assert jobs["correspondence_ablation"] == 3 and jobs["annotation_ablation"] == 3
    assert jobs["apps_correspondence"] == 1 and jobs["apps_annotation"] == 1  # full model

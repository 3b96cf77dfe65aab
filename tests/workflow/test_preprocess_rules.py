"""The preprocessing rules by subprocess: dry run, end-to-end run, incremental re-runs,
bad input with --keep-going."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import trimesh

from i3dmm import io
from i3dmm.geometry.transforms import apply, procrustes
from tests.support.shapes import HEAD_FACE, write_scan
from tests.support.workflow import copy_project, snakemake
from tests.support.workflow import planned_jobs as _planned_jobs

TARGETS = ["results/qa/preprocess.tsv", "results/qa/preprocess_grid.png"]


def make_project(tmp: Path, scans):
    """A copied project whose sheet data/scans.tsv holds synthetic test-shape scans."""
    copy_project(tmp, "data/scans.tsv")
    # These analytic heads are surfaces of revolution, on which ICP is degenerate (it may spin
    # about the axis): align them by landmarks only. The generator-data tests cover "icp".
    cfg = tmp / "config" / "config.yaml"
    assert "preprocess:" not in cfg.read_text()  # the demo aligns with the default, icp
    cfg.write_text(cfg.read_text() + "preprocess:\n  align:\n    refine: none\n")
    rows = [write_scan(tmp / "data", **s)[0] for s in scans]
    io.write_sheet(tmp / "data" / "scans.tsv", pd.DataFrame(rows))
    return rows


def add_rows(tmp: Path, rows):
    sheet = pd.read_csv(tmp / "data" / "scans.tsv", sep="\t", dtype=str)
    io.write_sheet(tmp / "data" / "scans.tsv", pd.concat([sheet, pd.DataFrame(rows)]))


def planned_jobs(tmp: Path, *targets) -> dict[str, int]:
    return _planned_jobs(tmp, *(targets or TARGETS))


BASE = [
    {"scan": "a0", "subject": 0, "seed": 0},
    {"scan": "a1", "subject": 0, "seed": 1, "units": "cm"},
    {"scan": "b0", "subject": 1, "seed": 2},
    {"scan": "t0", "subject": 2, "seed": 3, "split": "test"},
]


def test_dry_run_plans_the_chain(tmp_path):
    make_project(tmp_path, BASE)
    jobs = planned_jobs(tmp_path)
    assert jobs == {
        "lift_landmarks": 4,
        "crop": 4,
        "align": 1,
        "register": 1,
        "close": 4,
        "qa_render": 4,
        "qa_preprocess": 1,
    }


@pytest.mark.slow
def test_end_to_end_incremental_and_bad_input(tmp_path):
    make_project(tmp_path, BASE)
    snakemake(tmp_path, *TARGETS)
    table = pd.read_csv(tmp_path / "results/qa/preprocess.tsv", sep="\t")
    assert table["watertight"].all() and table["inside_cube"].all()
    assert table["volume_ok"].all() and table["winding_consistent"].all()
    for scan in ("a0", "a1", "b0", "t0"):
        head = trimesh.load(tmp_path / f"results/preprocessed/{scan}/head.ply", process=False)
        assert head.is_watertight and head.is_winding_consistent and head.volume > 0
        assert np.abs(head.vertices).max() <= 1.0
    assert planned_jobs(tmp_path) == {}  # nothing left to do

    # 1. A new test scan: only its own jobs (the training alignment is untouched).
    add_rows(tmp_path, [write_scan(tmp_path / "data", "t1", 3, "test", seed=9)[0]])
    assert planned_jobs(tmp_path) == {
        "lift_landmarks": 1,
        "crop": 1,
        "register": 1,
        "close": 1,
        "qa_render": 1,
        "qa_preprocess": 1,
    }
    snakemake(tmp_path, *TARGETS)

    # 2. A new training scan with the mean landmarks: the synchronisation re-runs, but every
    #    transform stays within tolerance, so after `align_all` only the new scan is closed.
    summary = io.read_json(tmp_path / "results/align/summary.json")
    mean = np.array(summary["mean_landmarks"], dtype=float)
    subject1 = HEAD_FACE * np.array([1.05, 0.97, 1.02])  # write_scan's subject 1 scaling
    placed = apply(procrustes(mean[:8], subject1), mean[:12])  # mean landmarks on the head
    row, _ = write_scan(
        tmp_path / "data", "m0", 1, "train", seed=7, face=placed[:8], ears=placed[8:12]
    )
    add_rows(tmp_path, [row])
    before = {s: (tmp_path / f"results/align/{s}.json").read_bytes() for s in ("a0", "a1", "b0")}
    snakemake(tmp_path, "align_all")
    after = {s: (tmp_path / f"results/align/{s}.json").read_bytes() for s in before}
    moved = sorted(s for s in before if before[s] != after[s])
    jobs = planned_jobs(tmp_path)
    assert jobs.get("close", 0) == 1 + len(moved)
    assert jobs.get("lift_landmarks", 0) == 0 and jobs.get("crop", 0) == 0
    assert moved == []  # the mean-shaped scan moves nobody beyond tolerance
    snakemake(tmp_path, *TARGETS)
    assert planned_jobs(tmp_path) == {}

    # 3. Bad test scans: one clear error per scan; --keep-going finishes the others.
    bad = []
    r, _ = write_scan(tmp_path / "data", "bad_empty", 0, "test", seed=11)
    (tmp_path / "data/scans/bad_empty/mesh.ply").write_text("ply\nformat ascii 1.0\nend_header\n")
    bad.append(r)
    r, _ = write_scan(tmp_path / "data", "bad_units", 0, "test", seed=12, units="m")
    lm = io.read_json(tmp_path / "data/scans/bad_units/landmarks.json")
    io.write_json(tmp_path / "data/scans/bad_units/landmarks.json", dict(lm, units="mm"))
    bad.append(r)
    good, _ = write_scan(tmp_path / "data", "t2", 2, "test", seed=13)
    add_rows(tmp_path, [*bad, good])
    out = snakemake(tmp_path, "--keep-going", *TARGETS, check=False)
    assert out.returncode != 0
    assert (tmp_path / "results/preprocessed/t2/head.ply").exists()
    log_empty = (tmp_path / "logs/landmarks/bad_empty.log").read_text()
    log_units = (tmp_path / "logs/landmarks/bad_units.log").read_text()
    assert "scan 'bad_empty'" in log_empty and ("empty" in log_empty or "read" in log_empty)
    assert "scan 'bad_units'" in log_units and "wrong 'units'" in log_units


MIRRORED = [3, 2, 1, 0, 4, 6, 5, 7]  # the face order with the subject's left/right swapped


@pytest.mark.slow
def test_keep_going_completes_the_good_scans_and_reports_the_bad(tmp_path):
    """A sheet row whose mesh file does not exist and a scan with mirrored face landmarks:
    with --keep-going every other scan is preprocessed; the status table and the logs name
    each bad scan, its step and the defect."""
    make_project(tmp_path, BASE)
    mirror, _ = write_scan(tmp_path / "data", "mirror", 2, "test", seed=21)
    doc = io.read_json(tmp_path / "data/scans/mirror/landmarks.json")
    doc["face_3d"] = [doc["face_3d"][i] for i in MIRRORED]
    io.write_json(tmp_path / "data/scans/mirror/landmarks.json", doc)
    gone = dict(mirror, scan="gone", mesh="scans/gone/mesh.ply", landmarks=mirror["landmarks"])
    add_rows(tmp_path, [mirror, gone])
    assert "missing_input" not in planned_jobs(tmp_path)  # the DAG builds, 'gone' left out

    out = snakemake(tmp_path, "--keep-going", *TARGETS, check=False)
    assert out.returncode != 0
    for scan in ("a0", "a1", "b0", "t0"):  # every good scan's preprocessing completed
        assert (tmp_path / f"results/preprocessed/{scan}/head.ply").exists()
        assert (tmp_path / f"results/qa/preprocess/{scan}.png").exists()
    gone_error = "scan 'gone': mesh file 'data/scans/gone/mesh.ply'"
    assert not (tmp_path / "logs/missing/gone.log").exists()  # known before any job ran
    mirror_error = "scan 'mirror': face landmark order looks mirrored"
    assert mirror_error in (tmp_path / "logs/landmarks/mirror.log").read_text()
    status = pd.read_csv(tmp_path / "results/qa/preprocess_status.tsv", sep="\t").set_index("scan")
    assert (status.loc[["a0", "a1", "b0", "t0"], "status"] == "ok").all()
    assert status.loc["gone", "status"] == "failed" and status.loc["gone", "step"] == "inputs"
    assert gone_error in status.loc["gone", "error"]
    assert "does not exist" in status.loc["gone", "error"]
    assert status.loc["mirror", "status"] == "failed"
    assert status.loc["mirror", "step"] == "lift_landmarks"
    assert mirror_error in status.loc["mirror", "error"]
    log = out.stdout + out.stderr  # Snakemake's own log lists the failed scans and why
    assert f"preprocessing of scan 'gone' failed in inputs: {gone_error}" in log
    assert "preprocessing of scan 'mirror' failed in lift_landmarks: " + mirror_error in log


def test_a_failed_training_scan_is_left_out_and_comes_back_once_fixed(tmp_path):
    """A training scan whose landmarks are in the wrong units: `align_all` and the
    preprocessing complete for the others, the status table says why it is out, the next
    plan is empty, and once its file is fixed it comes back by itself."""
    make_project(tmp_path, BASE)
    row, _ = write_scan(tmp_path / "data", "x0", 1, "train", seed=5, units="m")
    lm_path = tmp_path / "data/scans/x0/landmarks.json"
    good = io.read_json(lm_path)
    io.write_json(lm_path, dict(good, units="mm"))
    add_rows(tmp_path, [row])
    snakemake(tmp_path, "align_all")  # completes: x0 is left out of the alignment
    summary = io.read_json(tmp_path / "results/align/summary.json")
    assert summary["scans"] == ["a0", "a1", "b0"]
    record = io.read_json(tmp_path / "results/failed/x0.json")
    assert record["step"] == "lift_landmarks" and "wrong 'units'" in record["error"]
    snakemake(tmp_path, *TARGETS)
    status = pd.read_csv(tmp_path / "results/qa/preprocess_status.tsv", sep="\t").set_index("scan")
    assert (status.loc[["a0", "a1", "b0", "t0"], "status"] == "ok").all()
    assert status.loc["x0", "status"] == "failed" and status.loc["x0", "step"] == "lift_landmarks"
    assert "scan 'x0'" in status.loc["x0", "error"] and "wrong 'units'" in status.loc["x0", "error"]
    assert planned_jobs(tmp_path) == {}  # the plan stays the same while x0 is broken
    io.write_json(lm_path, good)  # fixed: x0 comes back in
    jobs = planned_jobs(tmp_path)
    assert jobs["lift_landmarks"] == 1 and jobs["crop"] == 1 and jobs["align"] == 1
    snakemake(tmp_path, *TARGETS)
    assert io.read_json(tmp_path / "results/align/summary.json")["scans"] == [
        "a0",
        "a1",
        "b0",
        "x0",
    ]
    assert not (tmp_path / "results/failed/x0.json").exists()


def test_failed_training_scans_stop_the_alignment_when_configured(tmp_path):
    make_project(tmp_path, BASE[:3])
    row, _ = write_scan(tmp_path / "data", "x0", 1, "train", seed=5, units="m")
    lm_path = tmp_path / "data/scans/x0/landmarks.json"
    io.write_json(lm_path, dict(io.read_json(lm_path), units="mm"))
    add_rows(tmp_path, [row])
    stop = tmp_path / "config" / "stop.yaml"
    stop.write_text("preprocess: {failed_training_scans: stop}\n")
    out = snakemake(tmp_path, "align_all", "--configfile", str(stop), check=False)
    assert out.returncode != 0 and not (tmp_path / "results/align/summary.json").exists()
    assert "wrong 'units'" in io.read_json(tmp_path / "results/failed/x0.json")["error"]
    assert planned_jobs(tmp_path, "align_all", "--configfile", str(stop))["lift_landmarks"] == 1
    # the default (exclude) leaves it out: the alignment of the others completes
    snakemake(tmp_path, "align_all")
    assert io.read_json(tmp_path / "results/align/summary.json")["scans"] == ["a0", "a1", "b0"]

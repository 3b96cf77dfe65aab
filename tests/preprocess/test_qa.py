"""The QA table's landmark residual flag and the preprocessing status table."""

import numpy as np
import pandas as pd
import pytest
import trimesh

from i3dmm import io
from i3dmm.geometry.transforms import apply, procrustes
from i3dmm.preprocess.qa import QAConfig, head_row, run_qa_status, status_row
from tests.support.shapes import HEAD_FACE

MIRRORED = [3, 2, 1, 0, 4, 6, 5, 7]


def _model_landmarks(face_mm, mm_per_unit=200.0):
    lm = np.full((16, 3), np.nan)
    lm[:8] = face_mm / mm_per_unit
    return lm


def test_the_share_of_a_head_outside_the_cube_is_a_column():
    from i3dmm.preprocess.qa import qa_table

    head = trimesh.creation.box(extents=[2.0, 2.0, 2.0])
    head = head.subdivide().subdivide().subdivide()
    head.vertices[:, 0] += 0.5  # a quarter of the x extent out: the +x face and 1/4 of 4 sides
    lm = _model_landmarks(HEAD_FACE)
    row = head_row("big", "test", head, lm, HEAD_FACE, 200.0, 5.0)
    assert not row["inside_cube"] and row["outside_share"] == pytest.approx(2 / 6, abs=0.02)
    inside = head_row(
        "ok", "test", trimesh.creation.icosphere(radius=0.5), lm, HEAD_FACE, 200.0, 5.0
    )
    assert inside["outside_share"] == 0.0
    assert list(qa_table([row, inside]).columns)[-2:] == ["outside_share", "vertices"]


def test_residual_over_the_limit_is_flagged():
    head = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    limit = QAConfig().max_residual_mm
    ok = head_row("good", "test", head, _model_landmarks(HEAD_FACE + 1.0), HEAD_FACE, 200.0, limit)
    assert ok["residual_ok"] and ok["residual_mm"] == pytest.approx(np.sqrt(3.0), abs=1e-3)
    # a mirrored order, rigidly aligned onto the mean face as well as it goes
    mirrored = HEAD_FACE[MIRRORED]
    aligned = apply(procrustes(mirrored, HEAD_FACE), mirrored)
    bad = head_row("mir", "test", head, _model_landmarks(aligned), HEAD_FACE, 200.0, limit)
    assert bad["residual_mm"] > limit and not bad["residual_ok"]  # 19.3 mm here
    with pytest.raises(ValueError, match="max_residual_mm"):
        QAConfig(max_residual_mm=0.0).check()


def test_status_row_reports_the_first_step_without_output():
    steps = [
        ("lift_landmarks", True, None),
        ("crop", False, "scan 'x': boom"),
        ("close", False, None),
    ]
    assert status_row("x", "test", steps) == {
        "scan": "x",
        "split": "test",
        "status": "failed",
        "step": "crop",
        "error": "scan 'x': boom",
    }
    assert status_row("y", "test", [("crop", True, None)])["status"] == "ok"
    assert status_row("z", "train", [("align", False, None)])["status"] == "not run"


def test_run_qa_status_reads_the_failing_logs(tmp_path):
    from i3dmm.log import setup_logging

    (tmp_path / "lm_a.json").write_text("{}")
    log = tmp_path / "crop_a.log"
    logger = setup_logging(str(log), "crop")
    logger.info("cropping")
    logger.error("failed: %s", "scan 'a': head does not fit")
    for handler in list(__import__("logging").getLogger().handlers):
        handler.close()
    steps = [("lift_landmarks", tmp_path / "lm_a.json", tmp_path / "lift_a.log")]
    steps.append(("crop", tmp_path / "crop_a.ply", log))
    table = run_qa_status(
        ["a", "gone"],
        ["test", "train"],
        ["", "mesh file 'm.obj' (scan sheet 's.tsv') does not exist"],
        [steps, []],
        tmp_path / "status.tsv",
    )
    back = pd.read_csv(tmp_path / "status.tsv", sep="\t", keep_default_na=False)
    assert back.to_dict("records") == table.to_dict("records")
    assert table.loc[0, "step"] == "crop" and table.loc[0, "status"] == "failed"
    assert table.loc[0, "error"] == "scan 'a': head does not fit"
    assert table.loc[1, "step"] == "inputs"
    assert (
        table.loc[1, "error"]
        == "scan 'gone': mesh file 'm.obj' (scan sheet 's.tsv') does not exist"
    )
    assert io.read_failure(tmp_path / "no.log") is None

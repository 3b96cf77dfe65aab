import json
import math

import numpy as np
import pandas as pd
import pytest
import trimesh

from i3dmm import io
from i3dmm.contract import ScanError


def test_write_json_is_strict_and_atomic(tmp_path):
    path = tmp_path / "sub" / "a.json"
    io.write_json(path, {"x": np.array([1.0, math.nan]), "n": np.int64(3)})
    assert json.loads(path.read_text()) == {"x": [1.0, None], "n": 3}
    assert [p.name for p in path.parent.iterdir()] == ["a.json"]  # no temp files left


def test_atomic_path_leaves_target_untouched_on_error(tmp_path):
    path = tmp_path / "a.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError), io.atomic_path(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert path.read_text() == "old"
    assert list(tmp_path.iterdir()) == [path]


def _sheet(tmp_path, rows):
    df = pd.DataFrame(rows, columns=list(io.SHEET_COLUMNS))
    path = tmp_path / "data" / "scans.tsv"
    path.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(path, sep="\t", index=False)
    return path


ROW = ["a", "s0", "neutral", "short", "train", "a/mesh.ply", "a/lm.json"]


def test_read_sheet_resolves_paths_relative_to_sheet(tmp_path):
    path = _sheet(tmp_path, [ROW])
    sheet = io.read_sheet(path)
    assert sheet.loc["a", "mesh"] == str(tmp_path / "data" / "a" / "mesh.ply")


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        ([ROW, ROW], "duplicate"),
        ([["a b"] + ROW[1:]], "scan ids"),
    ],
)
def test_read_sheet_rejects_bad_sheets(tmp_path, rows, message):
    with pytest.raises(ValueError, match=message):
        io.read_sheet(_sheet(tmp_path, rows))


def test_load_mesh_errors_name_the_scan(tmp_path):
    with pytest.raises(ScanError, match="scan 'x'.*does not exist"):
        io.load_mesh(tmp_path / "none.ply", scan="x")
    (tmp_path / "empty.ply").write_text("ply\nformat ascii 1.0\nend_header\n")
    with pytest.raises(ScanError, match="scan 'x'"):
        io.load_mesh(tmp_path / "empty.ply", scan="x")


def test_obj_round_trip_with_texture_and_missing_texture(tmp_path):
    mesh = trimesh.creation.box()
    uv = np.random.default_rng(0).random((len(mesh.vertices), 2))
    tex = (np.random.default_rng(1).random((8, 8, 3)) * 255).astype(np.uint8)
    from PIL import Image

    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
    io.write_mesh(tmp_path / "m.obj", mesh)
    assert (tmp_path / "m.png").exists() and (tmp_path / "m.mtl").exists()
    back = io.load_mesh(tmp_path / "m.obj")
    assert len(back.faces) == 12
    np.testing.assert_array_equal(np.asarray(back.visual.material.image)[..., :3], tex)
    (tmp_path / "m.png").unlink()
    with pytest.raises(ScanError, match="texture image"):
        io.load_mesh(tmp_path / "m.obj", scan="m")


def test_npz_round_trip(tmp_path):
    io.write_npz(tmp_path / "s.npz", a=np.arange(3, dtype=np.float32))
    assert io.read_npz(tmp_path / "s.npz")["a"].dtype == np.float32


def test_atomic_outputs_are_readable_by_others(tmp_path):
    io.write_text(tmp_path / "a.txt", "x")
    assert (tmp_path / "a.txt").stat().st_mode & 0o044 == 0o044

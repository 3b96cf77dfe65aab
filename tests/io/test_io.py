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


def _textured_sphere(tmp_path, name="m.obj"):
    """A textured OBJ (with MTL and PNG) of an icosphere; returns its path."""
    from PIL import Image

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    uv = np.random.default_rng(0).random((len(mesh.vertices), 2))
    tex = (np.random.default_rng(1).random((16, 16, 3)) * 255).astype(np.uint8)
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
    io.write_mesh(tmp_path / name, mesh)
    return tmp_path / name


@pytest.mark.parametrize(
    ("texture", "defect"),
    [
        (b"", "is empty"),
        (b"\x89PNG\r\n\x1a\n" + b"\x00" * 64, "cannot be decoded"),
        ("flat", "is one flat colour"),
    ],
)
def test_broken_texture_image_names_scan_file_and_defect(tmp_path, texture, defect):
    from PIL import Image

    obj = _textured_sphere(tmp_path)
    if texture == "flat":
        Image.new("RGB", (32, 32), (10, 20, 30)).save(tmp_path / "m.png")
    else:
        (tmp_path / "m.png").write_bytes(texture)
    with pytest.raises(ScanError, match=f"scan 'tex1': texture image '.*m.png' {defect}"):
        io.load_mesh(obj, scan="tex1")


def test_broken_embedded_glb_texture_names_scan_and_defect(tmp_path):
    import struct

    from PIL import Image

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    uv = np.random.default_rng(0).random((len(mesh.vertices), 2))
    tex = (np.random.default_rng(1).random((16, 16, 3)) * 255).astype(np.uint8)
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
    data = bytearray(mesh.export(file_type="glb"))
    (tmp_path / "good.glb").write_bytes(bytes(data))
    assert len(io.load_mesh(tmp_path / "good.glb", scan="g").faces) == len(mesh.faces)
    (json_len,) = struct.unpack_from("<I", data, 12)
    doc = json.loads(data[20 : 20 + json_len])
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    at = 20 + json_len + 8 + view.get("byteOffset", 0)
    data[at : at + view["byteLength"]] = b"\x00" * view["byteLength"]
    (tmp_path / "bad.glb").write_bytes(bytes(data))
    with pytest.raises(ScanError, match=r"scan 'g2': texture image '.*bad.glb#images\[0\]' cannot"):
        io.load_mesh(tmp_path / "bad.glb", scan="g2")


def _cut(src, dst, fraction):
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


@pytest.mark.parametrize("fraction", [0.3, 0.5, 0.65, 0.88])
def test_truncated_obj_is_refused(tmp_path, fraction):
    obj = _textured_sphere(tmp_path)
    cut = _cut(obj, tmp_path / "cut.obj", fraction)
    (tmp_path / "cut.mtl").write_text((tmp_path / "m.mtl").read_text())
    with pytest.raises(ScanError, match="scan 'trunc': mesh file '.*cut.obj'.*truncated"):
        io.load_mesh(cut, scan="trunc")


def test_truncated_obj_at_a_line_end_is_refused(tmp_path):
    """Cut exactly after a face line (no half line): the vertices left without faces show it."""
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    io.write_mesh(tmp_path / "m.ply", mesh)
    lines = trimesh.exchange.obj.export_obj(mesh).splitlines(keepends=True)
    first_face = next(i for i, line in enumerate(lines) if line.startswith("f "))
    keep = first_face + (len(lines) - first_face) // 2
    (tmp_path / "cut.obj").write_text("".join(lines[:keep]))
    with pytest.raises(ScanError, match="scan 'half': .*cut.obj.*belong to no face.*truncated"):
        io.load_mesh(tmp_path / "cut.obj", scan="half")


@pytest.mark.parametrize(
    ("text", "defect"),
    [
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 1\nf 1 2 3\nf 2 4 9\n", "line 6 refers to vertex 9 but"),
        (
            "v 0 0 0\nv 1 0 0\nv 1 1 1\nvt 0 0\nf 1/1 2/1 3/1\nf 1/1 3/1 -7/1\n",
            "vertex -7 but the file has only 3",
        ),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 1\nf 1 2 3\nf 2 4 3\nf 1 4", "middle of a line"),
        ("# Faces: 500\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 1\nf 1 2 3\nf 2 4 3\n", "declares 500"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 1\nf 1 2 3\nf 2 4\nf 2 4 3\n", "face lines"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 1 1\nf 1 2 3\nf 2 4 3\n", "NaN or infinite"),
    ],
)
def test_incomplete_obj_names_scan_and_defect(tmp_path, text, defect):
    (tmp_path / "bad.obj").write_text(text)
    with pytest.raises(ScanError, match=f"scan 'obj1': mesh file '.*bad.obj'.*({defect})"):
        io.load_mesh(tmp_path / "bad.obj", scan="obj1")


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
def test_truncated_ply_names_the_declared_counts(tmp_path, encoding):
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    (tmp_path / "m.ply").write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding=encoding))
    assert len(io.load_mesh(tmp_path / "m.ply").faces) == len(mesh.faces)
    cut = _cut(tmp_path / "m.ply", tmp_path / "cut.ply", 0.65)
    with pytest.raises(ScanError, match="scan 'p1': mesh file .*declares 642 vertices and 1280"):
        io.load_mesh(cut, scan="p1")


def test_ply_faces_beyond_the_vertices_and_nan_vertices(tmp_path):
    head = (
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
    )
    (tmp_path / "oor.ply").write_text(head + "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 7\n")
    with pytest.raises(ScanError, match="scan 'p2': .*refer to vertex 7 but the file has only 3"):
        io.load_mesh(tmp_path / "oor.ply", scan="p2")
    (tmp_path / "nan.ply").write_text(head + "0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n3 0 2 1\n")
    with pytest.raises(ScanError, match="scan 'p3': .*1 of 3 vertices have NaN or infinite"):
        io.load_mesh(tmp_path / "nan.ply", scan="p3")


def test_stale_temporary_of_a_killed_write_is_removed_by_the_next_write(tmp_path):
    stale = tmp_path / ".a.json.k1ll3d_x.json"  # an mkstemp name left by a killed job
    stale.write_bytes(b"")
    other = tmp_path / ".b.json.k1ll3d_x.json"  # another output's temporary: kept
    other.write_bytes(b"")
    io.write_json(tmp_path / "a.json", {"x": 1})
    assert sorted(p.name for p in tmp_path.iterdir()) == [other.name, "a.json"]


def test_sheet_value_errors_name_the_scan_id(tmp_path):
    rows = [ROW, ["b_scan", "s0", "neutral", "mohawk", "train", "b/mesh.ply", "b/lm.json"]]
    with pytest.raises(ValueError, match="scan 'b_scan': hairstyle 'mohawk'"):
        io.read_sheet(_sheet(tmp_path, rows))


def test_read_sheet_reports_missing_files_per_scan(tmp_path):
    path = _sheet(tmp_path, [ROW, ["b", "s0", "neutral", "short", "test", "b/m.ply", "b/l.json"]])
    for name in ("a/mesh.ply", "a/lm.json", "b/l.json"):
        (tmp_path / "data" / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "data" / name).write_text("x")
    sheet = io.read_sheet(path)
    assert sheet.loc["a", "missing"] == ""
    assert sheet.loc["b", "missing"].startswith("mesh file '")
    assert "b/m.ply" in sheet.loc["b", "missing"] and "does not exist" in sheet.loc["b", "missing"]


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 not a zip"], ids=["empty", "corrupt"])
def test_load_errors_name_the_file(tmp_path, content):
    from i3dmm.model.checkpoint import load_checkpoint

    for name in ("model.pt", "latents.pt"):
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ValueError, match=f"{name}.*cannot be read"):
            io.load_torch(tmp_path / name)
    with pytest.raises(ValueError, match="model.pt.*cannot be read"):
        load_checkpoint(tmp_path / "model.pt")
    (tmp_path / "s.npz").write_bytes(content)
    with pytest.raises(ValueError, match=r"s\.npz.*cannot be read"):
        io.read_npz(tmp_path / "s.npz")
    (tmp_path / "r.json").write_bytes(content + b"{")
    with pytest.raises(ValueError, match=r"r\.json.*not valid JSON"):
        io.read_json(tmp_path / "r.json")

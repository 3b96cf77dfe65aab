"""Textured meshes read as their formats define them: unreferenced vertices keep the UVs,
per-corner texture coordinates at seams, 16-bit and greyscale images, and a declared texture
that gives no colours refused."""

import numpy as np
import pytest
from PIL import Image

from i3dmm import io
from i3dmm.contract import ScanError
from i3dmm.geometry.colors import face_tex_coords, texture_image, vertex_colors

#: A unit quad in two triangles; its texture is 2 x 2 texels (red, green / blue, white).
QUAD_V = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
TEXELS = np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], np.uint8)


def write_obj(root, body: str, image: np.ndarray | None = TEXELS):
    """An OBJ ``body`` with a material whose map_Kd is ``image`` (PNG: uint16 greys are
    written as a 16-bit greyscale PNG)."""
    if image is not None:
        Image.fromarray(image).save(root / "tex.png")
        (root / "m.mtl").write_text("newmtl m\nmap_Kd tex.png\n")
        body = "mtllib m.mtl\nusemtl m\n" + body
    (root / "m.obj").write_text(body)
    return root / "m.obj"


def test_an_unreferenced_vertex_keeps_the_texture(tmp_path):
    # vertex 3 (1-based) is used by no face: trimesh's order-keeping reading drops every UV
    body = (
        "v 0 0 0\nv 1 0 0\nv 9 9 9\nv 1 1 0\nv 0 1 0\n"
        "vt 0.25 0.75\nvt 0.75 0.75\nvt 0.75 0.25\nvt 0.25 0.25\n"
        "f 1/1 2/2 4/3\nf 1/1 4/3 5/4\n"
    )
    mesh = io.load_mesh(write_obj(tmp_path, body), scan="s")
    assert texture_image(mesh) is not None
    colours = vertex_colors(mesh)
    by_position = {
        tuple(p): tuple(c) for p, c in zip(mesh.vertices.tolist(), colours.tolist(), strict=True)
    }
    assert by_position[(0.0, 0.0, 0.0)] == (255, 0, 0)  # texel at u 0.25, v 0.75: top left
    assert by_position[(1.0, 1.0, 0.0)] == (255, 255, 255)


def test_seams_keep_one_texture_coordinate_per_face_corner(tmp_path):
    # the shared edge (vertices 1 and 3) has other UVs in each triangle: a seam
    body = (
        QUAD_V + "vt 0.25 0.75\nvt 0.75 0.75\nvt 0.75 0.25\nvt 0.0 0.0\nvt 0.1 0.0\nvt 0.2 0.1\n"
        "f 1/1 2/2 3/3\nf 1/4 3/5 4/6\n"
    )
    mesh = io.load_mesh(write_obj(tmp_path, body), scan="s")
    corners = face_tex_coords(mesh)
    by_face = {
        tuple(np.round(mesh.vertices[f].sum(axis=0), 6)): c
        for f, c in zip(mesh.faces, corners, strict=True)
    }
    np.testing.assert_allclose(by_face[(2.0, 1.0, 0.0)], [[0.25, 0.75], [0.75, 0.75], [0.75, 0.25]])
    np.testing.assert_allclose(by_face[(1.0, 2.0, 0.0)], [[0.0, 0.0], [0.1, 0.0], [0.2, 0.1]])


@pytest.mark.parametrize("mode", ["I;16", "L"])
def test_16_bit_and_greyscale_textures_decode_to_their_grey(tmp_path, mode):
    levels = np.array([[10, 60], [120, 240]])  # 8-bit greys
    image = (levels * 257).astype(np.uint16) if mode == "I;16" else levels.astype(np.uint8)
    body = QUAD_V + "vt 0.25 0.75\nvt 0.75 0.75\nvt 0.75 0.25\nvt 0.25 0.25\n"
    body += "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"
    mesh = io.load_mesh(write_obj(tmp_path, body, image), scan="s")
    np.testing.assert_array_equal(texture_image(mesh)[..., 0], levels)
    np.testing.assert_array_equal(vertex_colors(mesh)[:, 0], [10, 60, 240, 120])
    np.testing.assert_array_equal(io.read_image(tmp_path / "tex.png")[..., 1], levels)


def test_a_declared_texture_without_texture_coordinates_is_refused(tmp_path):
    path = write_obj(tmp_path, QUAD_V + "f 1 2 3\nf 1 3 4\n")
    with pytest.raises(ScanError, match=r"scan 's'.*declares the texture .*tex\.png.*no texture"):
        io.load_mesh(path, scan="s")


def test_a_truncated_textured_obj_with_seams_is_still_refused(tmp_path):
    # 40 vertices, every face with its own UVs (all seams), faces for 8 of them only
    v = "".join(f"v {i} {i % 3} {i % 5}\n" for i in range(40))
    vt = "".join(f"vt {k / 30:.3f} {k / 31:.3f}\n" for k in range(30))
    f = "".join(
        f"f {a}/{3 * k + 1} {a + 1}/{3 * k + 2} {a + 2}/{3 * k + 3}\n"
        for k, a in enumerate([1, 3, 5, 6, 2, 4])
    )
    path = write_obj(tmp_path, v + vt + f)
    with pytest.raises(ScanError, match="belong to no face"):
        io.load_mesh(path, scan="s")


def test_a_texture_file_keeps_its_image_exactly_and_compressed(tmp_path):
    yy, xx = np.mgrid[0:512, 0:512]
    image = np.stack([xx // 2, yy // 2, (xx + yy) // 4], axis=2).astype(np.uint8)
    face_uv = np.random.default_rng(0).random((100, 3, 2)).astype(np.float32)
    io.write_texture(tmp_path / "t.npz", face_uv, image, 100)
    tex = io.read_texture(tmp_path / "t.npz")
    assert np.array_equal(tex["image"], image) and np.array_equal(tex["face_uv"], face_uv)
    # PNG inside: an 8k RGB texture stored raw was 0.2 GB per file, twice per scan
    assert (tmp_path / "t.npz").stat().st_size < 0.2 * image.nbytes
    # the closing step copies the encoded image without decoding it
    io.write_texture(
        tmp_path / "u.npz", face_uv[:7], io.read_texture(tmp_path / "t.npz", False)["image"], 7
    )
    assert np.array_equal(io.read_texture(tmp_path / "u.npz")["image"], image)


def test_a_texture_file_without_texture_and_a_foreign_npz(tmp_path):
    io.write_texture(tmp_path / "t.npz", None, None, 5)
    tex = io.read_texture(tmp_path / "t.npz")
    assert tex["image"].shape == (0, 0, 3) and np.isnan(tex["face_uv"]).all()
    assert tex["face_uv"].shape == (5, 3, 2)
    io.write_npz(tmp_path / "other.npz", points=np.zeros(3))
    with pytest.raises(ValueError, match="other.npz.*not a texture file"):
        io.read_texture(tmp_path / "other.npz")


def test_a_texture_file_with_the_raw_image_of_earlier_versions_still_reads(tmp_path):
    image = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)
    io.write_npz(tmp_path / "old.npz", face_uv=np.zeros((2, 3, 2), np.float32), image=image)
    assert np.array_equal(io.read_texture(tmp_path / "old.npz")["image"], image)
    io.write_texture(
        tmp_path / "new.npz",
        np.zeros((2, 3, 2)),
        io.read_texture(tmp_path / "old.npz", False)["image"],
        2,
    )
    assert np.array_equal(io.read_texture(tmp_path / "new.npz")["image"], image)


def _coloured_head(tmp_path, name="h.ply"):
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=2)
    rgb = (np.random.default_rng(0).random((len(mesh.vertices), 3)) * 255).astype(np.uint8)
    mesh.visual.vertex_colors = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], 1)
    io.write_mesh(tmp_path / name, mesh)
    return tmp_path / name


def test_mesh_arrays_of_the_pipelines_ply_equal_the_trimesh_reading(tmp_path):
    path = _coloured_head(tmp_path)
    fast, mesh = io.read_mesh_arrays(path, "s"), io.load_mesh(path, "s")
    np.testing.assert_array_equal(fast.vertices, mesh.vertices)
    np.testing.assert_array_equal(fast.faces, mesh.faces)
    np.testing.assert_array_equal(fast.colors, vertex_colors(mesh))
    assert fast.vertices.dtype == np.float64 and fast.faces.dtype == np.int64


def test_mesh_arrays_refuse_a_cut_ply_and_read_other_files_through_trimesh(tmp_path):
    path = _coloured_head(tmp_path)
    data = path.read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[: len(data) - 100])
    with pytest.raises(ScanError, match="cut.ply.*truncated"):
        io.read_mesh_arrays(tmp_path / "cut.ply", "s")
    bad = bytearray(data)  # the last face's first corner beyond the vertices
    bad[-12:-8] = np.int32(10**6).tobytes()
    (tmp_path / "bad.ply").write_bytes(bytes(bad))
    with pytest.raises(ScanError, match="faces refer to vertex 1000000"):
        io.read_mesh_arrays(tmp_path / "bad.ply", "s")
    body = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n"  # a quad, no colours
    (tmp_path / "q.obj").write_text(body)
    quad = io.read_mesh_arrays(tmp_path / "q.obj", "s")
    assert quad.faces.shape == (2, 3) and quad.colors is None

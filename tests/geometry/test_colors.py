"""Colour look-ups from textures: exact texels at known UVs, per-corner texture coordinates
carried from a raw scan to the closed head, and sharp texture detail in the training samples."""

import json

import numpy as np
import trimesh
from PIL import Image

from i3dmm import io
from i3dmm.geometry.colors import bilinear_sample, surface_colors, transfer_face_tex_coords
from i3dmm.geometry.surface import query_surface
from i3dmm.preprocess.landmarks import LandmarkConfig
from i3dmm.preprocess.steps import PreprocessConfig, run_close, run_crop, run_lift
from i3dmm.sampling import KIND_UNIFORM, SamplingConfig, run_sample
from tests.support.shapes import HEAD_FACE, head_mesh

QUAD = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
QUAD_FACES = np.array([[0, 1, 2], [0, 2, 3]])


def test_textured_quad_gives_the_exact_texels_at_their_centres():
    rng = np.random.default_rng(0)
    tex = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    h, w = tex.shape[:2]
    # texel (row i, column j) has its centre at u = (j + 0.5) / W, v = 1 - (i + 0.5) / H
    i, j = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    st = np.stack([(j.ravel() + 0.5) / w, 1.0 - (i.ravel() + 0.5) / h], axis=1)
    points = np.concatenate([st, np.zeros((len(st), 1))], axis=1)  # the quad's UV = its x, y
    q = query_surface(QUAD, QUAD_FACES, points, sign_rays=1)
    expected = tex[i.ravel(), j.ravel()] / 255.0
    per_vertex = surface_colors(QUAD_FACES, q.face_ids, q.uv, tex_coords=QUAD[:, :2], texture=tex)
    per_corner = surface_colors(
        QUAD_FACES, q.face_ids, q.uv, face_tex_coords=QUAD[QUAD_FACES][..., :2], texture=tex
    )
    np.testing.assert_allclose(per_vertex, expected, atol=1e-6)
    np.testing.assert_allclose(per_corner, expected, atol=1e-6)


def test_texture_coordinates_outside_the_unit_square_wrap():
    rng = np.random.default_rng(3)
    tex = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    uv = rng.random((50, 2))
    inside = bilinear_sample(tex, uv)
    for shift in ([1.0, 0.0], [-2.0, 3.0], [0.0, -1.0]):
        np.testing.assert_allclose(bilinear_sample(tex, uv + shift), inside, atol=1e-5)
    # the texel centres of the first and last columns, one period away
    u = np.array([[0.5 / 7 + 1.0, 0.5], [-0.5 / 7, 0.5]])
    np.testing.assert_allclose(bilinear_sample(tex, u), tex[[2, 2], [0, 6]] / 255.0, atol=1e-6)


def test_faces_without_texture_take_the_vertex_colours():
    ftc = QUAD[QUAD_FACES][..., :2].copy()
    ftc[1] = np.nan  # the second triangle is a patch
    colours = np.full((4, 3), 51, np.uint8)
    tex = np.full((2, 2, 3), 255, np.uint8)
    uv = np.full((2, 2), 0.25)
    rgb = surface_colors(
        QUAD_FACES, np.array([0, 1]), uv, colours, face_tex_coords=ftc, texture=tex
    )
    np.testing.assert_allclose(rgb, [[1.0] * 3, [0.2] * 3], atol=1e-6)


def test_transfer_keeps_coordinates_of_faces_on_the_source_and_none_elsewhere():
    src_tex = QUAD[QUAD_FACES][..., :2]
    # the same quad renumbered and rewound, plus a face off the surface
    v = np.concatenate([QUAD[::-1], [[0.5, 0.5, 1.0]]])
    f = np.array([[3, 1, 2], [3, 0, 1], [0, 1, 4]])
    out = transfer_face_tex_coords(QUAD, QUAD_FACES, src_tex, v, f, tol=1e-6)
    np.testing.assert_allclose(out[:2], v[f[:2]][..., :2], atol=1e-6)
    assert np.isnan(out[2]).all()


def checker_uv(points):
    """Front projection of the checkerboard: (N, 3) mm -> (N, 2) texture coordinates."""
    return np.stack([(points[:, 0] + 100.0) / 200.0, (points[:, 1] + 330.0) / 435.0], axis=1)


def checker_scan(root, squares=32, size=256):
    """The analytic head of tests.support.shapes with a black-and-white checkerboard texture
    mapped by a front projection (u from x, v from y): squares of about 6 x 14 mm, the size
    of the mesh's triangles, so that colours at the vertices blur them."""
    v, f = head_mesh()
    uv = checker_uv(v)
    k = np.arange(size) // (size // squares)
    board = ((k[:, None] + k[None, :]) % 2 * 255).astype(np.uint8)
    image = Image.fromarray(np.stack([board] * 3, axis=2))
    mesh = trimesh.Trimesh(v, f, visual=trimesh.visual.TextureVisuals(uv=uv, image=image))
    io.write_mesh(root / "mesh.obj", mesh)
    doc = {"units": "mm", "face_3d": HEAD_FACE.tolist(), "ears_3d": {"left": None, "right": None}}
    (root / "landmarks.json").write_text(json.dumps(doc))


def lifted_checker_scan(root):
    """:func:`checker_scan` with its lifted landmarks (``root/lm.json``)."""
    checker_scan(root)
    run_lift(
        scan="c",
        mesh_path=root / "mesh.obj",
        landmarks_path=root / "landmarks.json",
        cfg=LandmarkConfig(),
        out=root / "lm.json",
    )


def crop_checker_scan(root):
    """The lifted checker scan cropped: ``root/crop.ply`` and ``root/crop_texture.npz``."""
    run_crop(
        scan="c",
        mesh_path=root / "mesh.obj",
        lifted_path=root / "lm.json",
        cfg=PreprocessConfig().crop,
        out=root / "crop.ply",
        out_texture=root / "crop_texture.npz",
    )


def test_textured_scan_samples_keep_the_texture_detail(tmp_path):
    lifted_checker_scan(tmp_path)
    crop_checker_scan(tmp_path)
    cfg = PreprocessConfig()
    M = np.eye(4)
    M[:3, 3] = [0.0, -20.0, 0.0]
    io.write_json(tmp_path / "align.json", {"scan": "c", "matrix": M, "mm_per_unit": 250.0})
    out = {k: tmp_path / f"{k}.{e}" for k, e in (("head", "ply"), ("tf", "json"), ("lm16", "json"))}
    run_close(
        scan="c",
        cropped_path=tmp_path / "crop.ply",
        lifted_path=tmp_path / "lm.json",
        align_path=tmp_path / "align.json",
        cfg=cfg.close,
        out_head=out["head"],
        out_transform=out["tf"],
        out_landmarks=out["lm16"],
        cropped_texture=tmp_path / "crop_texture.npz",
        out_texture=tmp_path / "texture.npz",
    )
    tex = io.read_texture(tmp_path / "texture.npz")
    head = io.load_mesh(out["head"])
    textured = np.isfinite(tex["face_uv"]).all(axis=(1, 2))
    assert tex["face_uv"].shape == (len(head.faces), 3, 2) and tex["image"].shape == (256, 256, 3)
    assert 0.9 < textured.mean() < 1.0  # every face of the scan; not the neck wall and patch
    # surface samples without noise: their colour is the texture at their own point
    scfg = SamplingConfig(num_samples=20000, noise_std=0.0, noise_std_wide=0.0)
    err = {}
    for name, path in (("texture", tmp_path / "texture.npz"), ("vertices", None)):
        run_sample(
            "c",
            out["head"],
            out["lm16"],
            out["tf"],
            scfg,
            tmp_path / f"s_{name}.npz",
            texture_path=path,
        )
        s = io.read_npz(tmp_path / f"s_{name}.npz")
        keep = s["kind"] == KIND_UNIFORM
        raw = s["points"][keep] * 250.0 + [0.0, 20.0, 0.0]
        # not on the neck wall and patch (their colour is the boundary's)
        on_scan = textured[query_surface(head.vertices, head.faces, s["points"][keep]).face_ids]
        truth = bilinear_sample(tex["image"], checker_uv(raw[on_scan]))
        err[name] = np.abs(s["rgb"][keep][on_scan] - truth).max(axis=1)
    print(
        "colour error: median / 95% / mean",
        {k: np.round([np.median(e), np.quantile(e, 0.95), e.mean()], 4) for k, e in err.items()},
    )
    assert np.quantile(err["texture"], 0.99) < 0.01  # exact up to float32 closest points
    assert err["vertices"].mean() > 0.1  # what baking the texture into the vertices loses (0.18)


def test_bilinear_sample_never_copies_the_whole_texture_as_float():
    """An 8k RGB texture is 0.2 GB as uint8 and 0.8 GB as float32: only the looked-up texels
    may become float (a crop of a scan with an 8k texture took 2 GB)."""
    import tracemalloc

    image = np.random.default_rng(0).integers(0, 256, (2048, 2048, 3), dtype=np.uint8)
    uv = np.random.default_rng(1).uniform(0, 1, (1000, 2))
    tracemalloc.start()
    out = bilinear_sample(image, uv)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert out.shape == (1000, 3) and peak < 0.1 * image.nbytes
    # the same values as the texels' own bilinear mix
    x, y = uv[0, 0] * 2048 - 0.5, (1 - uv[0, 1]) * 2048 - 0.5
    i, j, fx, fy = int(np.floor(y)), int(np.floor(x)), x - np.floor(x), y - np.floor(y)
    c = image[i : i + 2, j : j + 2].astype(np.float64) / 255
    want = (c[0, 0] * (1 - fx) + c[0, 1] * fx) * (1 - fy) + (c[1, 0] * (1 - fx) + c[1, 1] * fx) * fy
    np.testing.assert_allclose(out[0], want, atol=1e-5)


def test_cropping_decodes_the_texture_once(tmp_path, monkeypatch):
    """The decoded texture is held once per crop (an 8k RGB one is 0.2 GB as an array)."""
    import i3dmm.geometry.colors as colors

    lifted_checker_scan(tmp_path)
    decodes = []
    decode = colors.rgb8_image
    monkeypatch.setattr(colors, "rgb8_image", lambda im: decodes.append(im.size) or decode(im))
    crop_checker_scan(tmp_path)
    assert decodes == [(256, 256)]
    assert io.read_texture(tmp_path / "crop_texture.npz")["image"].shape == (256, 256, 3)

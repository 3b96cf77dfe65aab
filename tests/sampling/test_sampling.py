"""Tests of i3dmm.geometry.surface and i3dmm.sampling on analytic shapes with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from i3dmm.config import from_mapping
from i3dmm.contract import ScanError
from i3dmm.geometry import colors, surface
from i3dmm.sampling import (
    KIND_CUBE,
    KIND_LANDMARK,
    KIND_UNIFORM,
    SamplingConfig,
    generate_samples,
    landmark_centres,
    sample_counts,
    sample_in_spheres,
    sample_scan,
    scan_seed,
)
from i3dmm.sampling import scan as scan_mod


def box_sdf(p: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Exact SDF of an axis-aligned box centred at 0."""
    q = np.abs(p) - half
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=5)  # unit radius, 20480 faces


@pytest.fixture(scope="module")
def box():
    # subdivided so that its triangles are not huge (ray-parity edge hits are still exercised)
    return trimesh.creation.box(extents=(1.6, 1.0, 0.6)).subdivide().subdivide()


#: Frame scale of the analytic shapes: the default landmark radius (40.5 mm) is 0.15 units.
MPU = 270.0


def face_landmarks_on_sphere(mesh) -> np.ndarray:
    """16 landmarks on the +z side of the unit sphere; ears missing (NaN)."""
    lm = np.full((16, 3), np.nan)
    xy = [(-0.5, 0.3), (-0.2, 0.3), (0.2, 0.3), (0.5, 0.3), (0, 0), (-0.3, -0.4), (0.3, -0.4)]
    xy += [(0, -0.8)]
    for i, (x, y) in enumerate(xy):
        lm[i] = [x, y, np.sqrt(1 - x * x - y * y)]
    return lm


# ---------------------------------------------------------------- surface queries


def test_sphere_sdf_exact_and_signs(sphere):
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1.5, 1.5, (20000, 3))
    q = surface.query_surface(sphere.vertices, sphere.faces, pts)
    true = np.linalg.norm(pts, axis=1) - 1.0
    diag = np.linalg.norm(sphere.extents)
    assert np.abs(q.sdf - true).max() < 1e-3 * diag
    # the polyhedron lies inside the sphere within its sagitta (< 1e-3): signs are exact
    # wherever the analytic sphere and the mesh agree on the side
    clear = np.abs(true) > 1e-3
    assert np.all(np.sign(q.sdf[clear]) == np.sign(true[clear]))


def test_box_sdf_exact_and_signs(box):
    rng = np.random.default_rng(1)
    half = np.array([0.8, 0.5, 0.3])
    pts = np.concatenate([rng.uniform(-1.2, 1.2, (15000, 3)), rng.uniform(-1, 1, (5000, 3)) * half])
    q = surface.query_surface(box.vertices, box.faces, pts)
    true = box_sdf(pts, half)
    diag = np.linalg.norm(2 * half)
    assert np.abs(q.sdf - true).max() < 1e-3 * diag
    assert np.all((q.sdf < 0) == (true < 0))
    # closest points of outside points are the clamped coordinates
    out = true > 0.01
    # (open3d works in float32: closest points are good to ~2e-4, distances much better)
    np.testing.assert_allclose(q.closest[out], np.clip(pts[out], -half, half), atol=1e-3)


def test_query_matches_open3d_signed_distance(sphere):
    import open3d as o3d

    rng = np.random.default_rng(2)
    pts = rng.normal(size=(5000, 3)).astype(np.float32)
    ours = surface.query_surface(sphere.vertices, sphere.faces, pts, sign_rays=1).sdf
    scene = surface._scene(sphere.vertices, sphere.faces)
    ref = scene.compute_signed_distance(o3d.core.Tensor(pts)).numpy()
    np.testing.assert_allclose(ours, ref, atol=1e-6)


def test_query_barycentric_convention():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    f = np.array([[0, 1, 2]])
    q = surface.query_surface(v, f, np.array([[0.2, 0.3, 0.5]]), sign_rays=1)
    np.testing.assert_allclose(q.uv, [[0.2, 0.3]], atol=1e-6)
    np.testing.assert_allclose(surface.barycentric_points(v, f, q.face_ids, q.uv), q.closest)


def test_morton_order_is_a_permutation():
    pts = np.random.default_rng(3).random((1000, 3))
    order = surface.morton_order(pts)
    assert sorted(order.tolist()) == list(range(1000))
    # neighbours in the order are close in space (much closer than random pairs)
    step = np.linalg.norm(np.diff(pts[order], axis=0), axis=1).mean()
    assert step < 0.3 * np.linalg.norm(np.diff(pts, axis=0), axis=1).mean()


def test_sample_on_faces_uniform_by_area():
    # two triangles, one of 3x the area of the other
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [3, 0, 1], [0, 1, 1.0]])
    f = np.array([[0, 1, 2], [3, 4, 5]])
    rng = np.random.default_rng(4)
    pts, ids, uv = surface.sample_on_faces(v, f, 40000, rng)
    assert abs(np.mean(ids == 1) - 0.75) < 0.01
    assert np.all(uv >= 0) and np.all(uv.sum(axis=1) <= 1)
    # uniform on the unit right triangle: mean x = mean y = 1/3
    first = pts[ids == 0]
    np.testing.assert_allclose(first[:, :2].mean(axis=0), [1 / 3, 1 / 3], atol=0.01)


def test_bilinear_sample_linear_texture_is_exact():
    h, w = 8, 16
    ys, xs = np.mgrid[0:h, 0:w]
    img = np.stack([xs / (w - 1), ys / (h - 1), np.full_like(xs, 0.5, dtype=float)], -1)
    u = np.array([0.5 / w, 0.3, 0.77])
    v = np.array([0.4, 1 - 0.5 / h, 0.2])
    rgb = colors.bilinear_sample(img, np.stack([u, v], 1))
    # pixel centres at (i + 0.5) / w, v counted from the bottom row
    np.testing.assert_allclose(rgb[:, 0], (u * w - 0.5) / (w - 1), atol=1e-6)
    np.testing.assert_allclose(rgb[:, 1], ((1 - v) * h - 0.5) / (h - 1), atol=1e-6)
    np.testing.assert_allclose(rgb[:, 2], 0.5, atol=1e-6)


def test_two_coloured_sphere_gives_each_side_its_colour(sphere):
    colours = np.where(sphere.vertices[:, 2:3] > 0, [255, 0, 0], [0, 0, 255]).astype(np.uint8)
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(5000, 3))
    pts *= rng.uniform(0.3, 1.5, (5000, 1)) / np.linalg.norm(pts, axis=1, keepdims=True)
    q = surface.query_surface(sphere.vertices, sphere.faces, pts)
    rgb = colors.surface_colors(sphere.faces, q.face_ids, q.uv, vertex_colors=colours)
    top = q.closest[:, 2] > 0.1
    bottom = q.closest[:, 2] < -0.1
    np.testing.assert_allclose(rgb[top], np.tile([1, 0, 0], (top.sum(), 1)), atol=1e-6)
    np.testing.assert_allclose(rgb[bottom], np.tile([0, 0, 1], (bottom.sum(), 1)), atol=1e-6)


def test_vertex_colours_linear_in_position_are_exact(box):
    # a colour linear in position is reproduced exactly by barycentric interpolation
    cols = (box.vertices + [0.8, 0.5, 0.3]) / [1.6, 1.0, 0.6]
    rng = np.random.default_rng(6)
    pts = rng.uniform(-1.2, 1.2, (3000, 3))
    q = surface.query_surface(box.vertices, box.faces, pts)
    rgb = colors.surface_colors(box.faces, q.face_ids, q.uv, vertex_colors=cols)
    np.testing.assert_allclose(rgb, (q.closest + [0.8, 0.5, 0.3]) / [1.6, 1.0, 0.6], atol=1e-5)


def test_texture_colours_via_uv():
    # a quad split in two triangles, u = x, v = y; left half of the texture red, right blue
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    tex = np.zeros((4, 4, 3), np.uint8)
    tex[:, :2] = [255, 0, 0]
    tex[:, 2:] = [0, 0, 255]
    pts = np.array([[0.1, 0.5, 0.2], [0.9, 0.3, -0.1], [0.2, 0.9, 1.0]])
    q = surface.query_surface(v, f, pts, sign_rays=1)
    rgb = colors.surface_colors(f, q.face_ids, q.uv, tex_coords=v[:, :2], texture=tex)
    np.testing.assert_allclose(rgb, [[1, 0, 0], [0, 0, 1], [1, 0, 0]], atol=1e-6)


def test_surface_bad_arguments():
    v = np.zeros((3, 3))
    with pytest.raises(ValueError, match="faces"):
        surface.query_surface(v, np.array([[0, 1, 3]]), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="points"):
        surface.query_surface(v, np.array([[0, 1, 2]]), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="sign_rays"):
        surface.query_surface(v, np.array([[0, 1, 2]]), np.zeros((1, 3)), sign_rays=2)
    with pytest.raises(ValueError, match="vertex_colors"):
        colors.surface_colors(np.array([[0, 1, 2]]), np.zeros(1, int), np.zeros((1, 2)))


# ---------------------------------------------------------------- sampling


def test_landmark_centres():
    lm = np.arange(48, dtype=float).reshape(16, 3)
    c = landmark_centres(lm)
    np.testing.assert_allclose(c[0], (lm[0] + lm[1]) / 2)
    np.testing.assert_allclose(c[1], (lm[2] + lm[3]) / 2)
    np.testing.assert_allclose(c[2], lm[4])
    np.testing.assert_allclose(c[3], (lm[5] + lm[6]) / 2)
    lm[12:] = np.nan  # right ear covered
    c = landmark_centres(lm, ears=True)
    assert len(c) == 5
    np.testing.assert_allclose(c[4], lm[8:12].mean(axis=0))
    with pytest.raises(ValueError, match="landmarks"):
        landmark_centres(np.zeros((8, 3)))


def test_sample_in_spheres_stays_inside_and_on_surface(sphere):
    centres = np.array([[0, 0, 1.0], [1.0, 0, 0]])
    pts = sample_in_spheres(
        sphere.vertices, sphere.faces, centres, 0.3, 5000, np.random.default_rng(7)
    )
    d = np.linalg.norm(pts[:, None] - centres[None], axis=2).min(axis=1)
    assert pts.shape == (5000, 3) and d.max() <= 0.3 + 1e-12
    assert np.abs(np.linalg.norm(pts, axis=1) - 1).max() < 2e-3
    # two equal disjoint caps: half the points each
    assert abs(np.mean(pts[:, 2] > 0.5) - 0.5) < 0.03
    with pytest.raises(ValueError, match="no surface"):
        sample_in_spheres(
            sphere.vertices,
            sphere.faces,
            np.array([[5.0, 0, 0]]),
            0.1,
            10,
            np.random.default_rng(0),
        )


@pytest.mark.parametrize("ratio", [3.0, 1.0, 0.0])
def test_kind_shares_match_config(sphere, ratio):
    cfg = SamplingConfig(num_samples=20000, landmark_ratio=ratio)
    out = sample_scan(sphere, face_landmarks_on_sphere(sphere), cfg, "s", MPU)
    kind = out["kind"]
    surf = kind != KIND_CUBE
    share = np.mean(kind[surf] == KIND_LANDMARK)
    assert abs(share - ratio / (1 + ratio)) < 0.02
    assert abs(np.mean(kind == KIND_CUBE) - cfg.cube_fraction) < 0.02
    assert sample_counts(cfg)[KIND_UNIFORM] == np.sum(kind == KIND_UNIFORM)


def test_samples_contract_and_values(sphere):
    colours = np.where(sphere.vertices[:, 2:3] > 0, [255, 0, 0], [0, 0, 255]).astype(np.uint8)
    mesh = trimesh.Trimesh(sphere.vertices, sphere.faces, vertex_colors=colours, process=False)
    lm = face_landmarks_on_sphere(sphere)
    cfg = SamplingConfig(num_samples=30000)
    out = sample_scan(mesh, lm, cfg, "scan-a", MPU)
    assert set(out) == {"points", "sdf", "rgb", "landmarks", "kind", "mm_per_unit"}
    assert out["mm_per_unit"] == MPU
    n = cfg.num_samples
    assert out["points"].shape == (n, 3) and out["points"].dtype == np.float32
    assert out["sdf"].shape == (n,) and out["sdf"].dtype == np.float32
    assert out["rgb"].shape == (n, 3) and out["rgb"].dtype == np.float32
    assert out["kind"].shape == (n,) and out["kind"].dtype == np.uint8
    assert out["landmarks"].shape == (16, 3) and np.isnan(out["landmarks"][8:]).all()
    r = np.linalg.norm(out["points"], axis=1)
    true = r - 1
    assert np.abs(out["sdf"] - true).max() < 1e-3 * np.linalg.norm(mesh.extents)
    assert np.all(np.sign(out["sdf"][np.abs(true) > 1e-3]) == np.sign(true[np.abs(true) > 1e-3]))
    assert out["rgb"].min() >= 0 and out["rgb"].max() <= 1
    # landmark samples lie near the landmark spheres (radius + a few noise sigmas)
    centres = landmark_centres(lm)
    lmk = out["points"][out["kind"] == KIND_LANDMARK]
    d = np.linalg.norm(lmk[:, None] - centres[None], axis=2).min(axis=1)
    diag = np.linalg.norm(mesh.extents)
    assert np.quantile(d, 0.99) < cfg.landmark_radius_mm / MPU + 4 * cfg.noise_std_wide * diag
    # the face (+z) landmarks are on the red side
    assert np.mean(np.all(out["rgb"][out["kind"] == KIND_LANDMARK] == [1, 0, 0], axis=1)) > 0.9
    # the narrow noise level is the paper's 0.005 x diagonal
    surf = out["kind"] != KIND_CUBE
    narrow = np.abs(out["sdf"][surf]) < 3 * cfg.noise_std * diag
    assert narrow.mean() > 0.45  # about half the surface samples (the narrow share) + wide tails


def test_uniform_kind_has_no_landmark_bias(sphere):
    cfg = SamplingConfig(num_samples=20000, landmark_ratio=0.0, cube_fraction=0.0)
    out = sample_scan(sphere, face_landmarks_on_sphere(sphere), cfg, "s", MPU)
    assert np.all(out["kind"] == KIND_UNIFORM)
    # uniform on the sphere: mean position near 0
    assert np.abs(out["points"].mean(axis=0)).max() < 0.03


def test_deterministic_per_seed_and_scan(sphere):
    lm = face_landmarks_on_sphere(sphere)
    cfg = SamplingConfig(num_samples=5000)
    a = sample_scan(sphere, lm, cfg, "scan-a", MPU)
    b = sample_scan(sphere, lm, cfg, "scan-a", MPU)
    c = sample_scan(sphere, lm, cfg, "scan-b", MPU)
    d = sample_scan(sphere, lm, SamplingConfig(num_samples=5000, seed=1), "scan-a", MPU)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["points"], c["points"])
    assert not np.array_equal(a["points"], d["points"])


def test_scan_seed_is_stable():
    # fixed value: blake2b of the id, not Python's salted hash()
    s = scan_seed(0, "abc")
    assert s.entropy == scan_seed(0, "abc").entropy
    assert np.random.default_rng(s).integers(1 << 30) == np.random.default_rng(
        scan_seed(0, "abc")
    ).integers(1 << 30)
    assert scan_seed(0, "abc").entropy != scan_seed(0, "abd").entropy


def test_open_mesh_and_bad_landmarks_raise_scan_error(sphere):
    lm = face_landmarks_on_sphere(sphere)
    open_mesh = trimesh.Trimesh(sphere.vertices, sphere.faces[:-10], process=False)
    with pytest.raises(ScanError, match="watertight"):
        sample_scan(open_mesh, lm, SamplingConfig(num_samples=100), "s", MPU)
    with pytest.raises(ScanError, match="shape"):
        sample_scan(sphere, lm[:8], SamplingConfig(num_samples=100), "s", MPU)
    far = np.full((16, 3), np.nan)
    far[:8] = 10.0
    with pytest.raises(ScanError, match="no surface"):
        sample_scan(sphere, far, SamplingConfig(num_samples=100), "s", MPU)


def test_config_validation():
    assert from_mapping(SamplingConfig, {"num_samples": 10}).num_samples == 10
    with pytest.raises(ValueError, match="unknown"):
        from_mapping(SamplingConfig, {"samples": 10})
    with pytest.raises(ValueError, match="sign_rays"):
        from_mapping(SamplingConfig, {"sign_rays": 2})
    with pytest.raises(ValueError, match="cube_fraction"):
        from_mapping(SamplingConfig, {"cube_fraction": 1.5})


def test_generate_samples_texture_colours():
    box = trimesh.creation.box(extents=(1, 1, 1))
    # per-vertex texture coordinates from x, y; texture red on the left, blue on the right
    st = box.vertices[:, :2] + 0.5
    tex = np.zeros((2, 2, 3), np.uint8)
    tex[:, 0] = [255, 0, 0]
    tex[:, 1] = [0, 0, 255]
    lm = np.full((16, 3), np.nan)
    lm[:8] = [0, 0, 0.5]
    cfg = SamplingConfig(num_samples=2000, landmark_radius_mm=0.4 * MPU)
    out = generate_samples(
        box.vertices,
        box.faces,
        lm,
        cfg,
        np.random.default_rng(0),
        {"tex_coords": st, "texture": tex},
        MPU,
    )
    x = out["points"][:, 0]
    far_left = x < -0.6  # closest point on the x = -0.5 face: u = 0
    assert far_left.any()
    np.testing.assert_allclose(out["rgb"][far_left], np.tile([1, 0, 0], (far_left.sum(), 1)))


def test_run_sample_writes_the_contract_npz(tmp_path, sphere):
    from i3dmm import io
    from i3dmm.sampling import run_sample

    colours = np.tile(np.array([[10, 200, 30, 255]], np.uint8), (len(sphere.vertices), 1))
    mesh = trimesh.Trimesh(sphere.vertices, sphere.faces, vertex_colors=colours, process=False)
    io.write_mesh(tmp_path / "head.ply", mesh)
    lm = face_landmarks_on_sphere(sphere)
    io.write_json(tmp_path / "landmarks.json", {"scan": "s", "landmarks": lm})  # NaN -> null
    transform = {"scan": "s", "matrix": np.eye(4), "mm_per_unit": MPU}
    io.write_json(tmp_path / "transform.json", transform)
    summary = run_sample(
        "s",
        tmp_path / "head.ply",
        tmp_path / "landmarks.json",
        tmp_path / "transform.json",
        SamplingConfig(num_samples=3000),
        tmp_path / "out" / "s.npz",
    )
    data = io.read_npz(tmp_path / "out" / "s.npz")
    assert sorted(data) == ["kind", "landmarks", "mm_per_unit", "points", "rgb", "sdf"]
    assert float(data["mm_per_unit"]) == MPU
    assert data["points"].dtype == np.float32 and data["kind"].dtype == np.uint8
    np.testing.assert_allclose(
        data["rgb"], np.tile([10 / 255, 200 / 255, 30 / 255], (3000, 1)), atol=1e-6
    )
    np.testing.assert_allclose(data["landmarks"][:8], lm[:8], atol=1e-6)
    assert np.isnan(data["landmarks"][8:]).all()
    assert summary["uniform"] + summary["landmark"] + summary["cube"] == 3000
    # same inputs, same file content
    run_sample(
        "s",
        tmp_path / "head.ply",
        tmp_path / "landmarks.json",
        tmp_path / "transform.json",
        SamplingConfig(num_samples=3000),
        tmp_path / "again.npz",
    )
    again = io.read_npz(tmp_path / "again.npz")
    for k in data:
        np.testing.assert_array_equal(data[k], again[k])


def test_sign_independent_of_winding_and_ray_count(sphere):
    # ray parity does not depend on the orientation; the side test must not break that
    rng = np.random.default_rng(8)
    pts = rng.uniform(-1.3, 1.3, (20000, 3))
    true = np.linalg.norm(pts, axis=1) - 1.0
    clear = np.abs(true) > 1e-3
    flipped = sphere.faces[:, ::-1]
    for faces in (sphere.faces, flipped):
        for rays in (1, 3, 5):
            sdf = surface.query_surface(sphere.vertices, faces, pts, sign_rays=rays).sdf
            assert np.all(np.sign(sdf[clear]) == np.sign(true[clear]))


def test_a_closed_surface_that_touches_itself_is_sampled():
    """Two closed cubes sharing one edge position through coincident vertex copies (what
    splitting a non-manifold vertex leaves): every edge has two faces as indexed, so it bounds
    a solid and is sampled; the same surface with its coincident copies welded has an edge
    with four faces, and a mesh with a hole is still refused."""
    a = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    b = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    a.apply_translation((-0.5, -0.5, 0.0))
    b.apply_translation((0.5, 0.5, 0.0))  # touches a along the edge x = y = 0
    pinched = trimesh.util.concatenate([a, b])
    pinched.apply_scale(0.4)
    lm = np.zeros((16, 3))
    lm[:8] = pinched.vertices[np.argsort(pinched.vertices[:, 2])[-8:]]
    lm[8:] = np.nan
    assert scan_mod._is_closed(pinched)
    out = sample_scan(pinched, lm, SamplingConfig(num_samples=200, landmark_ratio=0.0), "s", MPU)
    assert np.isfinite(out["sdf"]).all()
    welded = trimesh.Trimesh(pinched.vertices, pinched.faces, process=True)
    assert len(welded.vertices) == len(pinched.vertices) - 2
    assert not scan_mod._edges_paired(np.asarray(welded.faces))
    holed = trimesh.Trimesh(pinched.vertices, pinched.faces[:-1], process=False)
    assert not scan_mod._is_closed(holed)

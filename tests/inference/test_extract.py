"""Mesh extraction: coarse-to-fine grid equals the dense grid on analytic SDFs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from i3dmm.config import from_mapping
from i3dmm.geometry.nearest import nearest
from i3dmm.inference.extract import (
    ExtractConfig,
    dense_grid,
    extract_mesh,
    marching_cubes,
    model_fns,
    model_to_scan_mm,
    sparse_grid,
    vertex_colors,
)


def sphere(center=(0.1, -0.05, 0.0), radius=0.5):
    c = np.asarray(center)
    return lambda p: np.linalg.norm(p - c, axis=1) - radius


def box(half=(0.4, 0.3, 0.5)):
    h = np.asarray(half)

    def sdf(p):
        q = np.abs(p) - h
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)

    return sdf


def mesh_volume(verts, faces):
    tri = verts[faces].astype(np.float64)
    return np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0


def test_dense_sphere_is_outward_and_right_size():
    cfg = ExtractConfig(resolution=48, coarse_resolution=48)
    verts, faces, stats = extract_mesh(sphere(), cfg, dense=True)
    assert stats.evaluations == 49**3
    assert mesh_volume(verts, faces) == pytest.approx(4 / 3 * math.pi * 0.125, rel=0.01)
    r = np.linalg.norm(verts - [0.1, -0.05, 0.0], axis=1)
    assert np.abs(r - 0.5).max() < 2.0 / 48 * 0.1


@pytest.mark.parametrize("sdf", [sphere(), box()], ids=["sphere", "box"])
def test_sparse_grid_gives_the_dense_mesh_with_fewer_evaluations(sdf):
    cfg = ExtractConfig(resolution=96, coarse_resolution=12, sdf_clamp=0.0)  # exact SDFs
    vd, fd, sd = extract_mesh(sdf, cfg, dense=True)
    vs, fs, ss = extract_mesh(sdf, cfg)
    voxel = 2.0 / 96
    assert ss.evaluations * 5 < sd.evaluations
    d1, _ = nearest(vd, vs)
    d2, _ = nearest(vs, vd)
    assert 0.5 * (d1.mean() + d2.mean()) < 0.1 * voxel
    assert len(vs) == len(vd) and len(fs) == len(fd)


def test_sparse_grid_matches_dense_values_near_the_surface():
    cfg = ExtractConfig(resolution=32, coarse_resolution=8, sdf_clamp=0.0)
    dense, _ = dense_grid(sphere(), cfg)
    sparse, _ = sparse_grid(sphere(), cfg)
    near = np.abs(dense) < 2.0 / 32
    np.testing.assert_allclose(sparse[near], dense[near], atol=1e-6)
    assert np.all(np.sign(sparse) == np.sign(dense))


def test_clamped_sdf_like_a_trained_network_still_gives_the_dense_mesh():
    exact = sphere(radius=0.6)

    def clamped(p):  # what a network trained with clamp t = 0.1 knows
        return np.clip(exact(p), -0.1, 0.1)

    cfg = ExtractConfig(resolution=128, coarse_resolution=16, sdf_clamp=0.1)
    vd, fd, sd = extract_mesh(clamped, cfg, dense=True)
    vs, fs, ss = extract_mesh(clamped, cfg)
    np.testing.assert_array_equal(np.sort(vd, axis=0), np.sort(vs, axis=0))
    assert len(fs) == len(fd) and ss.evaluations * 4 < sd.evaluations
    # levels whose cell diagonal exceeds the clamp were refined everywhere
    assert ss.evaluations > 65**3


@pytest.mark.parametrize("beyond", ["saturated", "growing"])
def test_a_clamp_between_one_and_band_cell_diagonals_still_refines_sparsely(beyond):
    # the demo's case: 64 cells, clamp 27 mm = 0.123 units, the last coarse level's cells
    # 0.108 across: the clamp bounds the refinement instead of refining every cell
    exact = sphere(radius=0.6)
    t = 0.123

    def trained(p):  # beyond the clamp a network says only "at least t away"
        d = exact(p)
        far = np.abs(d) > t
        big = np.sign(d) * (t + (3.0 * (np.abs(d) - t) if beyond == "growing" else 0.0))
        return np.where(far, big, d)

    cfg = ExtractConfig(resolution=64, coarse_resolution=16, sdf_clamp=t)
    vd, fd, sd = extract_mesh(trained, cfg, dense=True)
    vs, fs, ss = extract_mesh(trained, cfg)
    np.testing.assert_array_equal(np.sort(vd, axis=0), np.sort(vs, axis=0))
    assert len(fs) == len(fd) and ss.evaluations < 0.5 * sd.evaluations


def test_marching_cubes_rejects_grid_without_surface():
    with pytest.raises(ValueError, match="zero crossing"):
        marching_cubes(np.ones((5, 5, 5)))
    with pytest.raises(ValueError, match="cubic"):
        marching_cubes(np.ones((5, 4, 5)))


def test_config_checks():
    with pytest.raises(ValueError, match="coarse_resolution"):
        from_mapping(ExtractConfig, {"resolution": 96, "coarse_resolution": 40})
    with pytest.raises(ValueError, match="sdf_clamp"):
        from_mapping(ExtractConfig, {"sdf_clamp": -1.0})
    with pytest.raises(ValueError, match="band"):
        from_mapping(ExtractConfig, {"band": 0.5})
    with pytest.raises(ValueError, match="unknown"):
        from_mapping(ExtractConfig, {"resolutoin": 64})


def test_model_to_scan_mm_inverts_a_known_similarity():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    s, t = 0.004, np.array([0.1, -0.2, 0.3])  # raw unit (cm) -> model units
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = s * q, t
    mm_per_unit = 10.0 / s  # one raw cm is s model units
    raw = rng.normal(size=(20, 3)) * 10
    model = raw @ (s * q).T + t
    np.testing.assert_allclose(model_to_scan_mm(model, matrix, mm_per_unit), raw * 10.0)
    with pytest.raises(ValueError, match="mm_per_unit"):
        model_to_scan_mm(model, matrix, 0.0)


def test_vertex_colors_quantise_the_colour_function():
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    rgb = vertex_colors(lambda p: np.clip(p, 0, 1), verts, batch=2)
    np.testing.assert_array_equal(rgb, [[0, 0, 0], [255, 0, 0], [0, 255, 0]])
    assert rgb.dtype == np.uint8


def test_model_fns_compose_deform_reference_and_color():
    torch = pytest.importorskip("torch")

    class Fake(torch.nn.Module):
        def deform(self, x, z):  # shift every point by the latent
            return z[:, None, :].expand_as(x)

        def reference_sdf(self, x):
            return x.norm(dim=-1, keepdim=True) - 0.5

        def color(self, x, z):
            return torch.sigmoid(x + z[:, None, :])

    sdf_fn, color_fn = model_fns(Fake(), torch.tensor([0.1, 0, 0]), torch.zeros(3))
    p = np.array([[0.4, 0, 0], [0, 0, 0]], np.float32)
    np.testing.assert_allclose(sdf_fn(p), [0.0, -0.4 + 0.0], atol=1e-6)
    np.testing.assert_allclose(sdf_fn(p)[1], np.linalg.norm([0.1, 0, 0]) - 0.5, atol=1e-6)
    np.testing.assert_allclose(color_fn(p), 1 / (1 + np.exp(-(p + [0.1, 0, 0]))), atol=1e-6)
    cfg = ExtractConfig(resolution=32, coarse_resolution=8, sdf_clamp=0.0)
    verts, _, _ = extract_mesh(sdf_fn, cfg)
    np.testing.assert_allclose(verts.mean(axis=0), [-0.1, 0, 0], atol=0.01)


def test_to_scan_frame_keeps_colours_and_maps_to_mm():
    from i3dmm.inference.extract import colored_mesh, to_scan_frame

    verts = np.array([[0.0, 0, 0], [0.5, 0, 0], [0, 0.5, 0]])
    mesh = colored_mesh(verts, np.array([[0, 1, 2]]), np.full((3, 3), 200, np.uint8))
    matrix = np.diag([0.01, 0.01, 0.01, 1.0])  # raw mm -> model units
    out = to_scan_frame(mesh, {"matrix": matrix.tolist(), "mm_per_unit": 100.0})
    np.testing.assert_allclose(out.vertices, verts * 100.0)
    np.testing.assert_array_equal(np.asarray(out.visual.vertex_colors)[:, :3], 200)
    with pytest.raises(ValueError, match="mm_per_unit"):
        to_scan_frame(mesh, {"matrix": matrix.tolist()})


def test_largest_component_drops_a_floating_piece():
    """Two separate balls: both extracted by default, only the bigger with
    ``largest_component`` (vertex indices remapped, no unused vertex left)."""

    def two_balls(p):
        big = np.linalg.norm(p - [-0.3, 0.0, 0.0], axis=1) - 0.45
        small = np.linalg.norm(p - [0.65, 0.0, 0.0], axis=1) - 0.15
        return np.minimum(big, small)

    cfg = ExtractConfig(resolution=48, coarse_resolution=48, sdf_clamp=0.0)
    verts, faces, _ = extract_mesh(two_balls, cfg)
    assert (verts[:, 0] > 0.4).any()
    keep = dataclasses.replace(cfg, largest_component=True)
    v1, f1, _ = extract_mesh(two_balls, keep)
    assert not (v1[:, 0] > 0.4).any() and len(f1) < len(faces)
    assert np.array_equal(np.unique(f1), np.arange(len(v1)))
    assert mesh_volume(v1, f1) == pytest.approx(4 / 3 * math.pi * 0.45**3, rel=0.02)

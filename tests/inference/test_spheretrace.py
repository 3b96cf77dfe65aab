"""Sphere tracer: analytic sphere depth, agreement with a mesh ray cast, shading, model fns."""

import numpy as np
import pytest
import torch
import trimesh

from i3dmm.inference.extract import marching_cubes
from i3dmm.inference.spheretrace import (
    TraceConfig,
    blinn_phong,
    box_interval,
    model_torch_fns,
    orbit_camera,
    render_views,
    sdf_normals,
    shade_color,
    sphere_trace,
    trace_image,
)
from i3dmm.render import render_mesh
from tests.support.tiny_models import tiny_config

CENTRE = torch.tensor([0.1, -0.05, 0.0])
RADIUS = 0.5


def sphere_sdf(x: torch.Tensor) -> torch.Tensor:
    return (x - CENTRE.to(x)).norm(dim=-1) - RADIUS


def test_box_interval_known_rays():
    o = torch.tensor([[0.0, 0.0, 5.0], [0.0, 3.0, 5.0], [0.0, 0.0, 0.0]])
    d = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    t0, t1 = box_interval(o, d, 1.0)
    assert torch.allclose(t0[0], torch.tensor(4.0)) and torch.allclose(t1[0], torch.tensor(6.0))
    assert t0[1] > t1[1]  # misses the cube
    assert t0[2] == 0 and torch.allclose(t1[2], torch.tensor(1.0))  # starts inside


def test_sphere_trace_analytic_hit_distance():
    o = torch.tensor([[0.1, -0.05, 3.0], [0.1, 0.3, 3.0], [0.9, 0.9, 3.0]])
    d = torch.tensor([[0.0, 0.0, -1.0]] * 3)
    t, hit, _ = sphere_trace(sphere_sdf, o, d, TraceConfig(epsilon=1e-5))
    assert hit.tolist() == [True, True, False]
    assert abs(float(t[0]) - (3.0 - RADIUS)) < 1e-4
    expected = 3.0 - np.sqrt(RADIUS**2 - 0.35**2)
    assert abs(float(t[1]) - expected) < 1e-4
    assert torch.isinf(t[2])


def test_normals_of_sphere_point_outwards():
    p = torch.tensor([[0.6, -0.05, 0.0], [0.1, -0.05, 0.5]])
    n = sdf_normals(sphere_sdf, p, 1e-3)
    assert torch.allclose(n, torch.tensor([[1.0, 0, 0], [0, 0, 1.0]]), atol=1e-4)


def test_depth_agrees_with_ray_cast_of_marching_cubes_mesh():
    res = 64
    voxel = 2.0 / res
    axis = np.linspace(-1, 1, res + 1, dtype=np.float32)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)
    values = sphere_sdf(torch.from_numpy(grid.reshape(-1, 3))).numpy().reshape(grid.shape[:3])
    verts, faces = marching_cubes(values, 1.0)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    w, h = 80, 64
    for cam in (orbit_camera(0, 0, 3.0, 25, w, h), orbit_camera(35, 20, 3.0, 25, w, h)):
        tr = trace_image(sphere_sdf, cam, w, h, TraceConfig())
        ref = render_mesh(mesh, cam, w, h)
        both = tr.mask & ref.mask
        assert both.sum() > 0.2 * w * h
        # the silhouettes agree except for a ring of pixels at the border
        assert (tr.mask ^ ref.mask).sum() < 0.05 * both.sum()
        err = np.abs(tr.depth[both] - ref.depth[both])
        assert np.mean(err < voxel) >= 0.99


def test_blinn_phong_known_values():
    cfg = TraceConfig(ambient=0.1, diffuse=0.6, specular=0.3, shininess=8.0)
    n = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    view = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    out = blinn_phong(n, view, np.array([0.0, 0.0, 1.0]), cfg)
    # light and eye along the normal: full diffuse and specular; facing away: ambient only
    assert np.allclose(out, [1.0, 0.1])


def test_color_render_applies_gamma():
    cfg = TraceConfig(gamma=0.65)
    cam = orbit_camera(0, 0, 3.0, 40, 16, 16)
    tr = trace_image(sphere_sdf, cam, 16, 16, cfg)
    img = shade_color(tr, lambda x: torch.full_like(x, 0.25), cfg)
    assert np.allclose(img[tr.mask], 0.25**0.65, atol=1e-6)
    assert np.all(img[~tr.mask] == 1.0)


def test_model_fns_render_batched_equals_unbatched():
    from i3dmm.model.networks import I3DMM

    cfg = tiny_config()
    model = I3DMM(cfg, seed=1).eval()
    zg, zc = torch.zeros(cfg.geo_dim), torch.zeros(cfg.col_dim)
    sdf_fn, color_fn = model_torch_fns(model, zg, zc)
    x = torch.rand(50, 3) * 2 - 1
    out = model(x, zg, zc)
    assert torch.allclose(sdf_fn(x), out["sdf"], atol=1e-6)
    assert torch.allclose(color_fn(x), out["rgb"].clamp(0, 1), atol=1e-6)
    fast, _ = model_torch_fns(model, zg, zc, autocast=True)
    assert fast(x).dtype == torch.float32
    assert torch.allclose(fast(x), out["sdf"], atol=0.05)
    cam = orbit_camera(0, 0, 3.0, 40, 12, 10)
    a = render_views(sdf_fn, color_fn, cam, 12, 10, TraceConfig(batch_rays=7))
    b = render_views(sdf_fn, color_fn, cam, 12, 10, TraceConfig())
    assert np.array_equal(a[2].mask, b[2].mask)
    assert np.allclose(a[0], b[0], atol=1e-5) and np.allclose(a[1], b[1], atol=1e-5)


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="step_scale"):
        TraceConfig(step_scale=0).check()
    with pytest.raises(ValueError, match="light"):
        TraceConfig(light=(0.0, 0.0, 0.0)).check()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_trace_on_cuda_matches_cpu():
    cam = orbit_camera(10, 5, 3.0, 25, 32, 24)
    a = trace_image(sphere_sdf, cam, 32, 24, TraceConfig(), "cpu")
    b = trace_image(sphere_sdf, cam, 32, 24, TraceConfig(), "cuda")
    assert np.array_equal(a.mask, b.mask)
    assert np.allclose(a.depth[a.mask], b.depth[b.mask], atol=1e-4)


def test_model_depth_agrees_with_ray_cast_of_its_extracted_mesh():
    from i3dmm.inference.extract import ExtractConfig, extract_model_mesh
    from i3dmm.model.networks import I3DMM

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cfg = tiny_config(ref_width=32)
        model = I3DMM(cfg, seed=0)
        gen = torch.Generator().manual_seed(0)
        opt = torch.optim.Adam(model.ref_net.parameters(), lr=2e-2)
        for _ in range(150):  # RefNet ~ an ellipsoid-ish blob; DeformNet left random
            x = torch.rand(1024, 3, generator=gen) * 2 - 1
            target = (x * torch.tensor([1.0, 0.8, 1.2])).norm(dim=1) - 0.5
            loss = (model.reference_sdf(x) - target).abs().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        model.eval()
        zg, zc = torch.zeros(cfg.geo_dim), torch.zeros(cfg.col_dim)
        res = 64
        mesh, _ = extract_model_mesh(model, zg, zc, ExtractConfig(res, res))
        sdf_fn, _ = model_torch_fns(model, zg, zc)
        w = h = 64
        cam = orbit_camera(25, 15, 3.5, 35, w, h)
        tr = trace_image(sdf_fn, cam, w, h, TraceConfig())
        ref = render_mesh(mesh, cam, w, h)
        both = tr.mask & ref.mask
        assert both.sum() > 0.1 * w * h
        err = np.abs(tr.depth[both] - ref.depth[both])
        assert np.mean(err < 2.0 / res) >= 0.99
    finally:
        torch.set_num_threads(threads)

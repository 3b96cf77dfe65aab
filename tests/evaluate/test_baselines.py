"""Baselines on synthetic data with known answers: Procrustes, PCA + ICP, nearest scan."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from i3dmm.evaluate.baselines import (
    PcaModel,
    build_pca_model,
    correspond_template,
    fit_pca_model,
    nearest_training_scan,
)
from i3dmm.evaluate.metrics import point_metrics, sample_surface
from i3dmm.geometry.transforms import similarity_procrustes

SPHERE = trimesh.creation.icosphere(subdivisions=3)
V, F = np.asarray(SPHERE.vertices), np.asarray(SPHERE.faces)
LM = np.array(
    [
        np.argmax(V @ d)
        for d in np.eye(3).tolist() + (-np.eye(3)).tolist() + [[0.6, 0.8, 0], [0, 0.6, 0.8]]
    ]
)


def rot(angle_deg, axis):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(angle_deg)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def ellipsoid(axes):
    return V * np.asarray(axes)


def test_similarity_procrustes_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(8, 3))
    R, s, t = rot(30, [1, 2, 3]), 1.7, np.array([0.3, -1, 2])
    s2, R2, t2 = similarity_procrustes(src, s * src @ R.T + t)
    assert s2 == pytest.approx(s) and np.allclose(R2, R) and np.allclose(t2, t)
    with pytest.raises(ValueError, match="src and dst"):
        similarity_procrustes(src[:2], src[:2])


def test_correspond_template_recovers_positions_from_dense_correspondences():
    rng = np.random.default_rng(1)
    perm = rng.permutation(len(V))
    scan = ellipsoid([1.2, 0.9, 1.0])[perm] * 10.0  # a scan is the deformed template, shuffled
    colors = (np.abs(V[perm]) * 255).astype(np.uint8)
    tpts = V[perm].copy()
    # a debris vertex without correspondence (NaN) sitting on a template vertex is never used
    scan = np.vstack([scan, [[1e3, 1e3, 1e3]]])
    tpts = np.vstack([tpts, [[np.nan] * 3]])
    colors = np.vstack([colors, [[0, 0, 0]]]).astype(np.uint8)
    pos, col = correspond_template(V, tpts, scan, colors)
    np.testing.assert_allclose(pos, ellipsoid([1.2, 0.9, 1.0]) * 10.0)
    np.testing.assert_allclose(col, (np.abs(V) * 255).astype(np.uint8) / 255.0)


def train_model(n=12, seed=0) -> tuple[PcaModel, np.ndarray]:
    rng = np.random.default_rng(seed)
    axes = 1.0 + 0.2 * rng.normal(size=(n, 3))
    offsets = 0.1 * rng.normal(size=(n, 3))  # aligned heads still differ in position
    shapes = np.stack([ellipsoid(a) + o for a, o in zip(axes, offsets, strict=True)])
    colors = np.stack([np.tile(0.5 + 0.1 * a, (len(V), 1)) for a in axes])
    return build_pca_model(shapes, colors, F, LM, components=8), axes


def test_pca_model_spans_the_training_family():
    model, axes = train_model()
    assert model.basis.shape == (8, len(V), 3) and model.faces.shape == F.shape
    # axes and offsets: a 6-dimensional family, the 7th and 8th components carry nothing
    assert model.std[5] > 1e-3 and model.std[6] < 1e-8
    flat = model.basis.reshape(8, -1)
    np.testing.assert_allclose(flat @ flat.T, np.eye(8), atol=1e-10)


def test_pca_icp_fits_a_new_transformed_ellipsoid():
    model, _ = train_model()
    R, s, t = rot(8, [0, 1, 0.3]), 30.0, np.array([1.0, -2.0, 5.0])
    target = s * ellipsoid([1.25, 0.8, 1.1]) @ R.T + t
    pts, _ = sample_surface(target, F, 20000, 0)
    cols = np.tile(0.5 + 0.1 * np.array([1.25, 0.8, 1.1]), (len(pts), 1))
    lm = target[LM]
    fit = fit_pca_model(
        model, pts, cols, lm, iterations=15, landmark_weight=0.1, regularisation=1e-6
    )
    fit_pts, _ = sample_surface(fit.verts, F, 20000, 0)
    err = point_metrics(pts, fit_pts, {})["chamfer"]
    init = fit.history[0]
    assert err < 0.01 * s and fit.history[-1] < 0.2 * init
    assert fit.scale == pytest.approx(s, rel=0.1)
    np.testing.assert_allclose(fit.colors, cols[: len(V)], atol=0.01)


def test_nearest_training_scan_picks_the_same_shape_under_a_similarity():
    rng = np.random.default_rng(2)
    candidates = [ellipsoid(a) for a in ([1.0, 1.0, 1.0], [1.3, 0.8, 1.0], [0.8, 1.2, 1.1])]
    R, s, t = rot(20, [1, 0, 0]), 2.0, np.array([0.5, 0, 0])
    test = s * candidates[1] @ R.T + t
    pts, _ = sample_surface(test, F, 5000, 0)
    train = [(c, F, c[LM] + rng.normal(scale=1e-3, size=(8, 3))) for c in candidates]
    best, T, chamfers = nearest_training_scan(pts, test[LM], train, 5000, 0)
    assert best == 1 and chamfers[1] < 0.05 * min(chamfers[0], chamfers[2])
    np.testing.assert_allclose(T[:3, :3], s * R, atol=0.01)


def test_pca_from_correspondences_keeps_only_the_head_region():
    from i3dmm.evaluate.baselines import pca_from_correspondences

    rng = np.random.default_rng(3)
    scans, heads = [], []
    for k in range(4):
        shape = ellipsoid(1.0 + 0.1 * rng.normal(size=3))
        perm = rng.permutation(len(V))
        cols = np.full((len(V), 3), 100 + 10 * k, np.uint8)
        matrix = np.diag([0.5, 0.5, 0.5, 1.0])  # raw -> model frame: halve
        scans.append((shape[perm] * 2.0, cols, V[perm], matrix))
        pts, _ = sample_surface(shape, F, 20000, k)
        heads.append(pts[pts[:, 1] > -0.3])  # the "head": what preprocessing kept
    model = pca_from_correspondences(SPHERE, V[LM], scans, 3, heads, keep_tol=0.05)
    others = np.setdiff1d(np.arange(len(model.mean)), model.landmark_vertices)
    assert len(model.mean) < len(V) and model.mean[others, 1].min() > -0.45  # landmarks stay
    assert np.allclose(np.linalg.norm(model.mean, axis=1), 1.0, atol=0.2)
    assert model.faces.max() < len(model.mean) and len(model.landmark_vertices) == 8
    np.testing.assert_allclose(model.color_mean, (100 + 15) / 255.0, atol=1e-9)


def test_linear_baselines_read_the_test_heads_colours_from_its_texture_file():
    """The PCA / linear fits see the colours the metrics score: the head's texture, not the
    vertex colours baked at the vertices."""
    from types import SimpleNamespace

    from i3dmm.evaluate.linear import fitted_mesh
    from i3dmm.evaluate.metrics import EvaluateConfig

    head = trimesh.creation.icosphere(subdivisions=2)
    head.visual.vertex_colors = np.tile([128, 128, 128, 255], (len(head.vertices), 1))
    image = np.zeros((8, 8, 3), np.uint8)
    image[:, :4] = (255, 0, 0)  # left half red, right half black
    face_uv = np.full((len(head.faces), 3, 2), 0.25)
    seen = {}

    def fit_points(pts, pcol):
        seen["colors"] = pcol
        return SimpleNamespace(verts=head.vertices, colors=np.zeros((len(head.vertices), 3)))

    model = SimpleNamespace(faces=head.faces)
    cfg = EvaluateConfig(points=500)
    fitted_mesh(model, head, cfg, fit_points, {"face_uv": face_uv, "image": image})
    np.testing.assert_allclose(seen["colors"], np.tile([1.0, 0.0, 0.0], (500, 1)), atol=1e-6)
    fitted_mesh(model, head, cfg, fit_points, None)  # no texture file: the vertex colours
    np.testing.assert_allclose(seen["colors"], 128 / 255, atol=1e-6)

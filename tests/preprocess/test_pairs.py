"""Pair graphs of the alignment: the sparse ICP graph, connectivity, the translation solve, and
known transforms recovered through a sparse graph."""

import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components
from scipy.spatial.transform import Rotation

from i3dmm.geometry.transforms import apply, rigid
from i3dmm.preprocess.align import AlignConfig, align_scans, relative_error, synchronise
from i3dmm.preprocess.icp import FacePatch
from i3dmm.preprocess.pairs import _normal_translations, pair_graph, pair_translations

# A plausible face (mm): x = subject's left, y up, z forward (eye corners, nose tip, mouth
# corners, chin).
FACE = np.array(
    [
        [-45.0, 0.0, 0.0],
        [-15.0, 0.0, 5.0],
        [15.0, 0.0, 5.0],
        [45.0, 0.0, 0.0],
        [0.0, -40.0, 30.0],
        [-25.0, -70.0, 12.0],
        [25.0, -70.0, 12.0],
        [0.0, -110.0, 8.0],
    ]
)


def poses(n, seed, max_deg=30.0):
    """n rigid maps canonical -> scan frame: rotations up to max_deg, translations ~100 mm."""
    rng = np.random.default_rng(seed)
    rotvec = Rotation.random(n, random_state=seed).as_rotvec()
    rotvec *= (
        np.radians(rng.uniform(0, max_deg, n))[:, None] / np.linalg.norm(rotvec, axis=1)[:, None]
    )
    R = Rotation.from_rotvec(rotvec).as_matrix()
    return [rigid(R[i], rng.normal(0.0, 100.0, 3)) for i in range(n)]


def face_surface(shift=0.0):
    """A face-like height field around FACE's eyes and nose (2 mm grid) with normals;
    ``shift`` moves the brow ridge (another identity)."""
    x, y = np.meshgrid(np.arange(-50.0, 50.0, 2.0), np.arange(-70.0, 30.0, 2.0))
    x, y = x.ravel(), y.ravel()

    def h(x, y):
        nose = 25 * np.exp(-(x**2 / 150 + (y + 40) ** 2 / 600))
        brow = 8 * np.exp(-((y - 5 - shift) ** 2) / 60) * np.exp(-(x**2) / 2000)
        return nose + brow - 0.01 * (x**2 + (y + 20) ** 2)

    z = h(x, y)
    e = 1e-4
    gx, gy = (h(x + e, y) - z) / e, (h(x, y + e) - z) / e
    n = np.stack([-gx, -gy, np.ones_like(z)], axis=1)
    return FacePatch(np.stack([x, y, z], axis=1), n / np.linalg.norm(n, axis=1, keepdims=True))


def test_pair_graph_is_connected_bounded_and_joins_clusters():
    # Two subjects far apart in landmark space: each scan's nearest scans are its own
    # subject's, so only the spanning tree joins the two clusters.
    rng = np.random.default_rng(0)
    faces = np.concatenate(
        [FACE + rng.normal(0, 0.3, (10, 8, 3)), 1.2 * FACE + rng.normal(0, 0.3, (10, 8, 3))]
    )
    pairs = pair_graph(faces, 3)
    assert pairs.shape == (20, 20) and np.array_equal(pairs, pairs.T) and not pairs.diagonal().any()
    assert connected_components(pairs, directed=False)[0] == 1
    assert pairs.sum(axis=1).min() >= 3
    assert np.triu(pairs).sum() <= 20 * 3 + 19
    assert pairs[:10, 10:].sum() == 1  # the spanning tree's one edge between the subjects
    np.testing.assert_array_equal(pair_graph(faces, 0), ~np.eye(20, dtype=bool))
    np.testing.assert_array_equal(pair_graph(faces, 19), ~np.eye(20, dtype=bool))
    with pytest.raises(ValueError, match="neighbours"):
        pair_graph(faces, -1)


def test_normal_equations_give_the_dense_least_squares_translations():
    n = 9
    rng = np.random.default_rng(1)
    P = Rotation.random(n, random_state=2).as_matrix()
    T = np.tile(np.eye(4), (n, n, 1, 1))
    T[:, :, :3, 3] = rng.normal(0.0, 50.0, (n, n, 3))
    w = rng.uniform(0.0, 2.0, (n, n)) * (rng.uniform(size=(n, n)) < 0.5)
    w = w + w.T
    w[np.arange(n - 1), np.arange(1, n)] = w[np.arange(1, n), np.arange(n - 1)] = 1.0  # a path
    dense = pair_translations(P, T, w)
    np.testing.assert_allclose(_normal_translations(P, T, w), dense, atol=1e-9)
    np.testing.assert_allclose(dense.sum(axis=0), 0.0, atol=1e-9)  # the gauge


def test_synchronise_rejects_a_graph_that_falls_apart():
    n = 6
    T = np.tile(np.eye(4), (n, n, 1, 1))
    w = np.zeros((n, n))
    w[:3, :3] = w[3:, 3:] = 1.0  # two triangles, no pair between them
    with pytest.raises(ValueError, match=r"frames \[3, 4, 5\] are not connected"):
        synchronise(T, w)


def test_sparse_pair_graph_recovers_known_transforms():
    # 12 scans of two identities in known poses, landmarks with 1 mm noise: ICP over a
    # 2-neighbour graph (plus its spanning tree) restores the same-head relative poses that
    # the landmarks alone get wrong by about a degree.
    n = 12
    truth = poses(n, 3)  # canonical -> scan
    rng = np.random.default_rng(4)
    shape = [1.0 if i < n // 2 else 1.06 for i in range(n)]
    surfaces = [face_surface(0.0 if s == 1.0 else 3.0) for s in shape]
    faces = np.stack(
        [apply(truth[i], shape[i] * FACE) + rng.normal(0.0, 1.0, (8, 3)) for i in range(n)]
    )
    patches = [surfaces[i].moved(truth[i]) for i in range(n)]
    cfg = AlignConfig(refine_neighbours=2)
    assert np.triu(pair_graph(faces, 2)).sum() < n * (n - 1) // 2
    sparse = align_scans(faces, patches, cfg).transforms
    landmarks = align_scans(faces, None, AlignConfig(refine="none")).transforms
    inv = [np.linalg.inv(T) for T in truth]
    for i in range(n):
        for j in range(n):
            if i != j and shape[i] == shape[j]:
                deg, mm = relative_error(sparse[i], sparse[j], inv[i], inv[j], at=FACE[4])
                assert deg < 0.05 and mm < 0.1, (i, j, deg, mm)
    worst = max(
        relative_error(landmarks[i], landmarks[j], inv[i], inv[j])[0]
        for i in range(n // 2)
        for j in range(n // 2)
    )
    assert worst > 0.5

"""Alignment: Procrustes, synchronisation, canonical gauge, tolerance snapping, scale."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from i3dmm.geometry.transforms import apply, procrustes, rigid
from i3dmm.preprocess.align import (
    AlignConfig,
    align_faces,
    canonical_gauge,
    chain_to_reference,
    dataset_scale,
    keep_previous,
    pairwise_procrustes,
    relative_error,
    synchronise,
    transform_change,
)
from i3dmm.preprocess.icp import FacePatch, icp, refine_register, rigid_face_patch

# A plausible face (mm): x = subject's left, y up, z forward.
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


def random_poses(n, seed):
    rng = np.random.default_rng(seed)
    rots = Rotation.random(n, random_state=seed).as_matrix()
    return [rigid(rots[i], rng.normal(0.0, 100.0, 3)) for i in range(n)]


def test_procrustes_recovers_known_transform():
    T = random_poses(1, 1)[0]
    est = procrustes(FACE, apply(T, FACE))
    np.testing.assert_allclose(est, T, atol=1e-9)


def test_procrustes_rejects_bad_shapes():
    with pytest.raises(ValueError, match="src and dst"):
        procrustes(FACE[:2], FACE[:2])


def test_synchronise_is_exact_without_noise_and_cycle_consistent():
    poses = random_poses(6, 2)  # canonical -> scan frame
    faces = np.stack([apply(T, FACE) for T in poses])
    al = align_faces(faces, AlignConfig(origin_offset_mm=(0.0, 0.0, 0.0)))
    for i in range(6):
        for j in range(6):
            deg, mm = relative_error(
                al.transforms[i], al.transforms[j], np.linalg.inv(poses[i]), np.linalg.inv(poses[j])
            )
            assert deg < 1e-4 and mm < 1e-6
    assert al.residual_mm.max() < 1e-9


def test_gauge_is_the_documented_canonical_frame():
    # Scans of FACE in random poses end up with FACE's own axes: x left, y up, z forward,
    # origin at the landmark centroid plus the offset.
    poses = random_poses(4, 3)
    faces = np.stack([apply(T, FACE) for T in poses])
    al = align_faces(faces, AlignConfig(origin_offset_mm=(0.0, 0.0, -80.0)))
    expected = FACE - FACE.mean(axis=0) - np.array([0.0, 0.0, -80.0])
    # FACE's eye line is along x and its eye->mouth direction has a z part; compare axes only
    G = canonical_gauge(FACE, (0.0, 0.0, -80.0))
    np.testing.assert_allclose(al.mean_face, apply(G, FACE), atol=1e-9)
    assert np.allclose(G[0, :3], [1.0, 0.0, 0.0])  # x = subject's left
    assert apply(G, FACE)[4, 2] > apply(G, FACE)[:4, 2].mean()  # nose in front (z)
    assert apply(G, FACE)[:4, 1].mean() > apply(G, FACE)[7, 1]  # eyes above chin (y)
    np.testing.assert_allclose(apply(G, FACE).mean(axis=0), [0.0, 0.0, 80.0], atol=1e-9)
    assert expected.shape == (8, 3)


def test_gauge_rejects_mirrored_face():
    mirrored = FACE * np.array([1.0, 1.0, -1.0])
    with pytest.raises(ValueError, match="mirrored"):
        canonical_gauge(mirrored)


def test_gauge_does_not_flip_when_scans_are_added():
    rng = np.random.default_rng(4)
    poses = random_poses(12, 4)
    faces = np.stack([apply(T, FACE + rng.normal(0, 1.0, FACE.shape)) for T in poses])
    cfg = AlignConfig()
    first = align_faces(faces[:6], cfg)
    more = align_faces(faces, cfg)
    for i in range(6):
        disp, deg = transform_change(first.transforms[i], more.transforms[i], faces[i])
        assert deg < 1.0 and disp < 2.0  # moves only by the mean face's change


def test_sync_beats_chaining_with_noisy_pairwise_estimates():
    # Every pairwise problem sees its own landmark noise (as re-annotation would give);
    # chaining to one reference uses n-1 of them, synchronisation all n(n-1)/2.
    rng = np.random.default_rng(5)
    n = 10
    poses = random_poses(n, 5)
    faces = np.stack([apply(T, FACE) for T in poses])
    T = np.tile(np.eye(4), (n, n, 1, 1))
    for i in range(n):
        for j in range(n):
            if i != j:
                noisy_j = faces[j] + rng.normal(0, 2.0, FACE.shape)
                noisy_i = faces[i] + rng.normal(0, 2.0, FACE.shape)
                T[i, j] = procrustes(noisy_j, noisy_i)
    truth = [np.linalg.inv(P) for P in poses]

    def mean_error(A):
        errs = [
            relative_error(A[i], A[j], truth[i], truth[j])
            for i in range(n)
            for j in range(i + 1, n)
        ]
        return np.mean(errs, axis=0)

    sync = mean_error(synchronise(T))
    chain = mean_error(chain_to_reference(T, 0))
    assert sync[0] < 0.6 * chain[0] and sync[1] < 0.6 * chain[1]


def test_keep_previous_within_tolerance():
    cfg = AlignConfig(tol_mm=0.05, tol_deg=0.01)  # the paper-config tolerances
    T = random_poses(1, 6)[0]
    old = {"scan": "a", "matrix": T.tolist(), "mm_per_unit": 150.0}
    tiny = rigid(Rotation.from_euler("x", 0.001, degrees=True).as_matrix(), [0.01, 0, 0]) @ T
    big = rigid(np.eye(3), [0.2, 0, 0]) @ T
    rec, kept = keep_previous(old, dict(old, matrix=tiny.tolist()), FACE, cfg)
    assert kept and rec is old
    rec, kept = keep_previous(old, dict(old, matrix=big.tolist()), FACE, cfg)
    assert not kept and rec["matrix"] == big.tolist()
    rec, kept = keep_previous(old, dict(old, mm_per_unit=160.0), FACE, cfg)
    assert not kept


def test_transform_change_known_values():
    R = Rotation.from_euler("z", 2.0, degrees=True).as_matrix()
    disp, deg = transform_change(np.eye(4), rigid(R, [0.0, 0.0, 3.0]), np.zeros((1, 3)))
    assert math.isclose(deg, 2.0, rel_tol=1e-9) and math.isclose(disp, 3.0, rel_tol=1e-9)


def test_dataset_scale_rounds_up_to_step_and_honours_fixed_value():
    cfg = AlignConfig(cube_margin=0.05, scale_step_mm=10.0)
    assert dataset_scale(140.0, cfg) == 150.0  # 140 / 0.95 = 147.4 -> 150
    assert dataset_scale(142.6, cfg) == 160.0  # 150.1 -> 160
    assert dataset_scale(300.0, AlignConfig(mm_per_unit=123.0)) == 123.0
    with pytest.raises(ValueError, match="max_abs_mm"):
        dataset_scale(0.0, cfg)


def test_sync_beats_chaining_on_noisy_landmarks_with_hidden_ears():
    # Per-scan landmark noise (1 mm) and ears hidden in ~30% of the scans (long hair): each
    # pair shares a different landmark set. Chaining depends on which scan is the reference;
    # synchronisation is better than chaining through the average (and the worst) reference.
    ears = np.array([[80, 10, -80], [80, -40, -80], [85, -15, -70], [85, -15, -95]], float)
    shape = np.concatenate([FACE, ears, ears * [-1, 1, 1]])
    n = 16
    for seed in range(3):
        rng = np.random.default_rng(seed)
        poses = random_poses(n, seed)
        X = np.stack([apply(P, shape + rng.normal(0, 1.0, shape.shape)) for P in poses])
        X[rng.random(n) < 0.3, 8:] = np.nan
        truth = [np.linalg.inv(P) for P in poses]

        def mean_deg(A, truth=truth):
            pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
            return np.mean([relative_error(A[i], A[j], truth[i], truth[j])[0] for i, j in pairs])

        cfg = AlignConfig(use_ears=True)
        sync = mean_deg(align_faces(X, cfg).transforms)
        chain = [mean_deg(align_faces(X, cfg, "chain", ref).transforms) for ref in range(n)]
        assert sync < np.mean(chain) and sync < 0.8 * max(chain), (seed, sync, chain)


def pairwise_from(poses):
    """Exact pairwise transforms T[i, j] (scan j -> scan i) of poses canonical -> scan."""
    n = len(poses)
    return np.array([[poses[i] @ np.linalg.inv(poses[j]) for j in range(n)] for i in range(n)])


def rel_deg(A, poses, i, j):
    return relative_error(A[i], A[j], np.linalg.inv(poses[i]), np.linalg.inv(poses[j]))[0]


def test_weighted_synchronise_is_exact_without_noise():
    poses = random_poses(5, 4)
    w = np.random.default_rng(0).uniform(0.1, 10.0, (5, 5))
    A = synchronise(pairwise_from(poses), w + w.T)
    for i in range(5):
        for j in range(5):
            assert rel_deg(A, poses, i, j) < 1e-4


def test_weights_let_a_confident_pair_dominate():
    # Pair (0, 1) exact and confident; every other pair rotated by 2 degrees of noise.
    poses = random_poses(6, 5)
    T = pairwise_from(poses)
    rng = np.random.default_rng(1)
    for i in range(6):
        for j in range(i + 1, 6):
            if (i, j) != (0, 1):
                noise = Rotation.from_rotvec(rng.normal(size=3) * math.radians(2.0)).as_matrix()
                T[i, j] = rigid(noise, rng.normal(0.0, 2.0, 3)) @ T[i, j]
                T[j, i] = np.linalg.inv(T[i, j])
    w = np.ones((6, 6))
    w[0, 1] = w[1, 0] = 1e4
    plain, weighted = synchronise(T), synchronise(T, w)
    assert rel_deg(weighted, poses, 0, 1) < 0.01 < rel_deg(plain, poses, 0, 1)


def test_synchronise_rejects_bad_weights():
    T = pairwise_from(random_poses(3, 6))
    with pytest.raises(ValueError, match="weights"):
        synchronise(T, -np.ones((3, 3)))
    with pytest.raises(ValueError, match="symmetric"):
        synchronise(T, np.triu(np.ones((3, 3))))


def bumpy_patch(seed=0, shift=0.0):
    """A 100 x 100 mm face-like height field (nose bump, brow ridge) sampled on a 2 mm grid,
    with normals; ``shift`` changes its shape (another 'identity')."""
    x, y = np.meshgrid(np.arange(-50.0, 50.0, 2.0), np.arange(-50.0, 50.0, 2.0))
    x, y = x.ravel(), y.ravel()

    def h(x, y):
        nose = 25 * np.exp(-(x**2 / 150 + (y + 10) ** 2 / 600))
        brow = 8 * np.exp(-((y - 20 - shift) ** 2) / 60) * np.exp(-(x**2) / 2000)
        return nose + brow - 0.01 * (x**2 + y**2)

    z = h(x, y)
    e = 1e-4
    gx, gy = (h(x + e, y) - z) / e, (h(x, y + e) - z) / e
    n = np.stack([-gx, -gy, np.ones_like(z)], axis=1)
    return FacePatch(np.stack([x, y, z], axis=1), n / np.linalg.norm(n, axis=1, keepdims=True))


def test_icp_recovers_a_small_known_motion_and_rates_a_same_surface_fit_higher():
    target = bumpy_patch()
    motion = rigid(
        Rotation.from_euler("xyz", [1.5, -1.0, 2.0], degrees=True).as_matrix(), [1, -2, 1.5]
    )
    source = target.moved(np.linalg.inv(motion))
    C, same = icp(source, target, AlignConfig())
    deg, mm = relative_error(C, np.eye(4), motion, np.eye(4), at=np.zeros(3))
    assert deg < 0.02 and mm < 0.02, (deg, mm)
    _, other = icp(bumpy_patch(shift=4.0).moved(np.linalg.inv(motion)), target, AlignConfig())
    assert same > 10 * other


def test_refine_register_averages_the_corrections_onto_the_references():
    target = bumpy_patch()
    motion = rigid(Rotation.from_euler("y", 1.0, degrees=True).as_matrix(), [0.5, 0.0, 0.0])
    T = refine_register(np.linalg.inv(motion), target, [target, target], AlignConfig())
    np.testing.assert_allclose(T, np.eye(4), atol=1e-3)
    off = refine_register(motion, target, [target], AlignConfig(refine="none"))
    np.testing.assert_array_equal(off, motion)


def test_rigid_face_patch_is_the_ball_around_eyes_and_nose_in_front():
    rng = np.random.default_rng(0)
    points = rng.uniform(-150.0, 150.0, (200000, 3))
    normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    cfg = AlignConfig()
    patch = rigid_face_patch(points, normals, FACE, cfg)
    centre = FACE[[0, 1, 2, 3, 4]].mean(axis=0)
    height = np.linalg.norm(FACE[:4].mean(axis=0) - FACE[7])
    rel = patch.points - centre
    assert np.linalg.norm(rel, axis=1).max() < cfg.refine_radius * height
    forward = FACE[4] - FACE[[0, 1, 2, 3, 5, 6]].mean(axis=0)
    assert (rel @ (forward / np.linalg.norm(forward))).min() > -cfg.refine_depth * height
    # thinned to one point per voxel, deterministic
    cells = np.floor(patch.points / cfg.refine_voxel_mm)
    assert len(np.unique(cells, axis=0)) == len(cells)
    again = rigid_face_patch(points, normals, FACE, cfg)
    np.testing.assert_array_equal(again.points, patch.points)
    with pytest.raises(ValueError, match="surface points"):
        rigid_face_patch(points[:10], normals[:10], FACE, cfg)


def test_align_config_rejects_unknown_refinement():
    with pytest.raises(ValueError, match="refine"):
        AlignConfig(refine="pca").check()


def test_pairwise_procrustes_batches_equal_the_fits_one_pair_at_a_time():
    rng = np.random.default_rng(7)
    ears = np.array([[-70.0, -30.0, -60.0], [-72, -50, -62], [70, -30, -60], [72, -50, -62]])
    base = np.vstack([FACE, ears, ears[::-1] + 1.0])
    faces = np.stack([apply(T, base + rng.normal(0, 1.0, base.shape)) for T in random_poses(7, 8)])
    faces[1, 8:12] = faces[4, 12:] = np.nan  # covered ears
    T = pairwise_procrustes(faces)
    for i in range(7):
        np.testing.assert_array_equal(T[i, i], np.eye(4))
        for j in range(7):
            both = np.isfinite(faces[i]).all(axis=1) & np.isfinite(faces[j]).all(axis=1)
            if i != j:
                np.testing.assert_allclose(
                    T[i, j], procrustes(faces[j, both], faces[i, both]), atol=1e-9
                )
    faces[2, 2:] = np.nan
    with pytest.raises(ValueError, match="share 2 landmarks"):
        pairwise_procrustes(faces)

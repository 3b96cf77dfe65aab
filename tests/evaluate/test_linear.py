"""Baseline (d), the linear 3DMM fit: a head made from known coefficients in a random pose and
other units is fitted back (ICT-FaceKit where it is available, an analytic model always)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from i3dmm.evaluate.linear import fit_linear_model, linear_model
from i3dmm.evaluate.metrics import sample_surface
from i3dmm.geometry.transforms import similarity_procrustes
from i3dmm.synthetic.ict import FACE_LANDMARK_IDS, LEFT_EAR_IDS, RIGHT_EAR_IDS, SKIN_FACES
from tests.support import SHARED_DATA

ICT = SHARED_DATA / "ict-facekit"


def point_to_surface_chamfer(a: tuple, b: tuple, n: int = 50000) -> float:
    """Symmetric mean point-to-surface distance between meshes (verts, faces)."""
    import open3d as o3d

    def dist(points, verts, faces):
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(np.asarray(verts, np.float32)),
            o3d.core.Tensor(np.asarray(faces, np.uint32)),
        )
        return scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy()

    pa, _ = sample_surface(*a, n, 1)
    pb, _ = sample_surface(*b, n, 2)
    return 0.5 * float(dist(pa, *b).mean() + dist(pb, *a).mean())


def random_pose(rng, scale: float):
    """(s, R, t): scale x (0.9..1.1), rotation up to ~40 deg, translation ~0.1 units."""
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix()
    return scale * rng.uniform(0.9, 1.1), R, rng.normal(size=3) * 0.1


def ict_skin_model(n_modes: int) -> dict[str, np.ndarray]:
    """The ICT-FaceKit skin as a linear model file's arrays (read at run time, centimetres)."""
    tris, left = [], SKIN_FACES
    for line in (ICT / "generic_neutral_mesh.obj").read_text().splitlines():
        if line.startswith("f "):
            ids = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
            tris += [[ids[0], ids[i], ids[i + 1]] for i in range(1, len(ids) - 1)]
            left -= 1
            if left == 0:
                break
    faces = np.array(tris)
    used = np.unique(faces)
    remap = np.full(used.max() + 1, -1)
    remap[used] = np.arange(len(used))
    d = np.load(ICT / "ict_model.npz")
    return {
        "mean": d["neutral"][used],
        "modes": d["id_modes"][:n_modes, used],
        "faces": remap[faces],
        "landmarks": remap[[*FACE_LANDMARK_IDS, *LEFT_EAR_IDS, *RIGHT_EAR_IDS]],
    }


@pytest.mark.skipif(not ICT.is_dir(), reason="ICT-FaceKit data not available")
def test_ict_head_from_known_coefficients_is_fitted_back_within_half_a_mm():
    arrays = ict_skin_model(40)
    model = linear_model(arrays)
    rng = np.random.default_rng(0)
    w = rng.standard_normal(40)
    head_cm = arrays["mean"] + np.tensordot(w, arrays["modes"], 1)
    mm_per_unit = 200.0  # the scan in a model frame of 200 mm per unit; the model in cm
    s, R, t = random_pose(rng, 10.0 / mm_per_unit)
    target = s * head_cm @ R.T + t
    landmarks = target[arrays["landmarks"]]
    face_ids = arrays["landmarks"][:8]
    landmarks[8:12] = np.nan  # one ear covered by hair
    points, _ = sample_surface(target, arrays["faces"], 100000, 0)
    fit = fit_linear_model(model, points, None, landmarks, 40, 0.1, 1e-3)
    chamfer_mm = point_to_surface_chamfer((target, arrays["faces"]), (fit.verts, arrays["faces"]))
    chamfer_mm *= mm_per_unit
    s0, R0, t0 = similarity_procrustes(arrays["mean"][face_ids], landmarks[:8])
    start = s0 * arrays["mean"] @ R0.T + t0  # the mean head at the landmark similarity
    start_mm = point_to_surface_chamfer((target, arrays["faces"]), (start, arrays["faces"]))
    print(f"ICT fit: Chamfer {chamfer_mm:.3f} mm (start {start_mm * mm_per_unit:.2f} mm)")
    assert chamfer_mm < 0.5
    assert start_mm * mm_per_unit > 4 * chamfer_mm  # the ICP did the work, not the start
    np.testing.assert_allclose(fit.scale, s, rtol=0.02)
    assert np.abs(fit.theta - w).max() < 0.3


def analytic_model() -> dict[str, np.ndarray]:
    """A sphere with 3 modes (radial bumps at +z, +x and -y), landmarks on the +z side."""
    sphere = trimesh.creation.icosphere(subdivisions=4)
    v = np.asarray(sphere.vertices)

    def bump(direction):
        return v * 0.1 * np.exp(-np.sum((v - direction) ** 2, axis=1, keepdims=True) / 0.2)

    modes = np.stack([bump([0, 0, 1]), bump([1, 0, 0]), bump([0, -1, 0])])
    targets = [(-0.5, 0.3), (-0.2, 0.3), (0.2, 0.3), (0.5, 0.3), (0, 0), (-0.3, -0.4)]
    targets += [(0.3, -0.4), (0, -0.8)]
    ids = [int(np.argmin(np.linalg.norm(v[:, :2] - xy, axis=1) - 10 * v[:, 2])) for xy in targets]
    return {"mean": v, "modes": modes, "faces": np.asarray(sphere.faces), "landmarks": ids}


def test_analytic_model_in_other_units_and_pose_is_fitted_back():
    arrays = analytic_model()
    model = linear_model(arrays)
    rng = np.random.default_rng(1)
    w = np.array([1.5, -1.0, 2.0])
    s, R, t = random_pose(rng, 0.4)
    target = s * (arrays["mean"] + np.tensordot(w, arrays["modes"], 1)) @ R.T + t
    points, _ = sample_surface(target, arrays["faces"], 60000, 0)
    fit = fit_linear_model(model, points, None, target[arrays["landmarks"]], 40, 0.1, 1e-4)
    np.testing.assert_allclose(fit.theta, w, atol=0.1)
    np.testing.assert_allclose(fit.scale, s, rtol=0.01)
    assert np.linalg.norm(fit.verts - target, axis=1).max() < 0.01 * s


def test_linear_model_file_is_checked():
    arrays = analytic_model()
    with pytest.raises(ValueError, match="lacks array 'modes'"):
        linear_model({k: v for k, v in arrays.items() if k != "modes"})
    with pytest.raises(ValueError, match="landmarks"):
        linear_model(dict(arrays, landmarks=arrays["landmarks"][:5]))
    with pytest.raises(ValueError, match="modes"):
        linear_model(dict(arrays, modes=arrays["modes"][:, :10]))
    model = linear_model(arrays)
    assert np.all(model.color_mean == 0.5) and len(model.color_std) == 0


def test_workflow_runs_the_linear_baseline_where_a_model_file_is_configured(tmp_path):
    """A model file in evaluate.linear_model adds baseline_linear jobs and 'linear' metrics."""
    from i3dmm import io
    from tests.support.workflow import ROOT, copy_project, planned_jobs, snakemake

    copy_project(tmp_path)
    tiny = ["--configfile", str(tmp_path / "config" / "config.yaml"), str(ROOT / "tests/tiny.yaml")]
    snakemake(tmp_path, "synth", *tiny)
    io.write_npz(tmp_path / "head_model.npz", **analytic_model())
    plain = planned_jobs(tmp_path, *tiny)
    assert "baseline_linear" not in plain
    with_model = planned_jobs(
        tmp_path, *tiny, "--config", "evaluate={'linear_model': 'head_model.npz'}"
    )
    assert with_model["baseline_linear"] == 1  # one test scan
    assert with_model["metrics"] == plain["metrics"] + 1

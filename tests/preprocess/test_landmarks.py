"""Landmark lifting by ray casting, input checks, and dlib detection (optional extra)."""

import importlib.util
import json

import numpy as np
import pytest
import trimesh

from i3dmm import io
from i3dmm.contract import Camera, RawLandmarks, ScanError
from i3dmm.preprocess.landmarks import (
    DLIB68_TO_FACE,
    LandmarkConfig,
    cast_rays,
    check_face_landmarks,
    detect_face_2d,
    face_handedness,
    lift_landmarks,
    lift_pixels,
)
from i3dmm.preprocess.steps import run_lift
from i3dmm.render import look_at_camera

HAS_DLIB = (
    importlib.util.find_spec("dlib") is not None
    and importlib.util.find_spec("face_recognition_models") is not None
)


def front_camera(distance=600.0, size=400):
    return look_at_camera(
        np.array([0.0, 0.0, distance]), np.zeros(3), np.array([0.0, 1.0, 0.0]), 30.0, size, size
    )


def face_points_on(mesh, scale=1.0):
    """Eight points on front-facing triangles of ``mesh`` laid out like a face."""
    targets = (
        np.array(
            [[-45, 20], [-15, 20], [15, 20], [45, 20], [0, -20], [-25, -45], [25, -45], [0, -75]],
            dtype=float,
        )
        * scale
    )
    origins = np.concatenate([targets, np.full((8, 1), 1000.0 * scale)], axis=1)
    dirs = np.tile([0.0, 0.0, -1.0], (8, 1))
    pts, hit = cast_rays(mesh.vertices, mesh.faces, origins, dirs)
    assert hit.all()
    return pts


#: Left ear points (top, bottom, front, back) on a sphere around the origin, as unit vectors.
EAR_DIRECTIONS = np.array(
    [[0.99, 0.12, 0.0], [0.96, -0.28, 0.0], [0.98, -0.1, 0.15], [0.98, -0.1, -0.15]]
)
EAR_DIRECTIONS /= np.linalg.norm(EAR_DIRECTIONS, axis=1, keepdims=True)


def raw(face_2d=None, face_3d=None, camera=None, units="mm", radius=100.0):
    """Landmarks of a sphere of ``radius``: the left ear on it, the right one covered (None:
    both covered)."""
    ears = np.full((8, 3), np.nan)
    if radius is not None:
        ears[:4] = EAR_DIRECTIONS * radius
    return RawLandmarks(units, face_3d, face_2d, None, camera, ears)


def test_cast_rays_hits_the_sphere_at_the_analytic_point():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=100.0)
    origins = np.array([[0.0, 0.0, 500.0], [0.0, 0.0, 500.0]])
    dirs = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # the second one misses
    pts, hit = cast_rays(sphere.vertices, sphere.faces, origins, dirs)
    assert hit.tolist() == [True, False]
    assert abs(pts[0, 2] - 100.0) < 0.1 and np.isnan(pts[1]).all()


def test_lifting_projected_points_recovers_them():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=100.0)
    pts = face_points_on(sphere)
    cam = front_camera()
    lifted = lift_pixels("s", sphere.vertices, sphere.faces, cam, cam.project(pts))
    np.testing.assert_allclose(lifted, pts, atol=1e-3)


def test_lift_landmarks_converts_units_to_mm():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=10.0)  # a 20 cm head in cm
    pts = face_points_on(sphere, scale=0.1)
    cam = front_camera(distance=60.0)
    lm = lift_landmarks(
        "s",
        sphere.vertices,
        sphere.faces,
        raw(cam.project(pts), None, cam, "cm", 10.0),
        LandmarkConfig(),
    )
    np.testing.assert_allclose(lm[:8], pts * 10.0, atol=1e-3)
    assert np.isnan(lm[12:]).all() and np.allclose(lm[8:12], EAR_DIRECTIONS * 100.0)


def test_face_3d_passes_through():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    pts = face_points_on(sphere)
    lm = lift_landmarks("s", sphere.vertices, sphere.faces, raw(None, pts), LandmarkConfig())
    np.testing.assert_array_equal(lm[:8], pts)


def test_ray_missing_the_mesh_is_an_error():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    cam = front_camera()
    px = cam.project(face_points_on(sphere))
    px[4] = [0.0, 0.0]  # image corner: misses the sphere
    with pytest.raises(ScanError, match="'s7'.*nose_tip.*miss"):
        lift_landmarks("s7", sphere.vertices, sphere.faces, raw(px, None, cam), LandmarkConfig())


def test_collinear_and_scale_checks():
    cfg = LandmarkConfig()
    line = np.stack([np.linspace(-50, 50, 8), np.zeros(8), np.zeros(8)], axis=1)
    with pytest.raises(ScanError, match="collinear"):
        check_face_landmarks("s", line, cfg)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    pts = face_points_on(sphere)
    with pytest.raises(ScanError, match="wrong 'units'"):  # a mm head declared in metres
        lift_landmarks("s", sphere.vertices, sphere.faces, raw(None, pts, units="m"), cfg)
    tiny = trimesh.creation.icosphere(subdivisions=3, radius=20.0)
    with pytest.raises(ScanError, match="not a head-sized"):
        lift_landmarks("s", tiny.vertices, tiny.faces, raw(None, pts * 0.2), cfg)


def write_scan(tmp_path, doc, mesh):
    io.write_mesh(tmp_path / "mesh.ply", mesh)
    (tmp_path / "lm.json").write_text(json.dumps(doc))
    return tmp_path / "mesh.ply", tmp_path / "lm.json"


@pytest.mark.parametrize(
    "change, message",
    [
        ({"units": "inch"}, "'units' must be one of"),
        ({"face_3d": [[0, 0, 0]] * 7}, r"face_3d must have shape \(8, 3\)"),
        ({"face_3d": [[float("nan"), 0, 0]] * 8}, "NaN"),
    ],
)
def test_bad_landmark_files_name_the_scan(tmp_path, change, message):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    doc = {
        "units": "mm",
        "face_3d": face_points_on(sphere).tolist(),
        "ears_3d": {"left": None, "right": None},
    }
    doc.update(change)
    mesh_path, lm_path = write_scan(tmp_path, doc, sphere)
    with pytest.raises(ScanError, match=f"'bad'.*{message}"):
        run_lift(
            scan="bad",
            mesh_path=mesh_path,
            landmarks_path=lm_path,
            cfg=LandmarkConfig(),
            out=tmp_path / "out.json",
        )


def test_run_lift_writes_the_contract(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    pts = face_points_on(sphere)
    doc = {"units": "mm", "face_3d": pts.tolist(), "ears_3d": {"left": None, "right": None}}
    mesh_path, lm_path = write_scan(tmp_path, doc, sphere)
    run_lift(
        scan="ok",
        mesh_path=mesh_path,
        landmarks_path=lm_path,
        cfg=LandmarkConfig(),
        out=tmp_path / "out.json",
    )
    out = io.read_json(tmp_path / "out.json")
    assert out["scan"] == "ok" and out["units"] == "mm" and len(out["names"]) == 16
    assert out["landmarks"][8] == [None] * 3  # covered ears: null (NaN) rows
    np.testing.assert_allclose(np.array(out["landmarks"][:8]), pts)


def textured_quad(image, width_mm=300.0):
    """A square quad in the z = 0 plane facing +z, textured with ``image``."""
    h = width_mm / 2
    verts = np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    from PIL import Image

    visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(image))
    return trimesh.Trimesh(verts, faces, visual=visual, process=False)


@pytest.mark.skipif(not HAS_DLIB, reason="dlib / face-recognition-models not installed")
def test_dlib_detects_a_rendered_face_and_lifts_it():
    from skimage.data import astronaut

    from i3dmm.render import render_mesh

    quad = textured_quad(astronaut(), width_mm=900.0)  # the face about life size
    cam = front_camera(distance=2000.0, size=400)
    img = render_mesh(quad, cam, 400, 400, ambient=1.0).image()
    px = detect_face_2d("astro", img)
    assert px.shape == (8, 2) and len(DLIB68_TO_FACE) == 8
    assert px[0, 0] < px[1, 0] < px[2, 0] < px[3, 0]  # subject's right eye on the image left
    assert px[:4, 1].mean() < px[4, 1] < px[5:7, 1].mean() < px[7, 1]  # eyes, nose, mouth, chin
    lm = lift_landmarks(
        "astro", quad.vertices, quad.faces, raw(px, None, cam, radius=None), LandmarkConfig()
    )
    assert np.allclose(lm[:8, 2], 0.0, atol=1e-3)  # on the quad
    span = np.linalg.norm(lm[0] - lm[3])
    assert 70.0 < span < 140.0  # the face covers ~1/8 of the 900 mm quad


@pytest.mark.skipif(not HAS_DLIB, reason="dlib / face-recognition-models not installed")
def test_dlib_no_face_is_a_scan_error():
    blank = np.full((200, 200, 3), 128, dtype=np.uint8)
    with pytest.raises(ScanError, match="'empty'.*no face found"):
        detect_face_2d("empty", blank)


def test_camera_rays_round_trip():
    cam = front_camera()
    assert isinstance(cam, Camera)
    o, d = cam.rays(np.array([[199.5, 199.5]]))
    np.testing.assert_allclose(d[0], [0.0, 0.0, -1.0], atol=1e-12)


def test_unreadable_empty_and_textureless_meshes_name_the_scan(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    doc = {
        "units": "mm",
        "face_3d": face_points_on(sphere).tolist(),
        "ears_3d": {"left": None, "right": None},
    }
    (tmp_path / "lm.json").write_text(json.dumps(doc))
    cases = {
        "garbage.glb": (b"\x00\x01 not a mesh", "cannot be read|holds no triangle|empty"),
        "empty.ply": (b"ply\nformat ascii 1.0\nend_header\n", "cannot be read|empty"),
    }
    for name, (data, message) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ScanError, match=f"'{name[:-4]}'.*({message})"):
            run_lift(
                scan=name[:-4],
                mesh_path=tmp_path / name,
                landmarks_path=tmp_path / "lm.json",
                cfg=LandmarkConfig(),
                out="x",
            )
    obj = tmp_path / "tex.obj"
    (tmp_path / "tex.mtl").write_text("newmtl m\nmap_Kd missing.png\n")
    obj.write_text(
        "mtllib tex.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
        "usemtl m\nf 1/1 2/2 3/3\n"
    )
    with pytest.raises(ScanError, match="'tex'.*texture image.*does not exist"):
        run_lift(
            scan="tex",
            mesh_path=obj,
            landmarks_path=tmp_path / "lm.json",
            cfg=LandmarkConfig(),
            out=tmp_path / "out.json",
        )


MIRRORED = [3, 2, 1, 0, 4, 6, 5, 7]  # the contract's order with the subject's left/right swapped


def test_face_handedness_signs_on_a_rotated_face():
    from scipy.spatial.transform import Rotation

    from tests.support.shapes import HEAD_FACE  # x = subject's left, y up, z forward

    R = Rotation.from_euler("xyz", [20, -70, 140], degrees=True).as_matrix()
    face = HEAD_FACE @ R.T + [300.0, -20.0, 5.0]
    eye, mouth = face_handedness(face)
    assert eye > 0.9 and mouth > 0.9
    eye, mouth = face_handedness(face[MIRRORED])
    assert eye < -0.9 and mouth < -0.9
    eye, mouth = face_handedness(face * [-1.0, 1.0, 1.0])  # a mirror-image scan
    assert eye < -0.9 and mouth < -0.9
    eye, mouth = face_handedness(face, toward_viewer=R @ [0.0, 0.0, 1.0])  # the camera's side
    assert eye > 0.9 and mouth > 0.9
    flat = HEAD_FACE * [1.0, 1.0, 0.0]  # no nose, no camera: undecidable, not guessed
    assert face_handedness(flat) is None


def test_mirrored_face_landmarks_are_refused(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    pts = face_points_on(sphere)
    cfg = LandmarkConfig()
    lift_landmarks("ok", sphere.vertices, sphere.faces, raw(None, pts), cfg)
    with pytest.raises(ScanError, match="scan 'mir': face landmark order looks mirrored"):
        lift_landmarks("mir", sphere.vertices, sphere.faces, raw(None, pts[MIRRORED]), cfg)
    cam = front_camera()
    px = cam.project(pts)
    lift_landmarks("ok2", sphere.vertices, sphere.faces, raw(px, None, cam), cfg)
    with pytest.raises(ScanError, match="scan 'mir2': face landmark order looks mirrored"):
        lift_landmarks("mir2", sphere.vertices, sphere.faces, raw(px[MIRRORED], None, cam), cfg)


def test_a_camera_behind_the_head_is_told_as_such_not_as_a_mirrored_order():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    pts = face_points_on(sphere)
    behind = look_at_camera(
        np.array([0.0, 0.0, -600.0]), np.zeros(3), np.array([0.0, 1.0, 0.0]), 30.0, 400, 400
    )
    cfg = LandmarkConfig()
    with pytest.raises(ScanError, match="scan 'back': the camera faces away from the face") as e:
        lift_landmarks("back", sphere.vertices, sphere.faces, raw(None, pts, behind), cfg)
    assert "mirrored" not in str(e.value)
    # 2D landmarks lifted along a rear camera's rays land on the back of the head
    px = behind.project(pts * [1.0, 1.0, -1.0])
    with pytest.raises(ScanError, match="mirrored.*the camera sees the back of the head"):
        lift_landmarks("back2", sphere.vertices, sphere.faces, raw(px, None, behind), cfg)


def test_ear_landmarks_off_the_surface_are_refused():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=100.0)  # a 20 cm head in mm
    pts = face_points_on(sphere)
    lm = raw(None, pts)  # the left ear on the sphere, within its tessellation's 0.5 mm
    lift_landmarks("on", sphere.vertices, sphere.faces, lm, LandmarkConfig())
    ears = lm.ears_3d.copy()
    ears[:4] = EAR_DIRECTIONS * 10.0 + [0.0, 3.0, 0.0]  # given in cm, the mesh in mm
    cm = RawLandmarks("mm", pts, None, None, None, ears)
    with pytest.raises(
        ScanError, match=r"'cm': ear landmark left_ear_\w+ lies \d+\.\d mm from the mesh surface"
    ):
        lift_landmarks("cm", sphere.vertices, sphere.faces, cm, LandmarkConfig())

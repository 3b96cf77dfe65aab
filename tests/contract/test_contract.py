import math

import numpy as np
import pytest

from i3dmm.contract import (
    ALL_LANDMARKS,
    Camera,
    ScanError,
    color_hairstyle,
    parse_landmarks,
)


def _camera():
    K = [[800.0, 0, 256], [0, 800.0, 256], [0, 0, 1]]
    return {"K": K, "R": np.eye(3).tolist(), "t": [0.0, 0.0, 500.0]}


def _doc(**kw):
    doc = {
        "units": "mm",
        "face_3d": np.arange(24.0).reshape(8, 3).tolist(),
        "ears_3d": {"left": np.ones((4, 3)).tolist(), "right": None},
    }
    doc.update(kw)
    return doc


def test_landmark_names():
    assert len(ALL_LANDMARKS) == 16 and len(set(ALL_LANDMARKS)) == 16


def test_colour_hairstyle():
    assert [color_hairstyle(h) for h in ("short", "long", "cap1", "cap2")] == [
        "nocap",
        "nocap",
        "cap1",
        "cap2",
    ]
    with pytest.raises(ValueError, match="hairstyle"):
        color_hairstyle("mohawk")


def test_parse_face_3d_and_covered_ear():
    lm = parse_landmarks("s0", _doc())
    assert lm.face_3d.shape == (8, 3) and lm.face_2d is None
    assert lm.ears_3d.shape == (8, 3)
    assert np.all(lm.ears_3d[:4] == 1) and np.all(np.isnan(lm.ears_3d[4:]))
    assert lm.mm_per_unit == 1.0


def test_parse_face_2d_needs_camera():
    doc = _doc(face_3d=None, face_2d=np.zeros((8, 2)).tolist())
    with pytest.raises(ScanError, match="s1.*image"):
        parse_landmarks("s1", doc)
    doc.update(image="front.png", camera=_camera())
    lm = parse_landmarks("s1", doc)
    assert lm.face_2d.shape == (8, 2) and lm.camera is not None


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"units": "inch"}, "units"),
        ({"face_3d": np.zeros((7, 3)).tolist()}, r"shape \(8, 3\)"),
        ({"face_3d": [[math.nan] * 3] * 8}, "NaN"),
        ({"ears_3d": {"left": None}}, "ears_3d"),
    ],
)
def test_bad_landmarks_name_scan_and_problem(change, message):
    with pytest.raises(ScanError, match=message) as info:
        parse_landmarks("bad_scan", _doc(**change))
    assert "bad_scan" in str(info.value)


def test_camera_projection_and_rays_agree():
    cam = Camera(**{k: np.asarray(v, float) for k, v in _camera().items()})
    pts = np.array([[10.0, -20.0, 30.0], [0.0, 0.0, 0.0], [-50.0, 40.0, -80.0]])
    px = cam.project(pts)
    origins, dirs = cam.rays(px)
    # each point lies on its pixel's ray
    v = pts - origins
    along = np.sum(v * dirs, axis=1, keepdims=True)
    np.testing.assert_allclose(origins + along * dirs, pts, atol=1e-9)
    np.testing.assert_allclose(px[1], [256, 256])


def test_nan_points():
    from i3dmm.contract import nan_points

    out = nan_points([[1, 2, 3], None, [None, 1, 2]])
    assert out.shape == (3, 3) and np.isnan(out[1]).all() and np.isnan(out[2, 0])
    with pytest.raises(ValueError, match="3-vectors"):
        nan_points([[1, 2]])


@pytest.mark.parametrize(
    ("K", "message"),
    [
        ([[0.0, 0, 256], [0, 0.0, 256], [0, 0, 1]], "camera.K is singular.*fx = 0"),
        ([[800.0, 0, 256], [0, 800.0, 256], [0, 0, 0]], r"camera.K must have the form"),
        ([[800.0, 0, 256], [0, -800.0, 256], [0, 0, 1]], "camera.K is singular.*fy = -800"),
    ],
)
def test_implausible_camera_K_names_scan_and_field(K, message):
    cam = dict(_camera(), K=K)
    doc = _doc(face_3d=None, face_2d=np.zeros((8, 2)).tolist(), image="f.png", camera=cam)
    with pytest.raises(ScanError, match=f"scan 'cam_scan': {message}"):
        parse_landmarks("cam_scan", doc)


def test_string_coordinates_are_refused():
    face = np.arange(24.0).reshape(8, 3).tolist()
    face[2][1] = "512.44"
    with pytest.raises(
        ScanError, match="scan 'str_scan': face_3d must hold numbers, not str '512.44'"
    ):
        parse_landmarks("str_scan", _doc(face_3d=face))
    with pytest.raises(
        ScanError, match="scan 'str_scan': ears_3d.left must hold numbers, not str '1'"
    ):
        parse_landmarks("str_scan", _doc(ears_3d={"left": [["1", 2, 3]] * 4, "right": None}))

"""Head cropping with the paper's landmark plane."""

from dataclasses import replace

import numpy as np
import pytest

from i3dmm.contract import ScanError
from i3dmm.geometry.pieces import face_pieces
from i3dmm.geometry.transforms import apply, rigid
from i3dmm.preprocess.crop import CropConfig, crop_bust, crop_head, crop_plane
from tests.support.shapes import HEAD_FACE, head_mesh


def test_crop_plane_matches_the_paper_definition():
    point, normal = crop_plane(HEAD_FACE)
    v = HEAD_FACE[4] - HEAD_FACE[:4].mean(axis=0)
    np.testing.assert_allclose(point, HEAD_FACE[7] + v / 2)
    np.testing.assert_allclose(normal, v / np.linalg.norm(v))
    assert np.all((HEAD_FACE - point) @ normal < 0)  # face landmarks on the kept side


def test_crop_drops_shoulders_and_debris_and_keeps_colours():
    v, f = head_mesh()
    # a tiny debris triangle floating next to the head
    debris = np.array([[200.0, 0.0, 0.0], [201.0, 0.0, 0.0], [200.0, 1.0, 0.0]])
    f = np.concatenate([f, [[len(v), len(v) + 1, len(v) + 2]]])
    v = np.concatenate([v, debris])
    colors = np.zeros((len(v), 3), dtype=np.uint8)
    colors[:, 0] = np.clip(v[:, 1] + 128, 0, 255).astype(np.uint8)  # colour encodes height
    # pose the scan somewhere else: the crop must not care
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T = rigid(R, [10.0, 20.0, 30.0])
    cv, cf, cc = crop_head("s", apply(T, v), f, colors, apply(T, HEAD_FACE), CropConfig())
    back = apply(np.linalg.inv(T), cv)
    assert back[:, 1].min() > -250.0  # no shoulder vertex left
    assert back[:, 1].max() > 100.0  # the top of the head is kept
    assert not np.any(back[:, 0] > 150.0)  # debris dropped
    point, normal = crop_plane(HEAD_FACE)
    assert np.all((back - point) @ normal < 0)
    np.testing.assert_array_equal(cc[:, 0], np.clip(back[:, 1] + 128, 0, 255).astype(np.uint8))
    assert len(np.unique(face_pieces(cf, len(cv)))) == 1


def test_crop_errors_name_the_scan():
    v, f = head_mesh()
    c = np.zeros((len(v), 3), dtype=np.uint8)
    with pytest.raises(ScanError, match="'s1'.*vertices left"):
        crop_head("s1", v, f, c, HEAD_FACE, CropConfig(min_vertices=10**6))
    with pytest.raises(ScanError, match="'s2'.*no triangles"):
        crop_head("s2", v, np.zeros((0, 3), int), c, HEAD_FACE, CropConfig())


def test_crop_config_is_checked():
    with pytest.raises(ValueError, match="min_piece_fraction"):
        CropConfig(min_piece_fraction=0.0).check()


def short_neck_bust():
    """The head of tests.support.shapes on a short neck (radius 55 mm) with shoulders widening
    from 35 mm under the chin (y = -110) to 400 mm across, below the paper's plane at the
    front but far above it behind the neck."""
    from tests.support.shapes import head_radius, revolution

    def radius(y):
        return head_radius(y) if y > -110 else min(55.0 + 4.0 * (-110.0 - y), 200.0)

    return revolution(radius, np.linspace(105.0, -250.0, 180), n_around=96)


@pytest.mark.parametrize("pitch", [-15.0, 0.0, 15.0])
def test_short_neck_keeps_head_and_neck_only_also_with_the_head_tilted(pitch):
    from scipy.spatial.transform import Rotation

    v, f = short_neck_bust()
    # tilt the head (its landmarks) forward or back about the top of the neck
    pivot = np.array([0.0, -90.0, 0.0])
    R = Rotation.from_euler("x", pitch, degrees=True).as_matrix()
    face = (HEAD_FACE - pivot) @ R.T + pivot
    point, normal = crop_plane(face)
    assert np.any(
        ((v - point) @ normal < 0) & (np.hypot(v[:, 0], v[:, 2]) > 150)
    )  # the plane alone keeps shoulders
    c = np.zeros((len(v), 3), np.uint8)
    cv, cf, _, cut = crop_bust("s", v, f, c, face, CropConfig())
    r = np.hypot(cv[:, 0], cv[:, 2])
    below = cv[:, 1] < -110.0
    assert cut is not None and cv[:, 1].max() > 100.0
    assert (r[below] < 1.2 * 55.0).all()  # nothing of the shoulders, only the neck (if any)

    # the front of the neck is kept down to the plane
    def neck_front(p):
        return p[(np.abs(p[:, 0]) < 10.0) & (p[:, 2] > 45.0) & (np.hypot(p[:, 0], p[:, 2]) < 56.0)]

    by_plane = neck_front(v)[(neck_front(v) - point) @ normal < 0]
    assert np.isclose(neck_front(cv)[:, 1].min(), by_plane[:, 1].min())


def test_below_is_the_depth_along_the_head_up_axis():
    from i3dmm.preprocess.crop import below_chin, below_eyes, head_frame

    _, up, fwd = head_frame(HEAD_FACE)
    chin, eyes = HEAD_FACE[7], HEAD_FACE[:4].mean(axis=0)
    p = np.array([chin, chin + 30.0 * up, chin - 20.0 * up + 50.0 * fwd])
    np.testing.assert_allclose(below_chin(p, HEAD_FACE), [0.0, -30.0, 20.0], atol=1e-9)
    np.testing.assert_allclose(
        below_eyes(p, HEAD_FACE) - below_chin(p, HEAD_FACE), (eyes - chin) @ up, atol=1e-9
    )
    assert (eyes - chin) @ up > 50.0


@pytest.mark.parametrize("pitch", [-15.0, 15.0])
def test_neck_end_ends_every_head_at_one_depth_below_the_eyes(pitch):
    """The end cut is flat in the head's frame, in mm whatever the mesh unit, with the head
    tilted on its neck either way, and with or without the neck cut."""
    from scipy.spatial.transform import Rotation

    from i3dmm.preprocess.crop import below_eyes

    v, f = short_neck_bust()
    pivot = np.array([0.0, -90.0, 0.0])
    R = Rotation.from_euler("x", pitch, degrees=True).as_matrix()
    face = (HEAD_FACE - pivot) @ R.T + pivot
    end_mm = float(below_eyes(face[7:8], face)[0]) + 30.0  # 30 mm below the chin
    c = np.zeros((len(v), 3), np.uint8)
    unit_mm = 2.0  # mesh units of 2 mm
    for neck in (True, False):
        cfg = CropConfig(neck_cut=neck)
        free = crop_bust("s", v / unit_mm, f, c, face / unit_mm, cfg, unit_mm)[0]
        end = crop_bust(
            "s", v / unit_mm, f, c, face / unit_mm, replace(cfg, neck_end_mm=end_mm), unit_mm
        )[0]
        assert below_eyes(free, face / unit_mm).max() * unit_mm > end_mm + 10.0  # further without
        depth = below_eyes(end, face / unit_mm) * unit_mm
        # nothing below the end, and the kept faces reach it (rings are about 2 mm apart)
        assert depth.max() <= end_mm and depth.max() > end_mm - 4.0
        assert end[:, 1].max() * unit_mm > 100.0  # the head is kept
    with pytest.raises(ValueError, match="neck_end_mm"):
        CropConfig(neck_end_mm=0.0).check()

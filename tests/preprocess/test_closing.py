"""Hole closing, repair and normalisation on analytic shapes."""

import numpy as np
import pytest
import trimesh

from i3dmm.contract import ScanError
from i3dmm.geometry.pieces import submesh
from i3dmm.geometry.transforms import rigid
from i3dmm.preprocess.closing import (
    CloseConfig,
    boundary_loops,
    close_head,
    close_neck,
    ear_clip,
    merge_duplicates,
    normalise,
    repair,
)
from i3dmm.preprocess.crop import CropConfig, crop_head
from tests.support import ROOT
from tests.support.shapes import HEAD_FACE, head_mesh, revolution


def tilted_cylinder(radius=50.0, n=48):
    """Top-capped cylinder (y in [-100, 100]) cut at the bottom by a tilted plane."""
    v, f = revolution(lambda y: radius, np.linspace(100.0, -100.0, 81), n_around=n)
    inside = v[:, 1] - 0.5 * v[:, 2] > -60.0  # plane rising towards +z
    keep = inside[f].all(axis=1)
    return submesh(v, f, np.full((len(v), 3), 100, np.uint8), keep)


def test_boundary_loops_of_an_open_cylinder():
    v, f, _ = tilted_cylinder()
    loops = boundary_loops(f)
    assert len(loops) == 1 and len(loops[0]) >= 48  # a staircase around 48 sections
    # loop order follows the faces' directed edges
    directed = {tuple(e) for e in np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])}
    lp = loops[0]
    assert all((int(a), int(b)) in directed for a, b in zip(lp, np.roll(lp, -1), strict=True))


def test_ear_clip_triangulates_a_concave_polygon():
    poly = np.array([[0, 0], [4, 0], [4, 4], [2, 1], [0, 4]], dtype=float)  # a notch
    tris = ear_clip(poly)
    assert tris.shape == (3, 3)
    area = sum(0.5 * abs(np.cross(poly[b] - poly[a], poly[c] - poly[a])) for a, b, c in tris)
    assert np.isclose(area, 16.0 - 0.5 * 4 * 3)


def test_closing_extrudes_to_min_y_and_gives_the_prism_volume():
    v, f, c = tilted_cylinder()
    y_low = v[:, 1].min()
    cv, cf, cc = close_neck(v, f, c, CloseConfig(patch_drop_mm=0.5))
    mesh = repair(cv, cf, cc)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert np.isclose(mesh.vertices[:, 1].min(), y_low - 0.5)
    n, r = 48, 50.0
    polygon = 0.5 * n * r**2 * np.sin(2 * np.pi / n)
    assert np.isclose(mesh.volume, polygon * (100.0 - (y_low - 0.5)), rtol=1e-6)
    # the patch takes its colour from the boundary
    assert np.all(np.asarray(mesh.visual.vertex_colors)[:, :3] == 100)


def test_small_holes_are_closed_too():
    v, f, c = tilted_cylinder()
    centre = 40 * 48 + 7  # a vertex in the middle of the side
    f = f[~np.any(f == centre, axis=1)]  # punch a hole: drop its six triangles
    assert len(boundary_loops(f)) == 2
    mesh = repair(*close_neck(v, f, c, CloseConfig()))
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0


def test_pinched_boundary_is_split_into_loops():
    v, f, c = tilted_cylinder()
    f = f[5:]  # five top triangles that touch only at vertices
    loops = boundary_loops(f)
    neck = len(boundary_loops(tilted_cylinder()[1])[0])
    assert sum(len(lp) for lp in loops) == 15 + neck  # every boundary edge once
    assert all(len(np.unique(lp)) == len(lp) for lp in loops)  # simple loops
    mesh = repair(*close_neck(v, f, c, CloseConfig()))
    assert mesh.is_watertight and mesh.volume > 0


def test_inverted_input_comes_out_outward():
    v, f, c = tilted_cylinder()
    mesh = repair(*close_neck(v, f[:, ::-1], c, CloseConfig()))
    assert mesh.is_watertight and mesh.volume > 0


def test_merge_duplicates_reconnects_texture_seams():
    v, f, c = tilted_cylinder()
    # split one vertex into a copy used by half of its faces (like an OBJ UV seam)
    target = f[0, 0]
    uses = np.argwhere(f == target)
    v2 = np.concatenate([v, v[target : target + 1]])
    c2 = np.concatenate([c, c[target : target + 1]])
    f2 = f.copy()
    for fi, k in uses[: len(uses) // 2]:
        f2[fi, k] = len(v)
    assert len(boundary_loops(f2)) >= 1
    mv, mf, _ = merge_duplicates(v2, f2, c2, tol=1e-6)
    assert len(mv) == len(v) and len(boundary_loops(mf)) == 1


def test_close_head_end_to_end_watertight_in_unit_cube():
    v, f = head_mesh()
    c = np.full((len(v), 3), 200, np.uint8)
    cv, cf, cc = crop_head("h", v, f, c, HEAD_FACE, CropConfig())
    M = rigid(np.eye(3), [0.0, 0.0, -20.0])
    mesh, raw_to_model = close_head("h", cv, cf, cc, M, 200.0, CloseConfig())
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert np.abs(mesh.vertices).max() <= 1.0
    np.testing.assert_allclose(raw_to_model[:3, :3], np.eye(3) / 200.0)
    # the mesh is the cropped head mapped by raw_to_model (plus the new patch vertices)
    mapped = cv @ raw_to_model[:3, :3].T + raw_to_model[:3, 3]
    d = trimesh.proximity.ProximityQuery(mesh).signed_distance(mapped[::50])
    assert np.abs(d).max() < 1e-6


def test_head_that_does_not_fit_the_cube_is_an_error():
    with pytest.raises(ScanError, match="'big'.*unit cube"):
        normalise("big", np.array([[0.0, 0.0, 300.0]]), 200.0)


@pytest.mark.parametrize("config", ["config.yaml", "paper.yaml"])
def test_test_heads_20_percent_larger_than_every_training_head_fit_the_cube(config):

    from i3dmm.config import load_yaml
    from i3dmm.preprocess.align import AlignConfig, dataset_scale
    from i3dmm.settings import stage_configs

    margin = stage_configs(load_yaml(ROOT / "config" / config))["preprocess"].align.cube_margin
    cfg = AlignConfig(cube_margin=margin)
    v, f = head_mesh()
    v = v - v.mean(axis=0)
    for reach in (150.0, 181.0, 203.7):  # the largest training head's max |coordinate| (mm)
        head = v * reach / np.abs(v).max()
        mpu = dataset_scale(reach, cfg)
        for axis in range(3):  # 20% larger along any one axis, or along all of them
            larger = head.copy()
            larger[:, axis] *= 1.2
            assert np.abs(normalise("t", larger, mpu)).max() <= 1.0
        assert np.abs(normalise("t", head * 1.2, mpu)).max() <= 1.0
        with pytest.raises(ScanError, match="'t'.*unit cube.*cube_margin"):
            normalise("t", head * 1.3, mpu)


def crown_open_cup():
    """A surface of revolution open at both ends (y in [-100, 100]), radius 40 mm at the
    bottom (the neck: 251 mm around) and 90 mm at the top (a crown the scanner did not see:
    565 mm around, the longest opening)."""
    v, f = revolution(lambda y: 65.0 + 0.25 * y, np.linspace(100.0, -100.0, 41), 48, False)
    return v, f, np.full((len(v), 3), 100, np.uint8)


def test_the_neck_is_the_opening_below_the_chin_not_the_longest():
    from i3dmm.preprocess.closing import close_loops

    v, f, c = crown_open_cup()
    cfg = CloseConfig(max_hole_mm=600.0)
    cv, cf, cc, necks, holes = close_loops("cup", v, f, c, cfg, chin_y=0.0)
    assert necks == 1 and len(holes) == 1 and holes[0] > 500  # the crown filled as a hole
    mesh = repair(cv, cf, cc)
    assert mesh.is_watertight and mesh.volume > 0
    assert mesh.vertices[:, 1].max() <= 100.0 + 1e-9  # no wall extruded from the crown
    assert np.isclose(mesh.vertices[:, 1].min(), -100.5)  # the neck's wall and patch
    frustum = np.pi * 200.0 / 3 * (40.0**2 + 40.0 * 90.0 + 90.0**2)
    assert mesh.volume == pytest.approx(frustum, rel=0.02)
    # the whole closing with the chin landmark (raw frame = canonical mm here)
    from i3dmm.preprocess.closing import close_head_report

    _, _, rep = close_head_report("cup", v, f, c, np.eye(4), 1000.0, cfg, chin=np.zeros(3))
    assert rep.neck_openings == 1 and rep.self_intersecting_faces == 0


def test_a_crown_opening_too_large_to_fill_names_the_scan_and_the_place():
    from i3dmm.preprocess.closing import close_loops

    v, f, c = crown_open_cup()
    with pytest.raises(ScanError, match=r"'cup'.*hole of 5\d\d mm perimeter.*\+100 mm above the "
                       r"chin.*not the neck.*max_hole_mm = 250"):  # fmt: skip
        close_loops("cup", v, f, c, CloseConfig(), chin_y=0.0)


def test_a_test_head_larger_than_the_cube_is_kept_with_its_outside_share():
    from i3dmm.preprocess.closing import close_head_report

    v, f = head_mesh()
    c = np.full((len(v), 3), 200, np.uint8)
    cv, cf, cc = crop_head("h", v, f, c, HEAD_FACE, CropConfig())
    M = rigid(np.eye(3), [0.0, 0.0, -20.0])
    reach = float(np.abs(close_head("h", cv, cf, cc, M, 400.0, CloseConfig())[0].vertices).max())
    mpu = 400.0 * reach / 1.01  # the head reaches 1% beyond the cube
    with pytest.raises(ScanError, match="'h'.*unit cube"):  # a training head must fit
        close_head_report("h", cv, cf, cc, M, mpu, CloseConfig())
    # its flat neck patch is the lowest point: all of it leaves the cube
    loose = CloseConfig(max_outside_share=0.2)
    mesh, _, rep = close_head_report("h", cv, cf, cc, M, mpu, loose, test_scan=True)
    assert np.abs(mesh.vertices).max() == pytest.approx(1.01)
    assert 0 < rep.outside_share < 0.2 and "outside the cube" in rep.summary()
    strict = CloseConfig(max_outside_share=rep.outside_share / 2)
    with pytest.raises(ScanError, match=r"'h': \d+\.\d% of the head's surface lies outside"):
        close_head_report("h", cv, cf, cc, M, mpu, strict, test_scan=True)


def test_samples_outside_the_cube_are_left_out():
    from i3dmm.sampling.scan import inside_cube

    points = np.array([[0.0, 0.0, 0.0], [0.0, 1.2, 0.0], [-0.9, 0.5, 0.99]], np.float32)
    samples = {"points": points, "sdf": np.arange(3.0), "landmarks": np.zeros((16, 3))}
    kept, dropped = inside_cube(samples)
    assert (
        dropped == 1 and kept["sdf"].tolist() == [0.0, 2.0] and kept["landmarks"].shape == (16, 3)
    )

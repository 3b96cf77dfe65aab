"""Mesh repair before closing: one small mesh per defect class, each closed to a watertight,
consistently wound head (or a ScanError naming the scan and the defect)."""

import numpy as np
import pytest
import trimesh

from i3dmm.contract import ScanError
from i3dmm.preprocess.closing import CloseConfig, boundary_loops, close_head_report

GREY = 150


def open_head(n_around: int = 40):
    """A capsule-like 'head' (mm, y up): a sphere of radius 80 on a neck of radius 45 that is
    open at y = -120. Returns vertices (V, 3), faces (F, 3) (outward), colours (V, 3)."""
    from tests.support.shapes import revolution

    def radius(y):
        if y > -20:
            return max(80.0 * np.sqrt(max(1.0 - ((y - 40) / 80.0) ** 2, 0.0)), 1.0)
        return 45.0

    v, f = revolution(radius, np.linspace(119.0, -120.0, 60), n_around=n_around)
    return v, f, np.full((len(v), 3), GREY, np.uint8)


def close(v, f, c, cfg=None, scan="s"):
    mesh, _, rep = close_head_report(scan, v, f, c, np.eye(4), 1000.0, cfg or CloseConfig())
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    return mesh, rep


def test_a_clean_open_head_needs_only_its_neck_capped():
    v, f, c = open_head()
    mesh, rep = close(v, f, c)
    assert rep.neck_openings == 1 and rep.holes_closed == []
    assert rep.duplicate_faces == rep.degenerate_faces == rep.pieces_dropped == 0
    assert rep.non_manifold_edges == rep.non_manifold_vertices == 0 and not rep.winding_fixed


def test_non_manifold_edge_is_repaired():
    v, f, c = open_head()
    a, b = f[100, 0], f[100, 1]
    # a fin: a third face on the edge (a, b), to a vertex off the surface
    v2 = np.concatenate([v, [v[a] + [0.0, 0.0, 30.0]]])
    f2 = np.concatenate([f, [[a, b, len(v)]]])
    c2 = np.concatenate([c, c[:1]])
    mesh, rep = close(v2, f2, c2)
    assert rep.non_manifold_edges >= 1


def test_non_manifold_vertex_is_split_and_the_loose_fan_dropped():
    v, f, c = open_head()
    tip = f[200, 0]
    # a small triangle touching the head at one vertex only (a bow tie)
    extra = v[tip] + np.array([[0.0, 0.0, 20.0], [0.0, 10.0, 20.0]])
    v2 = np.concatenate([v, extra])
    f2 = np.concatenate([f, [[tip, len(v), len(v) + 1]]])
    c2 = np.concatenate([c, c[:2]])
    mesh, rep = close(v2, f2, c2)
    assert rep.non_manifold_vertices >= 1 and rep.pieces_dropped >= 1
    assert not np.any(np.isclose(mesh.vertices, extra[1]).all(axis=1))


def test_duplicate_and_degenerate_faces_are_dropped():
    v, f, c = open_head()
    dup = f[10:15]
    a, b = f[0, 0], f[0, 1]
    # a face with a repeated vertex and a zero-area face on three distinct collinear vertices
    v2 = np.concatenate([v, [(v[a] + v[b]) / 2]])
    c2 = np.concatenate([c, c[:1]])
    degenerate = [[a, a, b], [a, b, len(v)]]
    mesh, rep = close(v2, np.concatenate([f, dup, dup[:, [1, 2, 0]], degenerate]), c2)
    assert rep.duplicate_faces == 10 and rep.degenerate_faces == 2
    assert len(mesh.faces) == len(close(v, f, c)[0].faces)


def test_flipped_patch_is_rewound():
    v, f, c = open_head()
    f2 = f.copy()
    f2[300:340] = f2[300:340, ::-1]
    assert not trimesh.Trimesh(v, f2, process=False).is_winding_consistent
    mesh, rep = close(v, f2, c)
    assert rep.winding_fixed


def test_floaters_near_the_head_are_dropped():
    v, f, c = open_head()
    blob = trimesh.creation.icosphere(1, radius=3.0)
    v2 = np.concatenate([v, blob.vertices + [95.0, 40.0, 0.0]])  # 15 mm off the skull
    f2 = np.concatenate([f, blob.faces + len(v)])
    c2 = np.concatenate([c, np.zeros((len(blob.vertices), 3), np.uint8)])
    mesh, rep = close(v2, f2, c2)
    assert rep.pieces_dropped == 1 and mesh.vertices[:, 0].max() < 85.0


def _punch(v, f, centre, radius):
    """Drop the faces with a vertex within ``radius`` of ``centre``: a hole."""
    near = np.linalg.norm(v - centre, axis=1) < radius
    return f[~near[f].any(axis=1)]


def test_small_holes_are_filled_up_to_the_configured_size():
    v, f, c = open_head()
    # nostril-like and ear-canal-like holes, and one at the top (where a rig sees nothing)
    for centre, r in (
        ([0.0, 40.0, 80.0], 8.0),
        ([80.0, 40.0, 0.0], 6.0),
        ([0.0, 120.0, 0.0], 15.0),
    ):
        f = _punch(v, f, np.array(centre), r)
    assert len(boundary_loops(f)) == 4
    mesh, rep = close(v, f, c)
    assert rep.neck_openings == 1 and len(rep.holes_closed) == 3
    assert max(rep.holes_closed) < CloseConfig().max_hole_mm
    # the filled holes take the boundary's colour (no new colour appears)
    assert np.all(np.asarray(mesh.visual.vertex_colors)[:, :3] == GREY)


def test_a_hole_larger_than_the_limit_names_the_scan_and_the_hole():
    v, f, c = open_head()
    f = _punch(v, f, np.array([0.0, 60.0, 80.0]), 30.0)
    with pytest.raises(ScanError, match=r"'big_hole'.*hole of \d+ mm perimeter.*max_hole_mm"):
        close_head_report("big_hole", v, f, c, np.eye(4), 1000.0, CloseConfig(max_hole_mm=100.0))


def test_a_head_already_closed_at_the_neck_is_kept():
    v, f, c = open_head()
    closed, _ = close(v, f, c)
    colors = np.asarray(closed.visual.vertex_colors)[:, :3]
    again, rep = close(closed.vertices * 1000.0, closed.faces, colors)
    assert rep.neck_openings == 0 and rep.holes_closed == []
    assert np.isclose(again.volume, closed.volume)


def _two_tubes_mesh():
    """Marching-cubes head (a ball) with a neck and a hair strand both hanging below and
    cut open at y = -100: two openings at the bottom, one connected surface."""
    from skimage.measure import marching_cubes

    step = 3.0
    ax = np.arange(-120.0, 120.0 + step, step)
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    ball = np.sqrt(x**2 + (y - 30) ** 2 + z**2) - 75.0
    neck = np.maximum(np.sqrt(x**2 + z**2) - 40.0, y - 30)
    strand = np.maximum(np.sqrt((x - 62.0) ** 2 + (z + 20.0) ** 2) - 10.0, y - 30)
    sdf = np.minimum(np.minimum(ball, neck), strand)
    verts, faces, _, _ = marching_cubes(sdf, 0.0, spacing=(step, step, step))
    verts += ax[0]
    mesh = trimesh.Trimesh(verts, faces[:, ::-1], process=True)
    keep = (mesh.vertices[mesh.faces][:, :, 1] > -100.0).all(axis=1)
    mesh.update_faces(keep)
    mesh.remove_unreferenced_vertices()
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def test_several_openings_at_the_neck_each_get_a_wall_and_patch():
    mesh = _two_tubes_mesh()
    assert len(boundary_loops(mesh.faces)) == 2
    c = np.full((len(mesh.vertices), 3), GREY, np.uint8)
    closed, rep = close(mesh.vertices, mesh.faces, c, CloseConfig(max_hole_mm=50.0))
    assert rep.neck_openings == 2
    low = closed.vertices[:, 1] * 1000.0 < mesh.vertices[:, 1].min()  # the patches' vertices
    strand = closed.vertices[low, 0] * 1000.0 > 45.0
    assert strand.any() and (~strand).any()  # one patch under the neck, one under the strand


def test_self_intersections_after_closing_are_counted_and_reported(caplog):
    from i3dmm.preprocess.repair import report_self_intersections

    a = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
    b = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
    b.vertices += [60.0, 0.0, 0.0]  # two heads through each other
    both = trimesh.util.concatenate([a, b])
    with caplog.at_level("WARNING"):
        n = report_self_intersections("x", both.vertices, both.faces)
    assert 0 < n < len(both.faces) // 2
    assert "x:" in caplog.text and "intersect others, around [30.0" in caplog.text
    assert report_self_intersections("y", a.vertices, a.faces) == 0

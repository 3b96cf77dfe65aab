"""Raw-vertex correspondence against exact truth: a perfect deformation scores 0, the rigid
baseline does not, the truth lands inside the target's triangles."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from i3dmm.inference.raw_correspond import RawFrame, raw_errors, true_counterparts


def _frame(verts, faces, ref, template, mm=100.0, mask=None):
    mask = np.ones(len(verts), bool) if mask is None else mask
    return RawFrame(verts, faces, ref, template, mask, mm)


def test_perfect_deformation_scores_zero_and_the_rigid_baseline_does_not():
    s = trimesh.creation.icosphere(3, 0.5)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    template = v * 100.0  # mm on the "template"
    rot = trimesh.transformations.rotation_matrix(0.2, [0, 1, 0])[:3, :3]
    vb = v @ rot.T  # scan B: the same head turned by 0.2 rad, vertex k still template k
    a = _frame(v, f, v, template)
    b = _frame(vb, f, vb @ rot, template)  # the deformation undoes the turn exactly
    err = raw_errors(a, b)
    assert len(err) == len(v) and err.max() < 1e-3
    rigid = raw_errors(a, b, rigid=True)
    # closest point after a 0.2 rad turn about y on a 50 mm sphere: off by up to 50 x 0.2 mm
    assert np.median(rigid) > 2.0 and rigid.max() < 10.5
    wrong = _frame(vb, f, vb, template)  # a "deformation" that does nothing = rigid
    np.testing.assert_allclose(raw_errors(a, wrong), rigid)


def test_true_counterparts_carry_barycentric_coordinates_to_the_target():
    s = trimesh.creation.icosphere(2, 1.0)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    target = _frame(v * 2.0 + 1.0, f, v, v * 10.0)  # target frame: scaled and shifted
    centroids = v[f[:5]].mean(axis=1) * 10.0  # template points at triangle centroids
    pts, gap = true_counterparts(centroids, target)
    np.testing.assert_allclose(pts, (v[f[:5]] * 2.0 + 1.0).mean(axis=1), atol=1e-5)
    assert gap.max() < 1e-4


def test_vertices_without_truth_or_counterpart_are_left_out():
    s = trimesh.creation.icosphere(2, 0.5)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    template = v * 100.0
    template_a = template.copy()
    template_a[:10] = np.nan  # debris: no truth
    template_a[10:20] += 50.0  # 50 mm off the target's truth surface: no counterpart
    a = _frame(v, f, v, template_a)
    b = _frame(v, f, v, template)
    assert len(raw_errors(a, b, max_template_gap_mm=5.0)) == len(v) - 20
    with pytest.raises(ValueError, match="max_template_gap_mm"):
        raw_errors(a, b, max_template_gap_mm=0.0)

"""Correspondence on raw scan vertices against their exact truth (ours; the supplementary
evaluates fit vertices, :mod:`i3dmm.inference.correspond`).

Every raw vertex of a synthetic scan knows its template point (the generator's truth, e.g. an
ICT-FaceKit vertex id). A raw vertex ``p`` of scan A maps to the reference as
``p + DeformNet(p, z_A)``; its predicted counterpart on scan B is the closest point of B's raw
surface mapped to the reference (B's vertices at ``q + DeformNet(q, z_B)``, its triangles),
carried back to B's frame with the same barycentric coordinates. The true counterpart is where
A's template point lies on B: the closest point of B's mesh in template space, carried to B's
frame the same way (exact up to B's triangles being flat). The error is the distance between
the two in B's frame (mm). The same with the vertices' own positions instead of reference
points is the rigid nearest-point baseline (the closest point of B's surface). Matching to
surface points, not to B's vertices, leaves no floor of half a vertex spacing. Raw vertices
need no extraction, so training scans (their trained codes) and test fits are measured the
same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from i3dmm.geometry.nearest import as_points


def closest_on_mesh(query: np.ndarray, verts: np.ndarray, faces: np.ndarray):
    """Closest points of a triangle mesh: ``query`` (K, 3), ``verts`` (R, 3), ``faces`` (T, 3)
    -> (triangle ids (K,), barycentric coordinates (K, 3), distances (K,))."""
    from i3dmm.geometry.open3d_import import open3d

    o3d = open3d()

    query, verts = as_points("query", query), as_points("verts", verts)
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"faces must be a non-empty (T, 3) array, got {faces.shape}")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(verts.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32))
    )
    ans = scene.compute_closest_points(o3d.core.Tensor(query.astype(np.float32)))
    tri = ans["primitive_ids"].numpy().astype(np.int64)
    uv = ans["primitive_uvs"].numpy().astype(np.float64)
    bary = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
    dist = np.linalg.norm(ans["points"].numpy().astype(np.float64) - query, axis=1)
    return tri, bary, dist


def check_frame(frame) -> None:
    """Shapes of a prepared frame (:class:`RawFrame`, :class:`i3dmm.inference.correspond.FitFrame`):
    ``ref`` and ``template`` (n, 3) and ``mask`` (n,) for its n ``verts``, ``mm_per_unit`` > 0."""
    kind, n = type(frame).__name__, len(frame.verts)
    for name in ("ref", "template"):
        if np.asarray(getattr(frame, name)).shape != (n, 3):
            raise ValueError(f"{kind}.{name} must be ({n}, 3)")
    if np.asarray(frame.mask).shape != (n,):
        raise ValueError(f"{kind}.mask must be ({n},)")
    if frame.exact is not None and np.asarray(frame.exact).shape != (n,):
        raise ValueError(f"{kind}.exact must be ({n},) or None")
    if not frame.mm_per_unit > 0:
        raise ValueError(f"{kind}.mm_per_unit must be > 0")


@dataclass(frozen=True)
class RawFrame:
    """One raw scan prepared for the evaluation: ``verts`` (R, 3) raw vertices (model frame),
    ``faces`` (T, 3), ``ref`` (R, 3) their reference points, ``template`` (R, 3) their truth
    (mm; NaN rows for vertices without one, e.g. debris), ``mask`` (R,) bool the source
    vertices evaluated, ``mm_per_unit`` of the scan's frame; ``exact`` (R,) bool (None = all
    with a template point): the vertices whose truth is a point of their own surface (not hair
    that the template lacks, whose truth is the skin under it), the only ones a true
    counterpart may lie on."""

    verts: np.ndarray
    faces: np.ndarray
    ref: np.ndarray
    template: np.ndarray
    mask: np.ndarray
    mm_per_unit: float
    exact: np.ndarray | None = None

    def __post_init__(self):
        check_frame(self)

    def truth_faces(self, exact: bool = False) -> np.ndarray:
        """The triangles whose three corners have a template point (``exact``: and an exact
        one): (T', 3)."""
        ok = np.isfinite(self.template).all(axis=1)
        if exact and self.exact is not None:
            ok &= np.asarray(self.exact, bool)
        return np.asarray(self.faces)[ok[np.asarray(self.faces)].all(axis=1)]


def true_counterparts(template: np.ndarray, target: RawFrame) -> tuple[np.ndarray, np.ndarray]:
    """Where template points (K, 3) (mm) lie on ``target``: (K, 3) model-frame points and (K,)
    template-space distances (mm) from the target's exact truth surface (large: no
    counterpart)."""
    faces = target.truth_faces(exact=True)
    if len(faces) == 0:
        raise ValueError("the target has no triangle with template points on all corners")
    tri, bary, gap = closest_on_mesh(template, target.template, faces)
    points = np.einsum("kc,kcd->kd", bary, np.asarray(target.verts)[faces[tri]])
    return points, gap


def raw_errors(
    source: RawFrame, target: RawFrame, max_template_gap_mm: float = 5.0, rigid: bool = False
) -> np.ndarray:
    """Errors (mm) of the masked raw vertices of ``source`` matched to ``target`` through the
    reference (``rigid``: by their own positions, no deformation) -> (K,).

    The match is the closest point of the target's truth surface (its triangles with a
    template point on every corner, i.e. without debris) mapped to the reference, carried back
    to the target's frame with its barycentric coordinates; the true counterpart lies on the
    target's exact triangles (:meth:`RawFrame.truth_faces`). Source vertices without a template
    point or not exact, or whose counterpart lies more than ``max_template_gap_mm`` from the
    target's exact truth surface (no counterpart, e.g. hair the other scan lacks), are left
    out."""
    if max_template_gap_mm <= 0:
        raise ValueError(f"max_template_gap_mm must be > 0, got {max_template_gap_mm}")
    m = np.asarray(source.mask, bool) & np.isfinite(source.template).all(axis=1)
    if source.exact is not None:
        m &= np.asarray(source.exact, bool)
    if not m.any():
        return np.zeros(0)
    gt, gap = true_counterparts(source.template[m], target)
    keep = gap <= max_template_gap_mm
    query = (source.verts if rigid else source.ref)[m][keep]
    faces = target.truth_faces()
    tri, bary, _ = closest_on_mesh(query, target.verts if rigid else target.ref, faces)
    pred = np.einsum("kc,kcd->kd", bary, np.asarray(target.verts)[faces[tri]])
    return np.linalg.norm(pred - gt[keep], axis=1) * target.mm_per_unit

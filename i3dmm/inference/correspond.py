"""Dense correspondences through the reference shape (paper section 4.2, 4.6; supplementary
"Correspondence Evaluation" and "Annotation Transfer").

A point ``x`` of a fit with geometry code ``z_geo`` maps to the reference space as
``x + DeformNet(x, z_geo)``. Two fits correspond where their reference points are nearest
neighbours (KD tree). On top of that:

- texture transfer: scan B's geometry coloured with scan A's colours, either through the model
  (ColorNet at B's reference points with A's colour code, rendered by the sphere tracer) or
  through the correspondences (each vertex of B takes the colour of its corresponding vertex
  of A's fit);
- correspondence evaluation against the generator's truth: every fit vertex gets a template
  point (the truth interpolated at its closest point on the raw scan). A point ``p`` of fit A
  is transferred to fit B (``q``); its ground-truth position on fit B is the vertex of B whose
  template point is nearest ``p``'s template point (the supplementary's "ground truth
  annotation" found by closest points). The error is ``|q - gt|`` in millimetres. A fit
  transferred to itself has error 0;
- one-shot annotation transfer: per-vertex labels and landmarks on one fit -> reference space
  -> every other fit and raw scan (its vertices mapped to the reference with its fit's code).

Where DeformNet folds several parts of a head onto one region of the reference, the transfers
break the tie by the points' own positions (:func:`reference_match`); the evaluation does not.

Arrays are numpy float; points of a fit are in its model frame (the normalised frame of
``results/preprocessed/{scan}/transform.json``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from i3dmm.geometry.nearest import as_points as _points
from i3dmm.geometry.nearest import nearest
from i3dmm.inference.raw_correspond import check_frame, closest_on_mesh


@torch.no_grad()
def to_reference(model, z_geo: torch.Tensor, points: np.ndarray, batch: int = 65536) -> np.ndarray:
    """Model-frame points of one fit -> reference space: ``x + delta(x, z_geo)``.

    ``points`` (N, 3), ``z_geo`` (Dg,) -> (N, 3) float64. Runs on the model's device.
    """
    points = _points("points", points)
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    device = next(model.parameters()).device
    zg = torch.as_tensor(z_geo, dtype=torch.float32, device=device).reshape(1, -1)
    if zg.shape[1] != model.geo_dim:
        raise ValueError(f"z_geo must have {model.geo_dim} entries, got {zg.shape[1]}")
    out = np.empty_like(points)
    for s in range(0, len(points), batch):
        x = torch.as_tensor(points[s : s + batch], dtype=torch.float32, device=device)[None]
        out[s : s + batch] = (x + model.deform(x, zg))[0].double().cpu().numpy()
    return out


def correspondences(ref_a: np.ndarray, ref_b: np.ndarray) -> np.ndarray:
    """For every point of fit A (reference coordinates ``ref_a`` (N, 3)) the index of its
    corresponding point of fit B (``ref_b`` (M, 3)): (N,) int64, the nearest in reference
    space (:func:`reference_match` without a tie)."""
    return reference_match(ref_a, ref_b)


#: Reference-space neighbours among which :func:`reference_match` breaks a tie.
TIE_CANDIDATES = 64


def reference_match(
    query_ref: np.ndarray,
    target_ref: np.ndarray,
    query_x: np.ndarray | None = None,
    target_x: np.ndarray | None = None,
    tie: float = 0.0,
) -> np.ndarray:
    """Index (N,) int64 of each query point's match among the target points through the
    reference: the target point nearest in reference space (``query_ref`` (N, 3),
    ``target_ref`` (M, 3)).

    DeformNet need not be one-to-one: where it folds several parts of a head onto one region of
    the reference (on the demo's fits around the ears, raw vertices up to 56 mm apart land
    within 2 mm of one reference point), the nearest one is arbitrary among them. With ``tie``
    > 0 (reference units) and the points' own positions in one common frame (``query_x``
    (N, 3), ``target_x`` (M, 3), e.g. the normalised model frame), the match is, among the
    :data:`TIE_CANDIDATES` target points nearest in reference space, those within ``tie`` of the
    nearest one, the one nearest the query's own position: the preimage that a search started
    at the query point finds (ours; the paper takes the nearest, ``tie`` = 0).
    """
    from scipy.spatial import cKDTree

    query_ref, target_ref = _points("query_ref", query_ref), _points("target_ref", target_ref)
    if tie < 0:
        raise ValueError(f"tie must be >= 0, got {tie}")
    if tie == 0 or len(target_ref) == 1:
        return nearest(query_ref, target_ref)[1]
    if query_x is None or target_x is None:
        raise ValueError("a tie > 0 needs the points' own positions query_x and target_x")
    query_x, target_x = _points("query_x", query_x), _points("target_x", target_x)
    if len(query_x) != len(query_ref) or len(target_x) != len(target_ref):
        raise ValueError("query_x and target_x must have one row per reference point")
    k = min(TIE_CANDIDATES, len(target_ref))
    dist, idx = cKDTree(target_ref).query(query_ref, k=k, workers=1)  # (N, k), sorted
    close = dist <= dist[:, :1] + tie
    own = np.linalg.norm(target_x[idx] - query_x[:, None, :], axis=2)
    own[~close] = np.inf
    return idx[np.arange(len(idx)), np.argmin(own, axis=1)].astype(np.int64)


def transfer_values(
    values: np.ndarray,
    ref_source: np.ndarray,
    ref_target: np.ndarray,
    source_x: np.ndarray | None = None,
    target_x: np.ndarray | None = None,
    tie: float = 0.0,
) -> np.ndarray:
    """Per-point values (labels, colours) of a source onto target points through the reference.

    ``values`` (M, ...) one row per ``ref_source`` point (M, 3); ``ref_target`` (N, 3) ->
    (N, ...): each target point takes the value of its match among the source points
    (:func:`reference_match`; ``source_x`` (M, 3), ``target_x`` (N, 3) and ``tie`` as there).
    """
    values = np.asarray(values)
    if len(values) != len(ref_source):
        raise ValueError(f"values has {len(values)} rows for {len(ref_source)} source points")
    return values[reference_match(ref_target, ref_source, target_x, source_x, tie)]


# ---------------------------------------------------------------------------------------------
# Evaluation against the generator's template correspondence


def template_of(
    points: np.ndarray, raw_verts: np.ndarray, raw_faces: np.ndarray, template_points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Template point of each fit point from the closest point of the raw scan's surface.

    ``points`` (V, 3) model frame; the raw scan's vertices ``raw_verts`` (R, 3) in the same
    frame and triangles ``raw_faces`` (T, 3); ``template_points`` (R, 3) the vertices' truth
    (canonical frame, mm; NaN rows for vertices without one, e.g. debris), interpolated
    barycentrically over the closest triangle whose corners all have a truth. Returns (V, 3)
    template points and (V,) distances to that surface (model units).
    """
    points = _points("points", points)
    raw_verts = _points("raw_verts", raw_verts)
    template_points = _points("template_points", template_points)
    faces = np.asarray(raw_faces, dtype=np.int64)
    if len(template_points) != len(raw_verts):
        raise ValueError("template_points must have one row per raw vertex")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"raw_faces must be a non-empty (T, 3) array, got {faces.shape}")
    faces = faces[np.isfinite(template_points).all(axis=1)[faces].all(axis=1)]
    if len(faces) == 0:
        raise ValueError("no raw triangle has template points on all three corners")
    tri, bary, dist = closest_on_mesh(points, raw_verts, faces)
    template = np.einsum("vk,vkd->vd", bary, template_points[faces[tri]])
    return template, dist


@dataclass(frozen=True)
class FitFrame:
    """One fit prepared for correspondence evaluation.

    ``verts`` (V, 3) fit vertices (model frame), ``ref`` (V, 3) their reference coordinates,
    ``template`` (V, 3) their true template points (mm), ``mask`` (V,) bool evaluated region,
    ``mm_per_unit`` millimetres per model unit of this scan; ``exact`` (V,) bool (None = all):
    the vertices whose truth is exact (not on hair that the template lacks), the only ones a
    true counterpart may be and a source point evaluated.
    """

    verts: np.ndarray
    ref: np.ndarray
    template: np.ndarray
    mask: np.ndarray
    mm_per_unit: float
    exact: np.ndarray | None = None

    def __post_init__(self):
        check_frame(self)


def correspondence_errors(
    source: FitFrame, target: FitFrame, max_template_gap_mm: float = 5.0
) -> np.ndarray:
    """Errors (mm) of transferring the masked points of ``source`` to ``target`` -> (K,).

    Points whose template point has no (exact) vertex of ``target`` within
    ``max_template_gap_mm`` (no counterpart, e.g. hair that the other scan lacks) are left
    out, and so are source points that are not exact.
    """
    if max_template_gap_mm <= 0:
        raise ValueError(f"max_template_gap_mm must be > 0, got {max_template_gap_mm}")
    m = np.asarray(source.mask, bool)
    if source.exact is not None:
        m = m & np.asarray(source.exact, bool)  # a new array: the frame's mask stays as it is
    pred = correspondences(source.ref[m], target.ref)
    cand = np.arange(len(target.verts))
    if target.exact is not None:
        cand = np.flatnonzero(target.exact)
        if len(cand) == 0:
            return np.zeros(0)
    gap, j = nearest(source.template[m], target.template[cand])
    gt = cand[j]
    keep = gap <= max_template_gap_mm
    err = np.linalg.norm(target.verts[pred] - target.verts[gt], axis=1) * target.mm_per_unit
    return err[keep]


def error_summary(errors: np.ndarray) -> dict[str, float]:
    """mean, median, p90 (mm) and count of an error sample (NaN for an empty one)."""
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    if len(e) == 0:
        return {"mean": float("nan"), "median": float("nan"), "p90": float("nan"), "n": 0}
    return {
        "mean": float(e.mean()),
        "median": float(np.median(e)),
        "p90": float(np.percentile(e, 90)),
        "n": int(len(e)),
    }


def error_histogram(errors: dict[str, np.ndarray], max_mm: float = 20.0, bins: int = 40):
    """Matplotlib figure: distribution of correspondence errors (mm), one curve per name."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    edges = np.linspace(0, max_mm, bins + 1)
    for name, e in errors.items():
        e = np.asarray(e, dtype=np.float64)
        if len(e) == 0:
            continue
        s = error_summary(e)
        ax.hist(
            np.clip(e, 0, max_mm),
            bins=edges,
            density=True,
            histtype="step",
            lw=1.5,
            label=f"{name}: mean {s['mean']:.2f}, median {s['median']:.2f} mm",
        )
    ax.set_xlabel(f"correspondence error (mm; larger errors counted at {max_mm:g})")
    ax.set_ylabel("density")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------------
# One-shot annotation transfer

#: Segment names of the demo's automatic annotation, in label order.
SEGMENTS: tuple[str, ...] = ("face", "left_ear", "right_ear", "scalp", "neck", "back")
#: Their colours (uint8 RGB).
SEGMENT_COLORS = np.array(
    [[230, 180, 150], [40, 120, 220], [220, 60, 60], [90, 60, 30], [120, 200, 90], [170, 170, 170]],
    dtype=np.uint8,
)


def annotate_segments(
    verts: np.ndarray, landmarks: np.ndarray, ear_radius: float = 0.6, face_radius: float = 0.9
) -> np.ndarray:
    """A coarse segmentation "drawn" on one fit from its landmarks -> (V,) int labels.

    ``verts`` (V, 3) and ``landmarks`` (16, 3) in the model frame (y up, z face direction; NaN
    rows for covered ears). Sizes are in units of the eye-to-chin distance ``h``: face =
    within ``face_radius h`` of the face landmarks' centroid and in front of the ears; ears =
    within ``ear_radius h / 2`` of the ear landmarks' centroid; neck = below the chin and
    behind it; scalp = above the eyes, outside the face; back = the rest. Labels index
    :data:`SEGMENTS`.
    """
    verts = _points("verts", verts)
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.shape != (16, 3) or not np.isfinite(lm[:8]).all():
        raise ValueError(f"landmarks must be (16, 3) with finite face rows, got {lm.shape}")
    face = lm[:8]
    h = np.linalg.norm(face[:4].mean(0) - face[7])
    centre = face.mean(0)
    eyes_y = face[:4, 1].mean()
    labels = np.full(len(verts), SEGMENTS.index("back"), dtype=np.int64)
    scalp = verts[:, 1] > eyes_y + 0.15 * h
    labels[scalp] = SEGMENTS.index("scalp")
    neck = (verts[:, 1] < face[7, 1]) & (verts[:, 2] < face[7, 2])
    labels[neck] = SEGMENTS.index("neck")
    z_ears = np.nanmean(lm[8:, 2]) if np.isfinite(lm[8:]).any() else centre[2] - 0.5 * h
    in_face = (np.linalg.norm(verts - centre, axis=1) < face_radius * h) & (
        verts[:, 2] > z_ears + 0.25 * h
    )
    labels[in_face] = SEGMENTS.index("face")
    for name, rows in (("left_ear", slice(8, 12)), ("right_ear", slice(12, 16))):
        ear = lm[rows]
        if np.isfinite(ear).all():
            close = np.linalg.norm(verts - ear.mean(0), axis=1) < 0.5 * ear_radius * h
            labels[close] = SEGMENTS.index(name)
    return labels


def label_colors(labels: np.ndarray) -> np.ndarray:
    """(V,) labels -> (V, 3) uint8 colours of :data:`SEGMENT_COLORS`."""
    labels = np.asarray(labels, dtype=np.int64)
    if labels.size and (labels.min() < 0 or labels.max() >= len(SEGMENT_COLORS)):
        raise ValueError(f"labels must be in [0, {len(SEGMENT_COLORS)})")
    return SEGMENT_COLORS[labels]


def transfer_landmarks(
    landmarks_ref: np.ndarray,
    target_ref: np.ndarray,
    target_verts: np.ndarray,
    landmarks_x: np.ndarray | None = None,
    tie: float = 0.0,
) -> np.ndarray:
    """Landmarks given in reference space (L, 3) -> target vertices (L, 3) (the target's
    model frame, ``target_verts`` (M, 3) with reference coordinates ``target_ref``) by
    :func:`reference_match` (``landmarks_x`` (L, 3): the landmarks' own positions, for a
    ``tie`` > 0); NaN rows stay NaN."""
    lm = np.asarray(landmarks_ref, dtype=np.float64).reshape(-1, 3)
    target_verts = _points("target_verts", target_verts)
    out = np.full_like(lm, np.nan)
    ok = np.isfinite(lm).all(axis=1)
    if landmarks_x is not None:
        landmarks_x = np.asarray(landmarks_x, dtype=np.float64).reshape(-1, 3)
        ok &= np.isfinite(landmarks_x).all(axis=1)
        landmarks_x = landmarks_x[ok]
    if ok.any():
        out[ok] = target_verts[reference_match(lm[ok], target_ref, landmarks_x, target_verts, tie)]
    return out


def snap_to_scan(points: np.ndarray, raw_model: np.ndarray) -> np.ndarray:
    """Points (L, 3) -> the nearest raw-scan vertices (L, 3) (same frame); NaN rows stay NaN."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.full_like(points, np.nan)
    ok = np.isfinite(points).all(axis=1)
    if ok.any():
        out[ok] = _points("raw_model", raw_model)[nearest(points[ok], raw_model)[1]]
    return out

"""Surface refinement (``refine: icp``, an addition to the paper's landmark-only alignment): the
landmarks' noise (a pixel of detection error is about half a millimetre on the face) limits
landmark Procrustes to about half a degree. After the landmark synchronisation every pair of
scans (or, with ``refine_neighbours``, each scan and its nearest ones: a connected sparse pair
graph, :mod:`i3dmm.preprocess.pairs`) is refined by robust point-to-plane ICP on the rigid part
of the face (a ball around the eyes and nose: below the hairline and caps, above the mouth, so
expressions and hairstyles move little of it), the pairwise transforms are re-synchronised, and
test scans are refined against every training scan the same way (one row of the
synchronisation). The gauge is fixed from the landmarks afterwards, as without refinement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from i3dmm.contract import CHIN, EYE_CORNERS, MOUTH_CORNERS, NOSE_TIP
from i3dmm.geometry.transforms import apply, project_so3, rigid
from i3dmm.preprocess.align_config import AlignConfig


@dataclass(frozen=True)
class FacePatch:
    """The rigid face region of one scan: thinned surface points with unit normals, (P, 3)
    each, in the frame of the landmarks it was cut with (mm)."""

    points: np.ndarray
    normals: np.ndarray

    def moved(self, T: np.ndarray) -> FacePatch:
        """The patch in another frame: points through T (4, 4), normals rotated."""
        return FacePatch(apply(T, self.points), self.normals @ np.asarray(T)[:3, :3].T)


def rigid_face_patch(
    vertices: np.ndarray, normals: np.ndarray, face: np.ndarray, cfg: AlignConfig
) -> FacePatch:
    """Cut the rigid face region (see :class:`AlignConfig`) out of a scan's surface.

    vertices, normals (V, 3) in mm; face (8, 3) the scan's face landmarks, same frame. The
    region is thinned to one point per ``cfg.refine_voxel_mm`` voxel (deterministic).
    Raises ``ValueError`` when fewer than 50 points remain.
    """
    v = np.asarray(vertices, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    face = np.asarray(face, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or nrm.shape != v.shape:
        raise ValueError(f"vertices and normals must both be (V, 3), got {v.shape}, {nrm.shape}")
    if face.shape[0] < 8 or not np.isfinite(face[:8]).all():
        raise ValueError("face must hold the 8 finite face landmarks first")
    eyes = face[list(EYE_CORNERS)].mean(axis=0)
    centre = face[[*EYE_CORNERS, NOSE_TIP]].mean(axis=0)
    height = np.linalg.norm(eyes - face[CHIN])
    forward = face[NOSE_TIP] - face[[*EYE_CORNERS, *MOUTH_CORNERS]].mean(axis=0)
    forward /= max(np.linalg.norm(forward), 1e-12)
    rel = v - centre
    keep = (np.linalg.norm(rel, axis=1) < cfg.refine_radius * height) & (
        rel @ forward > -cfg.refine_depth * height
    )
    keep &= np.isfinite(nrm).all(axis=1)
    idx = np.flatnonzero(keep)
    cells = np.floor(v[idx] / cfg.refine_voxel_mm).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    idx = idx[np.sort(first)]
    if len(idx) < 50:
        raise ValueError(f"the rigid face region holds only {len(idx)} surface points")
    n = nrm[idx] / np.maximum(np.linalg.norm(nrm[idx], axis=1, keepdims=True), 1e-12)
    return FacePatch(v[idx], n)


def icp(source: FacePatch, target: FacePatch, cfg: AlignConfig) -> tuple[np.ndarray, float]:
    """Robust point-to-plane ICP (open3d, Tukey kernel) moving source onto target.

    Both patches in one frame, already roughly aligned (the identity is the start). Returns
    the (4, 4) transform and its confidence: matched points (closer than
    ``cfg.refine_max_dist_mm``) / squared RMS point-to-plane residual (mm^-2),
    i.e. the inverse variance of the fit, large for two scans of one surface.
    """
    from i3dmm.geometry.open3d_import import open3d

    o3d = open3d()

    reg = o3d.pipelines.registration

    def cloud(patch: FacePatch):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(patch.points))
        pc.normals = o3d.utility.Vector3dVector(patch.normals)
        return pc

    result = reg.registration_icp(
        cloud(source),
        cloud(target),
        cfg.refine_max_dist_mm,
        np.eye(4),
        reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=cfg.refine_kernel_mm)),
        reg.ICPConvergenceCriteria(max_iteration=cfg.refine_iterations),
    )
    C = np.asarray(result.transformation, dtype=np.float64).copy()
    pairs = np.asarray(result.correspondence_set)
    if len(pairs) < 3:
        return C, 0.0
    moved = apply(C, source.points[pairs[:, 0]])
    r = np.einsum("kd,kd->k", moved - target.points[pairs[:, 1]], target.normals[pairs[:, 1]])
    rms = math.sqrt(float(np.mean(r**2)))
    return C, len(r) / max(rms, 0.05) ** 2  # floor: an exact copy is not infinitely better


def refine_pairwise(
    A: np.ndarray, patches: list[FacePatch], cfg: AlignConfig, pairs: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise ICP on the rigid face patches around a first alignment.

    A (n, 4, 4) scan frame -> common frame (e.g. the landmark synchronisation); patches in
    the scan frames; pairs (n, n) symmetric bool, the pairs to refine (default: all; see
    :func:`i3dmm.preprocess.pairs.pair_graph`). Returns T (n, n, 4, 4), T[i, j] mapping scan
    j's frame onto scan i's (identity for pairs not refined), and the (n, n) symmetric
    confidences of :func:`icp` (0 for pairs not refined).
    """
    n = len(patches)
    if A.shape != (n, 4, 4):
        raise ValueError(f"A must have shape ({n}, 4, 4), got {A.shape}")
    if pairs is None:
        pairs = ~np.eye(n, dtype=bool)
    pairs = np.asarray(pairs, dtype=bool)
    if pairs.shape != (n, n) or not np.array_equal(pairs, pairs.T):
        raise ValueError(f"pairs must be a symmetric ({n}, {n}) bool array")
    moved = [p.moved(A[i]) for i, p in enumerate(patches)]
    T = np.tile(np.eye(4), (n, n, 1, 1))
    conf = np.zeros((n, n))
    for i, j in zip(*np.nonzero(np.triu(pairs, 1)), strict=True):
        C, conf[i, j] = icp(moved[j], moved[i], cfg)
        conf[j, i] = conf[i, j]
        T[i, j] = np.linalg.inv(A[i]) @ C @ A[j]
        T[j, i] = np.linalg.inv(T[i, j])
    return T, conf


def sync_weights(confidence: np.ndarray, cfg: AlignConfig) -> np.ndarray:
    """ICP confidences -> synchronisation weights (max 1, to ``cfg.refine_weight_power``)."""
    c = np.asarray(confidence, dtype=np.float64)
    return (c / max(c.max(), 1e-12)) ** cfg.refine_weight_power


def refine_register(
    T: np.ndarray, patch: FacePatch, references: list[FacePatch], cfg: AlignConfig
) -> np.ndarray:
    """Refine one scan's registration T (4, 4, scan -> canonical) against the training scans'
    patches (canonical frame): the confidence-weighted mean of its ICP corrections onto each
    of them, i.e. one row of the synchronisation with the training scans held fixed.
    Returns (4, 4)."""
    if cfg.refine == "none":
        return np.asarray(T, dtype=np.float64)
    if not references:
        raise ValueError("refine_register needs at least one reference patch")
    moved = patch.moved(T)
    fits = [icp(moved, ref, cfg) for ref in references]
    w = np.array([c for _, c in fits])
    if not w.max() > 0:
        raise ValueError("no training face patch overlaps this scan's face (refine_max_dist_mm)")
    C = np.average([C for C, _ in fits], axis=0, weights=sync_weights(w, cfg))
    return rigid(project_so3(C[:3, :3]), C[:3, 3]) @ T

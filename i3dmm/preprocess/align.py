"""Rigid alignment: pairwise Procrustes, spectral transformation synchronisation, canonical gauge.

Conventions: a transform is a (4, 4) homogeneous matrix acting on column vectors; points are
rows, so ``apply(T, X) = X @ T[:3, :3].T + T[:3, 3]``. ``T[i, j]`` of a pairwise stack maps
scan j's frame onto scan i's frame. All coordinates are millimetres.

Synchronisation follows Bernard et al. (CVPR 2015): the pairwise rotations are stacked in a
block matrix W (3n x 3n) that, without noise, equals U U^T with U the stacked per-scan
rotations; its three leading eigenvectors give U up to one global rotation; each 3x3 block is
projected back onto SO(3). Translations then follow from a linear least-squares problem over
all pairs. The result is cycle-consistent and treats no scan as the reference.

Surface refinement (``refine: icp``): see :mod:`i3dmm.preprocess.icp`.

The gauge (the one global rigid motion the synchronisation leaves free) is fixed from the
landmarks of the synchronised mean face: x = subject's left (right-eye centre -> left-eye
centre), y = up (mouth centre -> eye centre, orthogonalised, optionally pitched by a fixed
angle about x), z = x cross y = face direction; origin = centroid of the mean face's 8
landmarks plus a fixed offset given in the canonical axes. The frame therefore cannot flip or
drift when scans are added: it moves only as much as the mean face does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from i3dmm.contract import EYE_CORNERS, MOUTH_CORNERS, NOSE_TIP
from i3dmm.geometry.frame import scale_for_eye_span
from i3dmm.geometry.nearest import rms_distance
from i3dmm.geometry.transforms import apply, procrustes, project_so3, rigid
from i3dmm.preprocess.align_config import REFINE_METHODS, AlignConfig
from i3dmm.preprocess.icp import FacePatch, refine_pairwise, sync_weights
from i3dmm.preprocess.pairs import check_connected, pair_graph, pair_translations

__all__ = ["REFINE_METHODS", "AlignConfig", "Alignment", "align_scans"]


def pairwise_procrustes(faces: np.ndarray) -> np.ndarray:
    """All pairwise rigid fits: faces (n, K, 3) -> T (n, n, 4, 4), T[i, j] maps j onto i.

    Each pair uses the landmarks finite in both scans (NaN rows, e.g. covered ears, are
    skipped); at least three must be shared. The fits of one scan onto all others run as
    one batch (n batches of n 3 x 3 SVDs, not n^2 calls).
    """
    faces = np.asarray(faces, dtype=np.float64)
    if faces.ndim != 3 or faces.shape[2] != 3 or len(faces) < 1:
        raise ValueError(f"faces must have shape (n, K, 3), got {faces.shape}")
    n = len(faces)
    seen = np.isfinite(faces).all(axis=2)
    shared = seen.astype(np.int64) @ seen.T.astype(np.int64)
    if shared.min() < 3:
        i, j = np.unravel_index(np.argmin(shared), shared.shape)
        raise ValueError(f"faces: scans {i} and {j} share {shared[i, j]} landmarks, need >= 3")
    X = np.where(seen[..., None], faces, 0.0)
    T = np.tile(np.eye(4), (n, n, 1, 1))
    for i in range(n):
        both = (seen[i] & seen)[..., None]  # (n, K, 1): landmarks seen in scan i and scan j
        count = both.sum(axis=1)
        ms = np.where(both, X, 0.0).sum(axis=1) / count  # scan j's centroids (n, 3)
        md = np.where(both, X[i], 0.0).sum(axis=1) / count  # scan i's, per pair
        a = np.where(both, X - ms[:, None], 0.0)
        b = np.where(both, X[i] - md[:, None], 0.0)
        U, _, Vt = np.linalg.svd(np.einsum("jkd,jke->jde", b, a))
        U[:, :, 2] *= np.where(np.linalg.det(U @ Vt) < 0, -1.0, 1.0)[:, None]
        R = U @ Vt
        T[i, :, :3, :3] = R
        T[i, :, :3, 3] = md - np.einsum("jab,jb->ja", R, ms)
    T[np.arange(n), np.arange(n)] = np.eye(4)
    return T


def synchronise(T: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Spectral transformation synchronisation of pairwise transforms.

    T (n, n, 4, 4) with T[i, j] mapping frame j onto frame i; weights (n, n) symmetric,
    >= 0, the confidence of each pair (default: all equal; the diagonal is ignored). Returns
    A (n, 4, 4) mapping each frame i into one common frame (defined up to a global rigid
    motion), such that A[i]^-1 A[j] approximates T[i, j] in the weighted least-squares sense
    (exact without noise). With weights the rotations are the leading eigenvectors of
    D^-1 W (W the weighted block matrix with identity diagonal blocks, D its block degrees).
    """
    T = np.asarray(T, dtype=np.float64)
    if T.ndim != 4 or T.shape[0] != T.shape[1] or T.shape[2:] != (4, 4):
        raise ValueError(f"T must have shape (n, n, 4, 4), got {T.shape}")
    n = T.shape[0]
    off = ~np.eye(n, dtype=bool)
    if weights is None:
        w = np.ones((n, n))
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (n, n) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(f"weights must be a finite non-negative ({n}, {n}) array")
        if not np.allclose(w, w.T):
            raise ValueError("weights must be symmetric")
        w = np.where(off, w, w[off].max() if n > 1 else 1.0)
        lonely = np.flatnonzero(np.where(off, w, 0.0).sum(axis=1) == 0)
        if n > 1 and len(lonely):
            raise ValueError(f"weights: frames {lonely.tolist()} have no pair with weight > 0")
        check_connected(np.where(off, w, 0.0) > 0)
    # Rotations: W[i, j] = w_ij R_ij ~ w_ij P_i^T P_j, so W U = D U with U = [P_1^T; ...].
    W = (T[:, :, :3, :3] * w[:, :, None, None]).transpose(0, 2, 1, 3).reshape(3 * n, 3 * n)
    W = 0.5 * (W + W.T)
    d = np.repeat(w.sum(axis=1), 3) ** -0.5
    _, vecs = np.linalg.eigh(d[:, None] * W * d[None, :])
    V = d[:, None] * vecs[:, -3:]
    blocks = V.reshape(n, 3, 3)
    if np.sum(np.linalg.det(blocks) > 0) < n / 2:
        blocks = -blocks
    P = np.stack([project_so3(b).T for b in blocks])  # frame i -> common
    a = pair_translations(P, T, w)
    return np.stack([rigid(P[i], a[i]) for i in range(n)])


def chain_to_reference(T: np.ndarray, ref: int = 0) -> np.ndarray:
    """Baseline: A[i] = T[ref, i] (every scan aligned to one reference by its pairwise fit)."""
    T = np.asarray(T, dtype=np.float64)
    if not 0 <= ref < T.shape[0]:
        raise ValueError(f"ref must index a scan, got {ref}")
    return T[ref].copy()


def canonical_gauge(
    mean_face: np.ndarray, origin_offset_mm=(0.0, 0.0, 0.0), pitch_deg: float = 0.0
) -> np.ndarray:
    """(4, 4) rigid map from the common frame to the canonical frame, from an (8, 3) face.

    Raises ``ValueError`` when the face is degenerate or mirrored (nose behind the eyes).
    """
    M = np.asarray(mean_face, dtype=np.float64)
    if M.shape != (8, 3) or not np.all(np.isfinite(M)):
        raise ValueError(f"mean_face must be finite with shape (8, 3), got {M.shape}")
    right_eye = M[list(EYE_CORNERS[:2])].mean(axis=0)
    left_eye = M[list(EYE_CORNERS[2:])].mean(axis=0)
    eyes = M[list(EYE_CORNERS)].mean(axis=0)
    mouth = M[list(MOUTH_CORNERS)].mean(axis=0)
    x = left_eye - right_eye
    up = eyes - mouth
    if np.linalg.norm(x) == 0 or np.linalg.norm(up) == 0:
        raise ValueError("mean_face: eye centres or eye/mouth centres coincide")
    x /= np.linalg.norm(x)
    y = up - (up @ x) * x
    if np.linalg.norm(y) < 1e-9:
        raise ValueError("mean_face: mouth lies on the eye line")
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    if (M[NOSE_TIP] - eyes) @ z <= 0:
        raise ValueError("mean_face: nose tip is behind the eyes (mirrored or misordered)")
    c, s = math.cos(math.radians(pitch_deg)), math.sin(math.radians(pitch_deg))
    y, z = c * y - s * z, s * y + c * z
    R = np.stack([x, y, z])
    origin = M.mean(axis=0) + R.T @ np.asarray(origin_offset_mm, dtype=np.float64)
    return rigid(R, -R @ origin)


@dataclass(frozen=True)
class Alignment:
    """Result of :func:`align_faces` for n scans."""

    transforms: np.ndarray  # (n, 4, 4): scan frame (mm) -> canonical frame (mm)
    mean_face: np.ndarray  # (8, 3): synchronised mean face in the canonical frame
    residual_mm: np.ndarray  # (n,): RMS distance of each aligned face to the mean face


def align_faces(
    faces: np.ndarray, cfg: AlignConfig, method: str = "sync", reference: int = 0
) -> Alignment:
    """Rigidly align n scans' landmarks into the canonical frame.

    faces (n, 8, 3) face landmarks or (n, 16, 3) all landmarks (NaN rows for covered ears;
    ears are used when ``cfg.use_ears``), mm. ``method`` "sync" (transformation
    synchronisation) or "chain" (pairwise fits to scan ``reference``, the baseline). The gauge
    and the residuals use the 8 face landmarks.
    """
    faces = np.asarray(faces, dtype=np.float64)
    if faces.ndim != 3 or faces.shape[1] not in (8, 16) or faces.shape[2] != 3 or not len(faces):
        raise ValueError(f"faces must have shape (n, 8 or 16, 3), got {faces.shape}")
    if not np.all(np.isfinite(faces[:, :8])):
        raise ValueError("faces: the 8 face landmarks must be finite")
    if method not in ("sync", "chain"):
        raise ValueError(f"method must be 'sync' or 'chain', got {method!r}")
    used = faces if cfg.use_ears else faces[:, :8]
    T = pairwise_procrustes(used)
    A = synchronise(T) if method == "sync" else chain_to_reference(T, reference)
    return _gauged(A, faces[:, :8], cfg)


def _gauged(A: np.ndarray, face: np.ndarray, cfg: AlignConfig) -> Alignment:
    """Fix the gauge of synchronised transforms A (n, 4, 4) from the (n, 8, 3) faces."""
    aligned = np.stack([apply(A[i], face[i]) for i in range(len(face))])
    G = canonical_gauge(aligned.mean(axis=0), cfg.origin_offset_mm, cfg.pitch_deg)
    A = np.einsum("ab,nbc->nac", G, A)
    aligned = np.stack([apply(A[i], face[i]) for i in range(len(face))])
    mean = aligned.mean(axis=0)
    return Alignment(transforms=A, mean_face=mean, residual_mm=rms_distance(aligned, mean))


def align_scans(faces: np.ndarray, patches: list[FacePatch] | None, cfg: AlignConfig) -> Alignment:
    """The alignment of the training scans: landmark synchronisation (:func:`align_faces`),
    then, with ``cfg.refine == "icp"``, pairwise ICP on the rigid face patches (scan
    frames, one per scan) over the pair graph of ``cfg.refine_neighbours``, re-synchronised
    and re-gauged from the landmarks."""
    al = align_faces(faces, cfg)
    if cfg.refine == "none":
        return al
    if patches is None or len(patches) != len(al.transforms):
        raise ValueError("refine='icp' needs one face patch per scan")
    face = np.asarray(faces, dtype=np.float64)[:, :8]
    aligned = np.stack([apply(A, f) for A, f in zip(al.transforms, face, strict=True)])
    pairs = pair_graph(aligned, cfg.refine_neighbours)
    T, conf = refine_pairwise(al.transforms, patches, cfg, pairs)
    return _gauged(synchronise(T, sync_weights(conf, cfg)), face, cfg)


def register_face(face: np.ndarray, mean: np.ndarray) -> tuple[np.ndarray, float]:
    """Align one scan's landmarks onto the canonical mean ones: ((4, 4), face RMS mm).

    face and mean (K, 3) with K = 8 or 16; rows NaN in either are skipped.
    """
    face = np.asarray(face, dtype=np.float64)
    mean = np.asarray(mean, dtype=np.float64)
    both = np.isfinite(face).all(axis=1) & np.isfinite(mean).all(axis=1)
    T = procrustes(face[both], mean[both])
    return T, float(rms_distance(apply(T, face[:8]), mean[:8]))


def relative_error(
    A_i: np.ndarray,
    A_j: np.ndarray,
    B_i: np.ndarray,
    B_j: np.ndarray,
    at: np.ndarray | None = None,
) -> tuple[float, float]:
    """Gauge-free error of the relative pose A_j^-1 A_i against B_j^-1 B_i: (degrees, mm).

    The translation error is the distance between the two relative poses' images of the
    point ``at`` (3,) of frame i (default: its origin; pass a point on the head so that the
    rotation error's lever arm is realistic).
    """
    rel_a = np.linalg.inv(A_j) @ A_i
    rel_b = np.linalg.inv(B_j) @ B_i
    D = np.linalg.inv(rel_b) @ rel_a
    cos = np.clip((np.trace(D[:3, :3]) - 1) / 2, -1.0, 1.0)
    p = np.zeros(3) if at is None else np.asarray(at, dtype=np.float64).reshape(3)
    return math.degrees(math.acos(cos)), float(np.linalg.norm(apply(rel_a, p) - apply(rel_b, p)))


def transform_change(old: np.ndarray, new: np.ndarray, points: np.ndarray) -> tuple[float, float]:
    """How far ``new`` moved from ``old``: (max displacement of (K, 3) points, degrees)."""
    disp = np.linalg.norm(apply(new, points) - apply(old, points), axis=1).max()
    R = np.asarray(new)[:3, :3] @ np.asarray(old)[:3, :3].T
    cos = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    return float(disp), math.degrees(math.acos(cos))


def keep_previous(
    old: dict | None, new: dict, points: np.ndarray, cfg: AlignConfig
) -> tuple[dict, bool]:
    """Return ``old`` unchanged if ``new`` is within tolerance of it, else ``new``.

    old/new are per-scan alignment records with ``matrix`` (4x4 raw -> canonical mm) and
    ``mm_per_unit``; points (K, 3) are the scan's landmarks in raw coordinates. The second
    value says whether the old record was kept.
    """
    if old is None or old.get("mm_per_unit") != new["mm_per_unit"]:
        return new, False
    if old.get("scan") != new.get("scan") or "matrix" not in old:
        return new, False
    disp, deg = transform_change(np.asarray(old["matrix"]), np.asarray(new["matrix"]), points)
    if disp <= cfg.tol_mm and deg <= cfg.tol_deg:
        return old, True
    return new, False


def dataset_scale(
    max_abs_mm: float, cfg: AlignConfig, mean_face_mm: np.ndarray | None = None
) -> float:
    """Millimetres per model unit of the dataset.

    ``cfg.mm_per_unit`` if given; else with ``cfg.eye_span_units`` the scale that puts the
    outer eye corners of ``mean_face_mm`` (>= 8 landmarks, mm) that many units apart, rounded
    to the nearest ``scale_step_mm``; else the smallest multiple of ``scale_step_mm`` at which a
    head reaching ``max_abs_mm`` (largest coordinate, mm) fits [-1, 1]^3 with ``cube_margin``.
    Raises ``ValueError`` when the heads do not fit the cube at the chosen scale.
    """
    if not max_abs_mm > 0:
        raise ValueError(f"max_abs_mm must be > 0, got {max_abs_mm}")
    if cfg.mm_per_unit is not None:
        return float(cfg.mm_per_unit)
    if cfg.eye_span_units is None:
        need = max_abs_mm / (1.0 - cfg.cube_margin)
        return float(math.ceil(need / cfg.scale_step_mm - 1e-9) * cfg.scale_step_mm)
    if mean_face_mm is None:
        raise ValueError("preprocess.align.eye_span_units needs the mean face")
    mpu = scale_for_eye_span(mean_face_mm, cfg.eye_span_units)
    mpu = max(round(mpu / cfg.scale_step_mm), 1) * cfg.scale_step_mm
    if max_abs_mm > mpu:
        raise ValueError(
            f"the heads reach {max_abs_mm:.1f} mm, outside the cube at {mpu:.1f} mm per unit "
            "(preprocess.align.eye_span_units)"
        )
    return float(mpu)

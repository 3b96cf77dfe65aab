"""Pair graphs of the alignment: which pairs of scans the ICP refinement runs on (a sparse,
connected graph for large sets), whether a weighted graph holds together, and the
synchronisation's least-squares translations over its pairs."""

from __future__ import annotations

import math

import numpy as np


def pair_graph(faces: np.ndarray, neighbours: int) -> np.ndarray:
    """The pairs that the refinement runs ICP on: (n, n) symmetric bool, False diagonal.

    faces (n, K, 3) the scans' face landmarks in one common frame (the landmark
    synchronisation), finite. ``neighbours`` 0 (or >= n - 1): every pair. Otherwise each scan
    is paired with its ``neighbours`` nearest scans by the RMS distance of their landmarks
    (the most similar faces, whose ICP the shape difference biases least), and the edges of
    a minimum spanning tree of those distances are added, so the graph is connected even
    where the nearest neighbours form clusters (one per subject): at most
    n * neighbours + n - 1 pairs instead of n (n - 1) / 2.
    """
    from scipy.sparse.csgraph import minimum_spanning_tree  # scipy: imported where used
    from scipy.spatial.distance import cdist

    faces = np.asarray(faces, dtype=np.float64)
    if faces.ndim != 3 or faces.shape[2] != 3 or not np.isfinite(faces).all():
        raise ValueError(f"faces must be finite with shape (n, K, 3), got {faces.shape}")
    if neighbours < 0:
        raise ValueError(f"neighbours must be >= 0, got {neighbours}")
    n = len(faces)
    off = ~np.eye(n, dtype=bool)
    if neighbours == 0 or neighbours >= n - 1:
        return off
    flat = faces.reshape(n, -1)
    d = cdist(flat, flat) / math.sqrt(faces.shape[1])
    nearest = np.argsort(np.where(off, d, np.inf), axis=1, kind="stable")[:, :neighbours]
    pairs = np.zeros((n, n), dtype=bool)
    pairs[np.repeat(np.arange(n), neighbours), nearest.reshape(-1)] = True
    # Dense input: a zero entry means no edge, so coincident faces get a tiny distance.
    tree = minimum_spanning_tree(np.where(off, d + 1e-9, 0.0)).toarray() > 0
    pairs |= tree
    return (pairs | pairs.T) & off


def check_connected(edges: np.ndarray) -> None:
    """Raise ``ValueError`` when the (n, n) bool pair graph falls apart: its pieces would
    each be synchronised up to their own rigid motion."""
    from scipy.sparse.csgraph import connected_components

    count, label = connected_components(edges, directed=False)
    if count > 1:
        apart = np.flatnonzero(label != label[0]).tolist()
        raise ValueError(f"weights: frames {apart} are not connected to frame 0 by pairs > 0")


#: Largest design matrix (entries) of the translations solved by dense least squares (up to
#: 126 scans with every pair; the normal equations agree to ~1e-13 mm and are faster).
_DENSE_LSTSQ_ENTRIES = 2_000_000


def pair_translations(P: np.ndarray, T: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Least-squares translations (n, 3) of the synchronisation: a_j - a_i = P_i t_ij over
    the ordered pairs i != j, weighted by w (n, n); gauge sum(a) = 0. P (n, 3, 3) frame ->
    common rotations. Dense least squares over all pairs where its matrix is small, else
    the same problem's normal equations over the pairs of weight > 0 (the weighted graph
    Laplacian plus the gauge row, n x n)."""
    n = len(P)
    off = ~np.eye(n, dtype=bool)
    if n * n * (n - 1) > _DENSE_LSTSQ_ENTRIES:
        return _normal_translations(P, T, w)
    rows_i, rows_j = np.nonzero(off)
    sw = np.sqrt(w[rows_i, rows_j])
    D = np.zeros((len(rows_i) + 1, n))
    D[np.arange(len(rows_i)), rows_j] = sw
    D[np.arange(len(rows_i)), rows_i] = -sw
    D[-1] = 1.0
    rhs = np.zeros((len(rows_i) + 1, 3))
    rhs[:-1] = sw[:, None] * np.einsum("kab,kb->ka", P[rows_i], T[rows_i, rows_j, :3, 3])
    return np.linalg.lstsq(D, rhs, rcond=None)[0]


def _normal_translations(P: np.ndarray, T: np.ndarray, w: np.ndarray) -> np.ndarray:
    """:func:`pair_translations` through the normal equations (D^T D) a = D^T rhs."""
    n = len(P)
    rows_i, rows_j = np.nonzero(~np.eye(n, dtype=bool) & (w > 0))
    wk = w[rows_i, rows_j]
    L = np.ones((n, n))  # the gauge row's 1 1^T
    np.add.at(L, (rows_i, rows_j), -wk)
    np.add.at(L, (rows_j, rows_i), -wk)
    np.add.at(L, (rows_i, rows_i), wk)
    np.add.at(L, (rows_j, rows_j), wk)
    b = wk[:, None] * np.einsum("kab,kb->ka", P[rows_i], T[rows_i, rows_j, :3, 3])
    rhs = np.zeros((n, 3))
    np.add.at(rhs, rows_j, b)
    np.add.at(rhs, rows_i, -b)
    return np.linalg.solve(L, rhs)

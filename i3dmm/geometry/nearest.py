"""Nearest neighbours between point sets and distances between corresponding points."""

from __future__ import annotations

import numpy as np


def as_points(name: str, x: np.ndarray) -> np.ndarray:
    """``x`` as (N, 3) float64, or a ValueError naming ``name``."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {x.shape}")
    return x


def nearest(query: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each ``query`` point (N, 3) the distance (N,) float64 to, and index (N,) int64 of,
    the nearest ``target`` point (M >= 1, 3)."""
    from scipy.spatial import cKDTree  # scipy.spatial: ~0.5 s of import, only where used

    query, target = as_points("query", query), as_points("target", target)
    if len(target) == 0:
        raise ValueError("target must not be empty")
    dist, idx = cKDTree(target).query(query, k=1, workers=1)
    return np.asarray(dist, dtype=np.float64), np.asarray(idx, dtype=np.int64)


def rms_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """RMS distance between corresponding points: (..., K, 3) and (..., K, 3) -> (...)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return np.sqrt((d**2).sum(axis=-1).mean(axis=-1))

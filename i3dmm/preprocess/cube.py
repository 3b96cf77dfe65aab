"""The model's cube [-1, 1]^3: how much of a head's surface leaves it.

Training heads must fit the cube (:func:`i3dmm.preprocess.closing.normalise`); a test head
larger than it (a large hair volume) is kept with the part outside, which its samples leave
out (so it is fitted on the part inside), up to ``preprocess.close.max_outside_share`` of its
surface.
"""

from __future__ import annotations

import logging

import numpy as np

from i3dmm.contract import ScanError

log = logging.getLogger(__name__)


def outside_share(vertices: np.ndarray, faces: np.ndarray, count: int = 20000) -> float:
    """Share of the surface area of a mesh (V, 3) model units, (F, 3) outside [-1, 1]^3,
    estimated from ``count`` points spread by area (a fixed seed: the same mesh gives the
    same share; 0 for a mesh inside the cube)."""
    from i3dmm.geometry.surface import sample_on_faces

    v = np.asarray(vertices, dtype=np.float64)
    if np.abs(v).max() <= 1.0:
        return 0.0
    points = sample_on_faces(v, np.asarray(faces), count, np.random.default_rng(0))[0]
    return float(np.mean((np.abs(points) > 1.0).any(axis=1)))


def fit_test_head(
    scan: str, vertices_mm: np.ndarray, faces: np.ndarray, mm_per_unit: float, max_share: float
) -> tuple[np.ndarray, float]:
    """A test head, canonical mm (V, 3) -> model units, and the share of its surface outside
    the cube (:func:`outside_share`); a :class:`ScanError` naming the scan beyond
    ``max_share``, a warning below it."""
    if not mm_per_unit > 0:
        raise ValueError(f"mm_per_unit must be > 0, got {mm_per_unit}")
    out = np.asarray(vertices_mm, dtype=np.float64) / mm_per_unit
    share = outside_share(out, faces)
    reach = float(np.abs(out).max())
    if share > max_share:
        raise ScanError(
            scan,
            f"{share:.1%} of the head's surface lies outside the unit cube (max |coordinate| "
            f"{reach:.3f} at {mm_per_unit} mm per unit), more than "
            f"preprocess.close.max_outside_share = {max_share:g}; raise it, or "
            "preprocess.align.cube_margin (retrains)",
        )
    if share > 0:
        log.warning(
            "%s: %.2f%% of the head's surface lies outside the unit cube (max |coordinate| "
            "%.3f): fitted on the part inside it",
            scan,
            100 * share,
            reach,
        )
    return out, share

"""Which boundary loops of an aligned head are neck openings and which are holes.

The neck opening is found by position, not by size: in the head's frame (y up, mm) it lies
below the chin; an opening elsewhere (a crown the scanner did not see, a face hole) is a hole,
filled up to ``preprocess.close.max_hole_mm`` of perimeter or else an error naming the scan and
the place.
"""

from __future__ import annotations

import numpy as np

from i3dmm.contract import ScanError

__all__ = ["loop_centre", "neck_loops", "check_hole_sizes"]


def loop_centre(v: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """Centre (3,) of a boundary loop, its edges' midpoints weighted by their lengths (so a
    finely sampled stretch does not pull it)."""
    a, b = v[loop], v[np.roll(loop, -1)]
    w = np.linalg.norm(b - a, axis=1)
    mid = 0.5 * (a + b)
    return (mid * w[:, None]).sum(axis=0) / w.sum() if w.sum() > 0 else a.mean(axis=0)


def neck_loops(
    v: np.ndarray,
    loops: list[np.ndarray],
    max_hole_mm: float,
    neck_band_mm: float,
    top_y: float | None = None,
) -> list[bool]:
    """Which boundary loops are neck openings, by position: with ``top_y`` (a height in the
    head's frame, y up, mm: the chin's plus ``neck_above_chin_mm``) only loops whose centre
    (:func:`loop_centre`) lies below it qualify (an opening on the crown is a hole, however
    long); of those, the longest, and every one longer than ``max_hole_mm`` that reaches
    within ``neck_band_mm`` of the lowest vertex (a crop through a collar or a hair strand
    leaves several openings at the bottom). Without ``top_y`` every loop qualifies."""
    lengths = [np.linalg.norm(v[lp] - v[np.roll(lp, -1)], axis=1).sum() for lp in loops]
    below = [top_y is None or loop_centre(v, lp)[1] < top_y for lp in loops]
    low = v[:, 1].min()
    candidates = [i for i in range(len(loops)) if below[i]]
    longest = max(candidates, key=lambda i: lengths[i]) if candidates else -1
    return [
        below[i]
        and (i == longest or (lengths[i] > max_hole_mm and v[lp, 1].min() <= low + neck_band_mm))
        for i, lp in enumerate(loops)
    ]


def check_hole_sizes(
    scan: str, v: np.ndarray, holes: list[np.ndarray], max_hole_mm: float, chin_y: float | None
) -> None:
    """Raise :class:`ScanError` naming the scan and the place of the first hole (a boundary loop
    that is not a neck opening) longer than ``max_hole_mm``."""
    for lp in holes:
        perimeter = float(np.linalg.norm(v[lp] - v[np.roll(lp, -1)], axis=1).sum())
        if perimeter <= max_hole_mm:
            continue
        centre = loop_centre(v, lp)
        where = "" if chin_y is None else f", {centre[1] - chin_y:+.0f} mm above the chin"
        raise ScanError(
            scan,
            f"hole of {perimeter:.0f} mm perimeter around {np.round(centre, 1).tolist()} "
            f"(canonical mm, y up{where}): not the neck (a neck opening's centre lies below "
            "the chin + preprocess.close.neck_above_chin_mm) and larger than "
            "preprocess.close.max_hole_mm = "
            f"{max_hole_mm:g}: a part of the head the scanner did not see; raise "
            "max_hole_mm to fill it or complete the scan",
        )

"""Hole closing, watertight repair and normalisation of aligned head meshes.

After alignment the head's longitudinal axis is y. First the mesh is repaired
(:mod:`i3dmm.preprocess.repair`: duplicates, degenerate faces, floaters, non-manifold edges and
vertices, winding). The neck opening (the longest boundary loop below the chin in the head's
frame, and other long loops at the bottom: :func:`neck_loops`; an opening on the crown is a hole
however long) is closed as in the paper: its boundary vertices are extruded
straight down to the smallest y of the head (a wall) and the bottom is covered by a flat patch
(ear-clipped polygon). Other holes up to ``max_hole_mm`` of perimeter are filled by pymeshlab;
a larger one is an error. New faces take their colours from the boundary (no new vertex but
the wall's, which copy the boundary's colours). A head already closed at the neck has no loop
to cap. Finally the head is scaled by the dataset-wide ``mm_per_unit`` into the cube
[-1, 1]^3; the training heads fill it up to ``preprocess.align.cube_margin``, which is the
room left for larger test heads.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from i3dmm.contract import ScanError
from i3dmm.preprocess.openings import check_hole_sizes, neck_loops


@dataclass(frozen=True)
class CloseConfig:
    """Settings of hole closing (config section ``preprocess.close``)."""

    #: The flat neck patch lies this far (mm) below the lowest vertex, so that no wall
    #: triangle is degenerate where the boundary already touches the lowest point.
    patch_drop_mm: float = 0.5
    #: Vertices closer than this (mm) are merged before looking for boundaries.
    merge_tol_mm: float = 1e-4
    #: Connected pieces with fewer than this fraction of the largest piece's faces are
    #: floaters and dropped (1.0: only the largest piece is kept).
    min_piece_fraction: float = 1.0
    #: Holes other than the neck (nostrils, ear canals, under the chin, the top of the hair)
    #: are filled up to this perimeter (mm); a larger hole is an error naming the scan.
    max_hole_mm: float = 250.0
    #: A boundary loop longer than ``max_hole_mm`` that reaches within this distance (mm) of
    #: the head's lowest point is another neck opening and gets its own wall and patch.
    neck_band_mm: float = 15.0
    #: Only a loop whose centre lies below the chin + this (mm, the head's up axis) can be a
    #: neck opening (a bust cut obliquely puts its centre near the chin; a crown hole is far
    #: above); every other loop is a hole.
    neck_above_chin_mm: float = 40.0
    #: A test head may leave the unit cube with at most this share of its surface area (it is
    #: fitted on the part inside: :mod:`i3dmm.preprocess.cube`); training heads must fit.
    max_outside_share: float = 0.05

    def check(self) -> None:
        if self.patch_drop_mm < 0:
            raise ValueError("preprocess.close.patch_drop_mm must be >= 0")
        if self.merge_tol_mm <= 0:
            raise ValueError("preprocess.close.merge_tol_mm must be > 0")
        if not 0 < self.min_piece_fraction <= 1:
            raise ValueError("preprocess.close.min_piece_fraction must be in (0, 1]")
        if not self.max_hole_mm > 0:
            raise ValueError("preprocess.close.max_hole_mm must be > 0")
        if self.neck_band_mm < 0:
            raise ValueError("preprocess.close.neck_band_mm must be >= 0")
        if not 0 <= self.max_outside_share < 1:
            raise ValueError("preprocess.close.max_outside_share must be in [0, 1)")


def merge_duplicates(
    vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, tol: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge vertices within ``tol`` (grid rounding) and drop degenerate faces.

    Texture seams of OBJ files duplicate vertices; merging makes the surface connected.
    Returns (V', 3), (F', 3), (V', 3) (colours of the first merged vertex).
    """
    if tol <= 0:
        raise ValueError(f"tol must be > 0, got {tol}")
    keys = np.round(np.asarray(vertices, dtype=np.float64) / tol).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    f = inverse[np.asarray(faces)]
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f = f[ok]
    # drop exact duplicate faces (same vertex set)
    _, uniq = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    f = f[np.sort(uniq)]
    return np.asarray(vertices)[first], f, np.asarray(colors)[first]


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Boundary loops of a triangle mesh, each as vertex indices (k,) in the order of the
    faces' own directed edges (so a face holds the edge loop[i] -> loop[i + 1]).

    Boundary edges are edges used by exactly one face. A vertex where the boundary pinches
    (two boundary loops touching) appears in several loops.
    """
    f = np.asarray(faces)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    und = np.sort(directed, axis=1)
    _, inv, counts = np.unique(und, axis=0, return_inverse=True, return_counts=True)
    bnd = directed[counts[inv.ravel()] == 1]
    outgoing: dict[int, list[int]] = {}
    for a, b in bnd:
        outgoing.setdefault(int(a), []).append(int(b))
    loops = []
    for start in sorted(outgoing):
        while outgoing.get(start):
            loop = [start]
            v = outgoing[start].pop()
            while v != start:
                loop.append(v)
                nxt = outgoing.get(v)
                if not nxt:
                    raise ValueError("faces: boundary edges do not form closed loops")
                v = nxt.pop()
            loops.extend(_split_at_repeats(loop))
    return loops


def _split_at_repeats(loop: list[int]) -> list[np.ndarray]:
    """Split a closed vertex walk that passes a vertex twice into simple loops."""
    out, stack, where = [], [], {}
    for v in loop:
        if v in where:
            k = where[v]
            cycle = stack[k:]
            for u in cycle[1:]:
                del where[u]
            del stack[k + 1 :]
            out.append(np.array(cycle, dtype=np.int64))
        else:
            where[v] = len(stack)
            stack.append(v)
    out.append(np.array(stack, dtype=np.int64))
    return [c for c in out if len(c) >= 3]


def _signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def ear_clip(poly: np.ndarray) -> np.ndarray | None:
    """Triangulate a simple 2D polygon (k, 2) by ear clipping.

    Returns (k - 2, 3) indices into ``poly`` with the polygon's own orientation, or ``None``
    if no ear is found (self-intersecting polygon).
    """
    poly = np.asarray(poly, dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
        raise ValueError(f"poly must have shape (k>=3, 2), got {poly.shape}")
    sign = 1.0 if _signed_area(poly) >= 0 else -1.0
    idx = list(range(len(poly)))
    tris = []
    guard = 0
    while len(idx) > 3:
        guard += 1
        if guard > 4 * len(poly):
            return None
        k = len(idx)
        P = poly[idx]
        prev, nxt = np.roll(P, 1, axis=0), np.roll(P, -1, axis=0)
        cross = (P[:, 0] - prev[:, 0]) * (nxt[:, 1] - P[:, 1]) - (P[:, 1] - prev[:, 1]) * (
            nxt[:, 0] - P[:, 0]
        )
        convex = np.flatnonzero(sign * cross > 1e-12)
        # try the sharpest-free ears first: largest convex cross product
        found = False
        for c in convex[np.argsort(-sign * cross[convex])]:
            a, b, d = P[(c - 1) % k], P[c], P[(c + 1) % k]
            others = np.delete(P, [(c - 1) % k, c, (c + 1) % k], axis=0)
            if len(others):
                # strict point-in-triangle test for the remaining vertices
                def side(p, q, r):
                    return (q[0] - p[0]) * (r[:, 1] - p[1]) - (q[1] - p[1]) * (r[:, 0] - p[0])

                s1 = sign * side(a, b, others)
                s2 = sign * side(b, d, others)
                s3 = sign * side(d, a, others)
                if np.any((s1 > 0) & (s2 > 0) & (s3 > 0)):
                    continue
            tris.append((idx[(c - 1) % k], idx[c], idx[(c + 1) % k]))
            del idx[c]
            found = True
            break
        if not found:
            return None
    tris.append(tuple(idx))
    return np.array(tris, dtype=np.int64)


def _bottom_ids(xz: np.ndarray) -> np.ndarray:
    """Index of the bottom vertex under each boundary vertex (m,): consecutive boundary
    vertices straight above one another (same x, z: a vertical step of a staircase cut) share
    one, so that the patch has no coincident vertices."""
    same_next = np.all(np.abs(xz - np.roll(xz, -1, axis=0)) <= 1e-9, axis=1)
    ids = np.concatenate([[0], np.cumsum(~same_next[:-1])])
    if same_next[-1] and ids[-1] != 0:
        ids[ids == ids[-1]] = 0  # the last run continues the first one
    _, ids = np.unique(ids, return_inverse=True)
    return ids


def _cap(v: np.ndarray, c: np.ndarray, lp: np.ndarray, y0: float, n: int):
    """Wall from loop ``lp`` straight down to ``y0`` plus a flat patch: new vertices (m, 3),
    their colours (m', 3) and faces; ``n`` is the index of the first new vertex."""
    b, b1 = lp, np.roll(lp, -1)
    ids = _bottom_ids(v[b][:, [0, 2]])
    first = np.unique(ids, return_index=True)[1]
    m = len(first)
    low = v[b[first]].copy()
    low[:, 1] = y0
    new_v, new_c = [low], [c[b[first]]]
    p, p1 = n + ids, n + np.roll(ids, -1)
    step = p != p1
    # the mesh holds b -> b1, so the wall uses b1 -> b
    new_f = [np.stack([b1, b, p], axis=1), np.stack([b1, p, p1], axis=1)[step]]
    # bottom loop is used as p -> p1 by the wall: the patch runs the reverse way
    order = (n + np.arange(m))[::-1]
    poly = low[::-1][:, [0, 2]]
    tris = ear_clip(poly) if m >= 3 else None
    if tris is None or abs(_signed_area(poly)) < 1e-9:
        new_v.append(low.mean(axis=0)[None])
        new_c.append(c[b].mean(axis=0).round().astype(np.uint8)[None])
        new_f.append(np.stack([order, np.roll(order, -1), np.full(m, n + m)], axis=1))
    else:
        new_f.append(order[tris])
    return np.concatenate(new_v), np.concatenate(new_c), np.concatenate(new_f)


def close_loops(
    scan: str,
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray,
    cfg: CloseConfig,
    chin_y: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, list[float]]:
    """Close all boundary loops of an aligned head (y up, mm; ``chin_y`` the chin's height).

    Neck openings (:func:`neck_loops`) are extruded to ``min(y) - cfg.patch_drop_mm`` and
    capped with a flat patch (the paper's closing); the other holes are filled by
    :func:`i3dmm.preprocess.repair.fill_holes` up to ``cfg.max_hole_mm`` of perimeter.
    vertices (V, 3), faces (F, 3), colors (V, 3) uint8 -> closed (V', 3), (F', 3), (V', 3),
    the number of neck openings and the filled holes' perimeters (mm).
    """
    from i3dmm.preprocess.repair import fill_holes

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    c = np.asarray(colors, dtype=np.uint8)
    try:
        loops = boundary_loops(f)
    except ValueError as exc:
        raise ScanError(scan, f"cannot close holes: {exc}") from exc
    if not loops:
        return v, f, c, 0, []
    neck_y = None if chin_y is None else chin_y + cfg.neck_above_chin_mm
    is_neck = neck_loops(v, loops, cfg.max_hole_mm, cfg.neck_band_mm, neck_y)
    holes = [lp for lp, neck in zip(loops, is_neck, strict=True) if not neck]
    check_hole_sizes(scan, v, holes, cfg.max_hole_mm, chin_y)
    y0 = v[:, 1].min() - cfg.patch_drop_mm
    new_v, new_f, new_c = [v], [f], [c]
    n = len(v)
    for lp in [lp for lp, neck in zip(loops, is_neck, strict=True) if neck]:
        cv, cc, cf = _cap(v, c, lp, y0, n)
        new_v.append(cv)
        new_c.append(cc)
        new_f.append(cf)
        n += len(cv)
    v, f, c = np.concatenate(new_v), np.concatenate(new_f), np.concatenate(new_c)
    v, f, c, perims = fill_holes(scan, v, f, c, holes, cfg.max_hole_mm)
    return v, f, c, int(sum(is_neck)), perims


def close_neck(
    vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, cfg: CloseConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`close_loops` without its counts: closed (V', 3), (F', 3), (V', 3)."""
    v, f, c, _, _ = close_loops("?", vertices, faces, colors, cfg)
    return v, f, c


def repair(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray):
    """The closed head as a ``trimesh.Trimesh`` (uint8 vertex colours), consistently wound
    (pymeshlab ``meshing_re_orient_faces_coherently`` where trimesh finds it is not) and
    outward facing (inverted when its volume is negative)."""
    import trimesh

    from i3dmm.preprocess.repair import from_meshset, to_meshset

    mesh = trimesh.Trimesh(
        vertices=vertices, faces=faces, vertex_colors=np.asarray(colors), process=False
    )
    if not mesh.is_winding_consistent:
        ms = to_meshset(vertices, faces, colors)
        ms.meshing_re_orient_faces_coherently()
        v, f, c = from_meshset(ms)
        mesh = trimesh.Trimesh(vertices=v, faces=f, vertex_colors=c, process=False)
    if mesh.is_winding_consistent and mesh.volume < 0:
        mesh.invert()
    return mesh


def check_closed(scan: str, mesh) -> None:
    """Raise :class:`ScanError` naming the defect unless the mesh is watertight, consistently
    wound and of positive volume."""
    if not mesh.is_watertight:
        edges = np.sort(mesh.edges, axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        raise ScanError(
            scan,
            f"closed head is not watertight ({int(np.sum(counts == 1))} boundary edges, "
            f"{int(np.sum(counts > 2))} non-manifold edges left after repair)",
        )
    if not mesh.is_winding_consistent:
        raise ScanError(scan, "closed head is not consistently wound (self-overlapping faces)")
    if not mesh.volume > 0:
        raise ScanError(scan, f"closed head has non-positive volume {mesh.volume:.3g}")


def normalise(scan: str, vertices_mm: np.ndarray, mm_per_unit: float) -> np.ndarray:
    """Canonical-frame mm (V, 3) -> model units; raises :class:`ScanError` outside [-1, 1]^3."""
    if not mm_per_unit > 0:
        raise ValueError(f"mm_per_unit must be > 0, got {mm_per_unit}")
    out = np.asarray(vertices_mm, dtype=np.float64) / mm_per_unit
    reach = float(np.abs(out).max())
    if reach > 1.0:
        raise ScanError(
            scan,
            f"head does not fit the unit cube (max |coordinate| {reach:.3f} at "
            f"{mm_per_unit} mm per unit): more than the room left by "
            "preprocess.align.cube_margin; raise it or preprocess.align.mm_per_unit",
        )
    return out


def close_head_report(
    scan: str,
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray,
    raw_to_canonical: np.ndarray,
    mm_per_unit: float,
    cfg: CloseConfig,
    chin: np.ndarray | None = None,
    test_scan: bool = False,
):
    """Cropped raw head -> watertight head in the model frame, with what the repair did.

    vertices (V, 3) raw mesh coordinates, faces (F, 3), colors (V, 3) uint8,
    raw_to_canonical (4, 4) raw mesh coordinates -> canonical mm, ``chin`` (3,) the chin
    landmark in raw mesh coordinates (the neck opening is the one below it); a ``test_scan``
    may leave the cube (:func:`i3dmm.preprocess.cube.fit_test_head`). Order: repair
    (:func:`i3dmm.preprocess.repair.clean_mesh`), neck caps and small holes
    (:func:`close_loops`), winding (:func:`repair`), checks, scaling (:func:`normalise`).
    Returns the closed ``trimesh.Trimesh`` (model units, vertex colours), the (4, 4) raw ->
    model matrix and the :class:`i3dmm.preprocess.repair.RepairReport`.
    """
    from i3dmm.geometry.transforms import apply
    from i3dmm.preprocess.cube import fit_test_head
    from i3dmm.preprocess.repair import clean_mesh, report_self_intersections

    M = np.asarray(raw_to_canonical, dtype=np.float64)
    if M.shape != (4, 4):
        raise ValueError(f"raw_to_canonical must be (4, 4), got {M.shape}")
    v = apply(M, vertices)
    v, f, c, rep = clean_mesh(scan, v, faces, colors, cfg.merge_tol_mm, cfg.min_piece_fraction)
    chin_y = None if chin is None else float(apply(M, np.asarray(chin, float)[None])[0, 1])
    v, f, c, rep.neck_openings, rep.holes_closed = close_loops(scan, v, f, c, cfg, chin_y)
    mesh = repair(v, f, c)
    check_closed(scan, mesh)
    rep.self_intersecting_faces = report_self_intersections(scan, mesh.vertices, mesh.faces)
    if test_scan:
        mesh.vertices, rep.outside_share = fit_test_head(
            scan, mesh.vertices, mesh.faces, mm_per_unit, cfg.max_outside_share
        )
    else:
        mesh.vertices = normalise(scan, mesh.vertices, mm_per_unit)
    S = np.diag([1.0 / mm_per_unit] * 3 + [1.0])
    return mesh, S @ M, rep


def close_head(
    scan: str,
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray,
    raw_to_canonical: np.ndarray,
    mm_per_unit: float,
    cfg: CloseConfig,
):
    """:func:`close_head_report` without the report: (closed mesh, (4, 4) raw -> model)."""
    mesh, M, _ = close_head_report(
        scan, vertices, faces, colors, raw_to_canonical, mm_per_unit, cfg
    )
    return mesh, M

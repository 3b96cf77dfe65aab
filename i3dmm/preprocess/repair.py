"""Mesh repair before hole closing, with pymeshlab's filters, in this order:

1. merge vertices closer than ``merge_tol_mm`` (texture seams, scanner tiles), drop exact
   duplicate vertices (``meshing_merge_close_vertices``, ``meshing_remove_duplicate_vertices``);
2. drop degenerate faces (zero area up to rounding: a repeated vertex, collinear vertices)
   and duplicate faces (same three vertices) (``meshing_remove_duplicate_faces``,
   ``meshing_remove_null_faces``);
3. drop floaters: connected pieces with fewer than ``min_piece_fraction`` of the largest
   piece's faces (``meshing_remove_connected_component_by_face_number``);
4. non-manifold edges (more than two faces on an edge: the fewest faces that make it manifold
   are removed, leaving small holes) and non-manifold vertices (two fans meeting at one vertex:
   the vertex is split), repeated until none is left (``meshing_repair_non_manifold_edges``,
   ``meshing_repair_non_manifold_vertices``);
5. consistent winding (``meshing_re_orient_faces_coherently``), then step 3 again (step 4 can
   cut off pieces).

Holes are closed afterwards (:mod:`i3dmm.preprocess.closing`): the neck opening(s) by the
paper's wall and patch, the small holes left (nostrils, ear canals, under the chin, the top of
the hair) with ``meshing_close_holes`` up to ``max_hole_mm`` of perimeter. Vertex colours are
kept by every filter (no filter adds vertices).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from i3dmm.contract import ScanError


@dataclass
class RepairReport:
    """What the repair did to one mesh (counts, for the log and the QA record)."""

    merged_vertices: int = 0
    duplicate_faces: int = 0
    degenerate_faces: int = 0
    pieces_dropped: int = 0
    non_manifold_edges: int = 0
    non_manifold_vertices: int = 0
    winding_fixed: bool = False
    holes_closed: list[float] = field(default_factory=list)
    neck_openings: int = 0
    self_intersecting_faces: int = 0
    outside_share: float = 0.0

    def summary(self) -> str:
        holes = ", ".join(f"{p:.0f}" for p in self.holes_closed) or "none"
        return (
            f"merged {self.merged_vertices} vertices, dropped {self.duplicate_faces} duplicate "
            f"and {self.degenerate_faces} degenerate faces and {self.pieces_dropped} pieces, "
            f"repaired {self.non_manifold_edges} non-manifold edges and "
            f"{self.non_manifold_vertices} vertices, winding "
            f"{'fixed' if self.winding_fixed else 'consistent'}, {self.neck_openings} neck "
            f"opening(s) capped, small holes closed (perimeter mm): {holes}, "
            f"{self.self_intersecting_faces} self-intersecting faces, "
            f"{self.outside_share:.2%} of the surface outside the cube"
        )


def self_intersecting_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) bool: the faces of a mesh (V, 3), (F, 3) that cut through another face
    (pymeshlab ``compute_selection_by_self_intersections_per_face``)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    return np.asarray(ms.current_mesh().face_selection_array(), dtype=bool)


def report_self_intersections(scan: str, vertices: np.ndarray, faces: np.ndarray) -> int:
    """The number of faces of a closed head (V, 3) mm, (F, 3) that cut through others, with
    a warning saying where (a patch or wall through the head makes its inside ambiguous)."""
    import logging

    bad = self_intersecting_faces(vertices, faces)
    if bad.any():
        at = np.round(np.asarray(vertices)[np.asarray(faces)[bad]].reshape(-1, 3).mean(axis=0), 1)
        at = at.tolist()
        logging.getLogger(__name__).warning(
            "%s: %d of %d faces of the closed head intersect others, around %s (canonical mm)",
            scan,
            int(bad.sum()),
            len(bad),
            at,
        )
    return int(bad.sum())


def to_meshset(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray):
    """(V, 3) vertices, (F, 3) faces, (V, 3) uint8 colours -> ``pymeshlab.MeshSet``."""
    import pymeshlab

    rgba = np.concatenate(
        [np.asarray(colors, np.float64)[:, :3] / 255.0, np.ones((len(colors), 1))], axis=1
    )
    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(
            vertex_matrix=np.asarray(vertices, np.float64),
            face_matrix=np.asarray(faces, np.int32),
            v_color_matrix=rgba,
        )
    )
    return ms


def from_meshset(ms) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The current mesh of a ``pymeshlab.MeshSet`` -> (V, 3), (F, 3) int64, (V, 3) uint8."""
    m = ms.current_mesh()
    col = (m.vertex_color_matrix()[:, :3] * 255.0).round().clip(0, 255).astype(np.uint8)
    return m.vertex_matrix().copy(), m.face_matrix().astype(np.int64), col


def _faces(ms) -> int:
    return int(ms.current_mesh().face_number())


def _drop_floaters(ms, fraction: float) -> int:
    """Step 3: drop pieces smaller than ``fraction`` of the largest; returns pieces dropped."""
    from i3dmm.geometry.pieces import face_pieces

    v, f, _ = from_meshset(ms)
    if len(f) == 0:
        return 0
    sizes = np.bincount(face_pieces(f, len(v)))
    keep = int(np.ceil(fraction * sizes.max()))
    dropped = int(np.sum(sizes < keep))
    if dropped:
        ms.meshing_remove_connected_component_by_face_number(mincomponentsize=keep)
        ms.meshing_remove_unreferenced_vertices()
    return dropped


def _winding_consistent(ms) -> bool:
    import trimesh

    v, f, _ = from_meshset(ms)
    return bool(trimesh.Trimesh(v, f, process=False).is_winding_consistent)


def clean_mesh(
    scan: str,
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray,
    merge_tol_mm: float,
    min_piece_fraction: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, RepairReport]:
    """Steps 1-5 of the module docstring on a mesh in mm.

    vertices (V, 3), faces (F, 3), colors (V, 3) uint8 -> cleaned (V', 3), (F', 3), (V', 3)
    and a :class:`RepairReport`. Raises :class:`ScanError` when non-manifold elements remain
    or nothing is left.
    """
    import pymeshlab

    if len(faces) == 0:
        raise ScanError(scan, "mesh has no triangles")
    rep = RepairReport()
    faces = np.asarray(faces)
    vertices = np.asarray(vertices, dtype=np.float64)
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    # zero area up to rounding (pymeshlab's null-face filter wants exactly zero)
    degenerate = area <= 1e-12 * float(np.ptp(vertices, axis=0).max()) ** 2
    faces = faces[~degenerate]
    ms = to_meshset(vertices, faces, colors)
    n0 = ms.current_mesh().vertex_number()
    ms.meshing_merge_close_vertices(threshold=pymeshlab.PureValue(merge_tol_mm))
    ms.meshing_remove_duplicate_vertices()
    rep.merged_vertices = n0 - ms.current_mesh().vertex_number()
    f0 = _faces(ms)
    ms.meshing_remove_duplicate_faces()
    rep.duplicate_faces = f0 - _faces(ms)
    f0 = _faces(ms)
    ms.meshing_remove_null_faces()
    rep.degenerate_faces = int(degenerate.sum()) + f0 - _faces(ms)
    ms.meshing_remove_unreferenced_vertices()
    rep.pieces_dropped = _drop_floaters(ms, min_piece_fraction)
    for _ in range(5):
        topo = ms.get_topological_measures()
        ne, nv = topo["non_two_manifold_edges"], topo["non_two_manifold_vertices"]
        if ne == 0 and nv == 0:
            break
        rep.non_manifold_edges += ne
        rep.non_manifold_vertices += nv
        ms.meshing_repair_non_manifold_edges(method=0)
        ms.meshing_repair_non_manifold_vertices(vertdispratio=0.0)
        ms.meshing_remove_unreferenced_vertices()
    else:
        raise ScanError(scan, f"mesh repair: {ne} non-manifold edges and {nv} vertices remain")
    rep.winding_fixed = not _winding_consistent(ms)
    if rep.winding_fixed:
        ms.meshing_re_orient_faces_coherently()
    rep.pieces_dropped += _drop_floaters(ms, min_piece_fraction)
    v, f, c = from_meshset(ms)
    if len(f) == 0:
        raise ScanError(scan, "mesh repair left no triangles")
    return v, f, c, rep


def fill_holes(
    scan: str,
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray,
    loops: list[np.ndarray],
    max_hole_mm: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[float]]:
    """Close the boundary ``loops`` (vertex index arrays) with ``meshing_close_holes``.

    Every loop must have a perimeter of at most ``max_hole_mm`` (else :class:`ScanError`
    naming the hole). Returns the closed (V, 3), (F', 3), (V, 3) and the perimeters (mm).
    """
    v = np.asarray(vertices, dtype=np.float64)
    perims = [float(np.linalg.norm(v[lp] - v[np.roll(lp, -1)], axis=1).sum()) for lp in loops]
    for lp, p in zip(loops, perims, strict=True):
        if p > max_hole_mm:
            at = np.round(v[lp].mean(axis=0), 1).tolist()
            raise ScanError(
                scan,
                f"hole of {p:.0f} mm perimeter around {at} (canonical mm) is larger than "
                f"preprocess.close.max_hole_mm = {max_hole_mm:g}",
            )
    if not loops:
        return v, np.asarray(faces), np.asarray(colors), []
    ms = to_meshset(v, faces, colors)
    # A pinched boundary (two holes meeting at a vertex) is split first: the filter walks
    # manifold borders only.
    ms.meshing_repair_non_manifold_vertices(vertdispratio=0.0)
    ms.meshing_close_holes(
        maxholesize=sum(len(lp) for lp in loops) + 1, selfintersection=False, refinehole=False
    )
    out_v, out_f, out_c = from_meshset(ms)
    return out_v, out_f, out_c, perims

"""Measuring the scanner defects of a raw scan mesh (shared by the generator tests and the
preprocessing probe): duplicate and degenerate faces, non-manifold edges and vertices,
inconsistent winding, boundary loops and their places, components."""

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


def clean_faces(faces: np.ndarray, verts: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Faces without duplicates (by vertex set) and zero-area faces; the number of each."""
    srt = np.sort(faces, axis=1)
    _, first = np.unique(srt, axis=0, return_index=True)
    keep = np.zeros(len(faces), bool)
    keep[first] = True
    n_dup = int(len(faces) - keep.sum())
    tri = verts[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    scale = np.ptp(verts, axis=0).max()
    degenerate = (srt[:, 0] == srt[:, 1]) | (srt[:, 1] == srt[:, 2]) | (area < 1e-9 * scale**2)
    n_deg = int(degenerate.sum())
    return faces[keep & ~degenerate], n_dup, n_deg


def edge_face_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges (E, 2) and how many faces use each (E,)."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)


def misoriented_edges(faces: np.ndarray) -> int:
    """Edges with exactly two faces that traverse them in the same direction."""
    d = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    und = np.sort(d, axis=1)
    uniq, inv, counts = np.unique(und, axis=0, return_inverse=True, return_counts=True)
    forward = (d[:, 0] < d[:, 1]).astype(int)
    fsum = np.bincount(inv.ravel(), weights=forward, minlength=len(uniq))
    two = counts == 2
    return int(np.sum(two & (fsum != 1)))


def nonmanifold_vertices(verts: np.ndarray, faces: np.ndarray) -> int:
    """Vertices where separate fans of faces meet (not on non-manifold edges), by pymeshlab."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(verts, faces))
    ms.compute_selection_by_non_manifold_per_vertex()
    return int(ms.current_mesh().selected_vertex_number())


def boundary_loops(faces: np.ndarray, n_verts: int) -> list[np.ndarray]:
    """Vertex ids of each connected set of boundary edges (edges with one face)."""
    edges, counts = edge_face_counts(faces)
    b = edges[counts == 1]
    if len(b) == 0:
        return []
    g = coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(n_verts, n_verts))
    _, label = connected_components(g, directed=False)
    on = np.unique(b)
    return [on[label[on] == k] for k in np.unique(label[on])]


def census(verts: np.ndarray, faces: np.ndarray) -> dict:
    """Defect counts of a mesh: ``duplicate_faces``, ``degenerate_faces`` and, on the faces
    left after dropping those, ``nonmanifold_edges``, ``nonmanifold_vertices``,
    ``misoriented_edges`` and ``loops`` (boundary loops' vertex ids)."""
    verts = np.asarray(verts, float)
    faces = np.asarray(faces, np.int64)
    good, n_dup, n_deg = clean_faces(faces, verts)
    _, counts = edge_face_counts(good)
    return {
        "duplicate_faces": n_dup,
        "degenerate_faces": n_deg,
        "nonmanifold_edges": int(np.sum(counts > 2)),
        "nonmanifold_vertices": nonmanifold_vertices(verts, good),
        "misoriented_edges": misoriented_edges(good),
        "loops": boundary_loops(good, len(verts)),
    }

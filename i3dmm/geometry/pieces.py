"""Connected pieces of triangle meshes: labels, sub-meshes, the largest piece, and how many
faces use each edge.

Plain arrays: ``vertices`` (V, 3), ``faces`` (F, 3) int; faces sharing a vertex are connected.
"""

from __future__ import annotations

import numpy as np


def face_pieces(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Connected-component label per face (F,) (faces sharing a vertex are connected)."""
    from scipy.sparse import bmat, coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces)
    rows = np.repeat(np.arange(len(f)), 3)
    adj = coo_matrix((np.ones(len(rows)), (rows, f.ravel())), shape=(len(f), n_vertices)).tocsr()
    # Bipartite face-vertex graph: components over faces and vertices together.
    graph = bmat([[None, adj], [adj.T, None]]).tocsr()
    _, labels = connected_components(graph, directed=False)
    return labels[: len(f)]


def edge_uses(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The undirected edges of ``faces`` (F, 3), each once as (E, 2) int64 with the smaller
    vertex id first (sorted rows), and how many faces use each (E,): 1 on an open boundary, 2
    inside a closed surface, more at non-manifold edges."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    return np.unique(edges, axis=0, return_counts=True)


def kept_faces(
    n_vertices: int, faces: np.ndarray, keep_faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The faces in the boolean mask ``keep_faces`` (F,) re-indexed to their used vertices:
    (faces (F', 3), used vertex ids (V',)); take ``x[used]`` of any per-vertex array ``x``."""
    f = faces[keep_faces]
    used = np.unique(f)
    remap = np.full(n_vertices, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return remap[f], used


def submesh(
    vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, keep_faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keep the faces in the boolean mask ``keep_faces`` (F,), drop unused vertices."""
    f, used = kept_faces(len(vertices), faces, keep_faces)
    return vertices[used], f, colors[used]


def largest_piece(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The connected piece with the most faces: (vertices (V', 3), faces (F', 3)), unused
    vertices dropped. A mesh without faces comes back as it is."""
    if len(faces) == 0:
        return vertices, faces
    labels = face_pieces(faces, len(vertices))
    f, used = kept_faces(len(vertices), faces, labels == np.bincount(labels).argmax())
    return vertices[used], f

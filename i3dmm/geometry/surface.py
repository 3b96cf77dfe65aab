"""Surface queries on triangle meshes: area sampling, exact signed distance, closest points.

All functions take plain arrays: ``vertices`` (V, 3) float, ``faces`` (F, 3) int. Barycentric
coordinates follow open3d's ``primitive_uvs`` convention: a point on face ``f`` with
coordinates ``(u, v)`` is ``(1 - u - v) * V[f0] + u * V[f1] + v * V[f2]``.

The signed distance is exact for a closed (watertight) mesh: the unsigned distance is the
distance to the closest point on the triangles (open3d ``RaycastingScene``, an Embree BVH), and
the sign comes from ray-parity occupancy, as in ``RaycastingScene.compute_signed_distance``: one
ray per point, and a vote of several rays for the few points where that ray disagrees with the
side of the closest face (a ray through an edge, a closest point on a sharp edge). The
closest-point query is shared with the colour look-up instead of being run twice. Points are
queried in Morton (Z-curve) order, which makes the BVH traversals coherent (about 1.3x faster).
Negative inside, as in DeepSDF.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _check_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise ValueError(f"vertices must have shape (V, 3) with V > 0, got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"faces must have shape (F, 3) with F > 0, got {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must be integer indices, got dtype {faces.dtype}")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"faces index vertices outside [0, {len(vertices)})")
    if not np.all(np.isfinite(vertices)):
        raise ValueError("vertices must be finite")
    return vertices, faces


def _check_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"{name} must be finite")
    return points


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas, (F,) float64."""
    vertices, faces = _check_mesh(vertices, faces)
    v = vertices.astype(np.float64)
    e1 = v[faces[:, 1]] - v[faces[:, 0]]
    e2 = v[faces[:, 2]] - v[faces[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def sample_on_faces(
    vertices: np.ndarray,
    faces: np.ndarray,
    count: int,
    rng: np.random.Generator,
    candidates: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points uniformly distributed by area on the mesh (or on the faces ``candidates``).

    Args:
        vertices: (V, 3); faces: (F, 3).
        count: number of points (>= 0).
        rng: numpy generator (the only source of randomness).
        candidates: optional (C,) face indices to restrict the sampling to.

    Returns:
        points (count, 3) float64, face ids (count,) int64, barycentric (count, 2) float64 in
        open3d's ``(u, v)`` convention. Points are grouped by face (in ``candidates`` order),
        not shuffled.
    """
    vertices, faces = _check_mesh(vertices, faces)
    if not isinstance(count, int | np.integer) or count < 0:
        raise ValueError(f"count must be a non-negative integer, got {count!r}")
    ids = np.arange(len(faces)) if candidates is None else np.asarray(candidates, dtype=np.int64)
    if ids.ndim != 1 or len(ids) == 0:
        raise ValueError("candidates must be a non-empty (C,) array of face indices")
    area = face_areas(vertices, faces[ids])
    total = area.sum()
    if not total > 0:
        raise ValueError("faces to sample from have zero total area")
    # Per-face counts ~ Multinomial(count, area share): the same law as ``count`` independent
    # area-weighted picks, without a binary search per point. Ids come out sorted by face.
    per_face = rng.multinomial(count, area / total)
    face_ids = np.repeat(ids, per_face)
    # Uniform on a triangle: fold the unit square onto the lower triangle.
    uv = rng.random((count, 2))
    flip = uv.sum(axis=1) > 1.0
    uv[flip] = 1.0 - uv[flip]
    return barycentric_points(vertices, faces, face_ids, uv), face_ids, uv


def barycentric_points(
    vertices: np.ndarray, faces: np.ndarray, face_ids: np.ndarray, uv: np.ndarray
) -> np.ndarray:
    """(N, 3) points at barycentric ``uv`` (N, 2) on faces ``face_ids`` (N,)."""
    return interpolate_on_faces(np.asarray(vertices, dtype=np.float64), faces, face_ids, uv)


def interpolate_on_faces(
    values: np.ndarray, faces: np.ndarray, face_ids: np.ndarray, uv: np.ndarray
) -> np.ndarray:
    """Interpolate per-vertex ``values`` (V, C) at barycentric ``uv`` (N, 2) of ``face_ids``.

    Returns (N, C) in the dtype of ``values`` promoted with float32.
    """
    values = np.asarray(values)
    faces = np.asarray(faces)
    face_ids = np.asarray(face_ids)
    uv = np.asarray(uv)
    if values.ndim != 2:
        raise ValueError(f"values must have shape (V, C), got {values.shape}")
    if uv.ndim != 2 or uv.shape[1] != 2 or len(uv) != len(face_ids):
        raise ValueError(f"uv must have shape (N, 2) matching face_ids, got {uv.shape}")
    dtype = np.promote_types(values.dtype, np.float32)
    tri = faces[face_ids]
    u = uv[:, :1].astype(dtype)
    v = uv[:, 1:2].astype(dtype)
    vals = values.astype(dtype, copy=False)
    return (1 - u - v) * vals[tri[:, 0]] + u * vals[tri[:, 1]] + v * vals[tri[:, 2]]


@dataclass(frozen=True)
class SurfaceQuery:
    """Result of :func:`query_surface` for N points.

    ``sdf`` (N,) float32 (negative inside), ``closest`` (N, 3) float32 closest surface points,
    ``face_ids`` (N,) int64 and ``uv`` (N, 2) float32 barycentric coordinates of them.
    """

    sdf: np.ndarray
    closest: np.ndarray
    face_ids: np.ndarray
    uv: np.ndarray


def _scene(vertices: np.ndarray, faces: np.ndarray):
    from .open3d_import import open3d

    o3d = open3d()

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)),
    )
    return scene


def _spread_bits(x: np.ndarray) -> np.ndarray:
    """Insert two zero bits between the low 10 bits of uint32 ``x`` (Morton code helper)."""
    x = x & np.uint32(0x3FF)
    x = (x | (x << np.uint32(16))) & np.uint32(0x030000FF)
    x = (x | (x << np.uint32(8))) & np.uint32(0x0300F00F)
    x = (x | (x << np.uint32(4))) & np.uint32(0x030C30C3)
    return (x | (x << np.uint32(2))) & np.uint32(0x09249249)


def morton_order(points: np.ndarray) -> np.ndarray:
    """Permutation (N,) that sorts ``points`` (N, 3) along a 30-bit Morton (Z-order) curve.

    Spatially coherent queries traverse the BVH with far fewer cache misses.
    """
    points = _check_points(points)
    lo = points.min(axis=0)
    span = np.maximum(points.max(axis=0) - lo, 1e-12)
    grid = ((points - lo) * (1023.0 / span)).astype(np.uint32)
    code = (
        _spread_bits(grid[:, 0])
        | (_spread_bits(grid[:, 1]) << np.uint32(1))
        | (_spread_bits(grid[:, 2]) << np.uint32(2))
    )
    return np.argsort(code)  # introsort: deterministic, and 5x faster than a stable sort


def _occupancy(scene, vertices, faces, q32, offset, face_ids, sign_rays: int, nthreads: int):
    """Inside (N,) bool by ray parity: one ray decides where it agrees with the side of the
    closest face; the points where the two disagree (ray through an edge, closest point on an
    edge or vertex of a sharp fold) get the full vote of ``sign_rays`` rays."""
    from .open3d_import import open3d

    o3d = open3d()

    q = o3d.core.Tensor(q32)
    occupied = scene.compute_occupancy(q, nthreads=nthreads, nsamples=1).numpy() > 0.5
    if sign_rays > 1 and len(q32) > 0:
        v = vertices.astype(np.float32)
        normal = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
        behind = np.einsum("ij,ij->i", offset, normal[face_ids]) < 0
        disputed = behind != occupied
        if disputed.mean() > 0.5:  # faces wound inwards: compare with the flipped side
            disputed = ~disputed
        if disputed.any():
            sub = o3d.core.Tensor(np.ascontiguousarray(q32[disputed]))
            vote = scene.compute_occupancy(sub, nthreads=nthreads, nsamples=sign_rays).numpy()
            occupied[disputed] = vote > 0.5
    return occupied


def query_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    points: np.ndarray,
    sign_rays: int = 3,
    nthreads: int = 0,
    coherent: bool = True,
) -> SurfaceQuery:
    """Exact signed distance and closest point of ``points`` (N, 3) to a closed mesh.

    Inside/outside by ray parity: one ray per point, and a vote of ``sign_rays`` (odd) rays for
    the points where that ray disagrees with the side of the closest face (``sign_rays=1``: one
    ray only). ``nthreads`` 0 lets open3d use all cores. ``coherent`` queries the points in
    Morton order (results still in input order); pass False for points already sorted so.
    Computation is in float32 (open3d's only query type).
    """
    from .open3d_import import open3d

    o3d = open3d()

    vertices, faces = _check_mesh(vertices, faces)
    points = _check_points(points)
    if not isinstance(sign_rays, int) or sign_rays < 1 or sign_rays % 2 == 0:
        raise ValueError(f"sign_rays must be a positive odd integer, got {sign_rays!r}")
    if not isinstance(nthreads, int) or nthreads < 0:
        raise ValueError(f"nthreads must be a non-negative integer, got {nthreads!r}")
    if coherent and len(points) > 1:
        order = morton_order(points)
        res = query_surface(vertices, faces, points[order], sign_rays, nthreads, coherent=False)
        inv = np.empty_like(order)
        inv[order] = np.arange(len(order))
        return SurfaceQuery(
            sdf=res.sdf[inv], closest=res.closest[inv], face_ids=res.face_ids[inv], uv=res.uv[inv]
        )
    scene = _scene(vertices, faces)
    q32 = np.ascontiguousarray(points, dtype=np.float32)
    q = o3d.core.Tensor(q32)
    res = scene.compute_closest_points(q, nthreads=nthreads)
    closest = res["points"].numpy()
    face_ids = res["primitive_ids"].numpy().astype(np.int64)
    offset = q32 - closest
    occupied = _occupancy(scene, vertices, faces, q32, offset, face_ids, sign_rays, nthreads)
    dist = np.sqrt(np.einsum("ij,ij->i", offset, offset))
    return SurfaceQuery(
        sdf=np.where(occupied, -dist, dist),
        closest=closest,
        face_ids=face_ids,
        uv=res["primitive_uvs"].numpy(),
    )

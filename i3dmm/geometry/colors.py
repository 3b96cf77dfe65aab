"""Colours of meshes: texture images, bilinear texture look-ups, colours at vertices and at
surface points (barycentric, open3d's ``primitive_uvs`` convention as in :mod:`.surface`).

One path for every stage: a textured mesh is coloured from its texture image at the point's
UV, a mesh with vertex (or face) colours from those; no colour is ``None`` (callers choose the
fallback). A preprocessed head keeps its scan's texture as per-corner texture coordinates
beside the mesh (:func:`transfer_face_tex_coords` carries them from the raw scan to the crop
and to the closed head); its faces without texture (the hole-closing patches) are coloured by
the vertex colours they took from the boundary.
"""

from __future__ import annotations

import numpy as np

from i3dmm.contract.meshfile import rgb8_image
from i3dmm.geometry.surface import interpolate_on_faces

#: Grey (uint8) given to meshes without any colour where a colour is required.
GREY = 180


def wrap_uv(uv: np.ndarray) -> np.ndarray:
    """Texture coordinates (N, 2) outside [0, 1] moved into it by whole periods: the texture
    repeats, as OBJ/MTL (``-clamp off``, the default) and glTF (``REPEAT``, the default
    sampler) define it; coordinates in [0, 1] (1 included) stay."""
    uv = np.asarray(uv, dtype=np.float64)
    outside = (uv < 0.0) | (uv > 1.0)
    return np.where(outside, uv - np.floor(uv), uv)


def bilinear_sample(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear texture look-up.

    Args:
        image: (H, W, C) uint8 or float texture; row 0 is the top of the image.
        uv: (N, 2) texture coordinates, OBJ convention (u right, v up); outside [0, 1] the
            texture repeats (:func:`wrap_uv`); inside, the look-up stops at the image's border
            (ours: the opposite border does not bleed in at u or v = 0 or 1).

    Returns:
        (N, C) float32, uint8 images scaled to [0, 1].
    """
    image = np.asarray(image)
    uv = np.asarray(uv, dtype=np.float64)
    if image.ndim != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"image must have shape (H, W, C), got {image.shape}")
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must have shape (N, 2), got {uv.shape}")
    uv = wrap_uv(uv)
    h, w = image.shape[:2]

    def img(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        # only the looked-up texels become float (an 8k RGB texture is 0.8 GB as float32)
        t = image[rows, cols].astype(np.float32)
        return t / 255.0 if image.dtype == np.uint8 else t

    # Pixel centres sit at (i + 0.5) / W; texel coordinates relative to them.
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None].astype(np.float32)
    fy = (y - y0)[:, None].astype(np.float32)
    x0i = np.clip(x0.astype(np.int64), 0, w - 1)
    x1i = np.clip(x0.astype(np.int64) + 1, 0, w - 1)
    y0i = np.clip(y0.astype(np.int64), 0, h - 1)
    y1i = np.clip(y0.astype(np.int64) + 1, 0, h - 1)
    top = img(y0i, x0i) * (1 - fx) + img(y0i, x1i) * fx
    bottom = img(y1i, x0i) * (1 - fx) + img(y1i, x1i) * fx
    return top * (1 - fy) + bottom * fy


def texture_source(mesh):
    """The texture image (PIL) of a ``trimesh.Trimesh`` with UVs, undecoded, or None."""
    visual = mesh.visual
    if getattr(visual, "kind", None) != "texture" or getattr(visual, "uv", None) is None:
        return None
    material = getattr(visual, "material", None)
    image = getattr(material, "image", None)
    return getattr(material, "baseColorTexture", None) if image is None else image


def texture_image(mesh) -> np.ndarray | None:
    """(H, W, 3) uint8 texture of a ``trimesh.Trimesh`` with UVs, or None. 16-bit, greyscale,
    palette and alpha images are decoded to their RGB colours (:func:`rgb8_image`)."""
    image = texture_source(mesh)
    return None if image is None else rgb8_image(image)


def vertex_colors(
    mesh, grey: int | None = None, texture: np.ndarray | None = None
) -> np.ndarray | None:
    """(V, 3) uint8 colour per vertex of a ``trimesh.Trimesh``: the texture at the vertex UVs
    (bilinear), its vertex colours, its face colours averaged over the faces around each
    vertex; if it has no colour, ``grey`` everywhere (None: return None). ``texture``: the
    mesh's :func:`texture_image` where the caller has it already (an 8k one is 0.2 GB)."""
    if texture is None:
        texture = texture_image(mesh)
    if texture is not None:
        rgb = bilinear_sample(texture, np.asarray(mesh.visual.uv, dtype=np.float64))
        return np.clip(np.round(rgb * 255.0), 0, 255).astype(np.uint8)
    visual = mesh.visual
    kind = getattr(visual, "kind", None)
    if kind == "vertex":
        return np.asarray(visual.vertex_colors)[:, :3].astype(np.uint8)
    if kind == "face":
        fc = np.asarray(visual.face_colors)[:, :3].astype(np.float64)
        out = np.zeros((len(mesh.vertices), 3))
        cnt = np.zeros(len(mesh.vertices))
        for k in range(3):
            np.add.at(out, mesh.faces[:, k], fc)
            np.add.at(cnt, mesh.faces[:, k], 1)
        return (out / np.maximum(cnt, 1)[:, None]).round().astype(np.uint8)
    return None if grey is None else np.full((len(mesh.vertices), 3), grey, np.uint8)


def surface_colors(
    faces: np.ndarray,
    face_ids: np.ndarray,
    uv: np.ndarray,
    vertex_colors: np.ndarray | None = None,
    tex_coords: np.ndarray | None = None,
    texture: np.ndarray | None = None,
    face_tex_coords: np.ndarray | None = None,
) -> np.ndarray:
    """RGB in [0, 1] of surface points given by ``face_ids`` (N,) and barycentric ``uv`` (N, 2).

    Colour sources, one of:

    * ``vertex_colors`` (V, 3|4), uint8 or float in [0, 1], interpolated barycentrically;
    * ``tex_coords`` (V, 2) per-vertex texture coordinates plus ``texture`` (H, W, 3|4),
      interpolated to the point and then looked up bilinearly;
    * ``face_tex_coords`` (F, 3, 2) texture coordinates per face corner (NaN rows: faces
      without texture, e.g. hole-closing patches) plus ``texture``, looked up the same way;
      points on faces without texture take ``vertex_colors`` (required if there are any).

    Returns (N, 3) float32.
    """
    faces = np.asarray(faces)
    face_ids = np.asarray(face_ids)
    if face_tex_coords is not None:
        return _face_texture_colors(faces, face_ids, uv, face_tex_coords, texture, vertex_colors)
    if texture is not None or tex_coords is not None:
        if texture is None or tex_coords is None:
            raise ValueError("tex_coords and texture must be given together")
        st = interpolate_on_faces(np.asarray(tex_coords, dtype=np.float64), faces, face_ids, uv)
        rgb = bilinear_sample(np.asarray(texture)[..., :3], st)
    elif vertex_colors is not None:
        cols = np.asarray(vertex_colors)
        if cols.ndim != 2 or cols.shape[1] not in (3, 4):
            raise ValueError(f"vertex_colors must have shape (V, 3|4), got {cols.shape}")
        cols = cols[:, :3].astype(np.float32) / 255.0 if cols.dtype == np.uint8 else cols[:, :3]
        rgb = interpolate_on_faces(cols.astype(np.float32), faces, face_ids, uv)
    else:
        raise ValueError("give vertex_colors, tex_coords + texture or face_tex_coords + texture")
    return np.clip(rgb, 0.0, 1.0).astype(np.float32)


def _face_texture_colors(faces, face_ids, uv, face_tex_coords, texture, vertex_colors):
    """:func:`surface_colors` from per-corner texture coordinates (F, 3, 2)."""
    ftc = np.asarray(face_tex_coords, dtype=np.float64)
    if ftc.shape != (len(faces), 3, 2):
        raise ValueError(f"face_tex_coords must have shape ({len(faces)}, 3, 2), got {ftc.shape}")
    if texture is None:
        raise ValueError("face_tex_coords needs a texture")
    uv = np.asarray(uv, dtype=np.float64)
    w = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
    st = np.einsum("nk,nkd->nd", w, ftc[face_ids])
    textured = np.isfinite(st).all(axis=1)
    rgb = np.zeros((len(face_ids), 3), np.float32)
    tex = np.asarray(texture)
    if textured.any() and tex.size:
        rgb[textured] = bilinear_sample(tex[..., :3], st[textured])
    rest = ~textured if tex.size else np.ones(len(face_ids), bool)
    if rest.any():
        if vertex_colors is None:
            raise ValueError("points on faces without texture need vertex_colors")
        rgb[rest] = surface_colors(faces, face_ids[rest], uv[rest], vertex_colors=vertex_colors)
    return np.clip(rgb, 0.0, 1.0).astype(np.float32)


def face_tex_coords(mesh) -> np.ndarray | None:
    """(F, 3, 2) texture coordinates per face corner of a textured ``trimesh.Trimesh``."""
    if texture_source(mesh) is None:
        return None
    return np.asarray(mesh.visual.uv, dtype=np.float64)[np.asarray(mesh.faces)]


def transfer_face_tex_coords(
    src_vertices: np.ndarray,
    src_faces: np.ndarray,
    src_face_tex: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    tol: float,
) -> np.ndarray:
    """Per-corner texture coordinates (F, 3, 2) of a mesh whose faces lie on a source mesh.

    A face whose centroid is within ``tol`` of a source face and whose corners lie inside that
    face (up to ``tol``) takes the source face's coordinates at its corners' barycentric
    coordinates; other faces (patches, filled holes) get NaN. src_vertices (V0, 3),
    src_faces (F0, 3), src_face_tex (F0, 3, 2), vertices (V, 3), faces (F, 3).
    """
    from trimesh.triangles import points_to_barycentric

    from i3dmm.geometry.surface import query_surface

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    src_v = np.asarray(src_vertices, dtype=np.float64)
    src_f = np.asarray(src_faces)
    tex = np.asarray(src_face_tex, dtype=np.float64)
    if tex.shape != (len(src_f), 3, 2):
        raise ValueError(f"src_face_tex must have shape ({len(src_f)}, 3, 2), got {tex.shape}")
    out = np.full((len(f), 3, 2), np.nan)
    if len(f) == 0:
        return out
    q = query_surface(src_v, src_f, v[f].mean(axis=1), sign_rays=1)
    on = np.abs(q.sdf) <= tol
    tri = src_v[src_f[q.face_ids]]  # (F, 3, 3)
    corners = v[f].reshape(-1, 3)
    bary = points_to_barycentric(np.repeat(tri, 3, axis=0), corners).reshape(-1, 3, 3)
    back = np.einsum("fck,fkd->fcd", bary, tri)
    inside = (bary >= -1e-6).all(axis=2).all(axis=1)
    close = (np.linalg.norm(back - v[f], axis=2) <= tol).all(axis=1)
    ok = on & inside & close & np.isfinite(tex[q.face_ids]).all(axis=(1, 2))
    out[ok] = np.einsum("fck,fkd->fcd", bary[ok], tex[q.face_ids[ok]])
    return out


def texture_file_source(
    face_texture: dict, vertex_colors: np.ndarray | None
) -> dict[str, np.ndarray] | None:
    """A preprocessed head's texture file (``face_uv`` (F, 3, 2), ``image`` (H, W, 3)) and its
    vertex colours (V, 3) as keyword arguments of :func:`surface_colors`: ``face_tex_coords``
    + ``texture`` (+ ``vertex_colors`` for the faces without texture); None when the file has
    no image."""
    if not np.asarray(face_texture["image"]).size:
        return None
    out = {
        "face_tex_coords": np.asarray(face_texture["face_uv"], dtype=np.float64),
        "texture": np.asarray(face_texture["image"]),
    }
    if vertex_colors is not None:
        out["vertex_colors"] = vertex_colors
    return out


def mesh_color_source(mesh, face_texture: dict | None = None) -> dict[str, np.ndarray] | None:
    """The colour arrays of a ``trimesh.Trimesh`` as keyword arguments of
    :func:`surface_colors`: with ``face_texture`` (``face_uv`` (F, 3, 2) + ``image`` (H, W, 3),
    a preprocessed head's texture file) and a non-empty image, ``face_tex_coords`` + ``texture`` +
    the mesh's vertex colours for the faces without texture; else ``tex_coords`` +
    ``texture`` for a textured mesh, else ``vertex_colors``; None if it has no colour."""
    if face_texture is not None and np.asarray(face_texture["image"]).size:
        return texture_file_source(face_texture, vertex_colors(mesh))
    texture = texture_image(mesh)
    if texture is not None:
        return {"tex_coords": np.asarray(mesh.visual.uv, dtype=np.float64), "texture": texture}
    colors = vertex_colors(mesh)
    return None if colors is None else {"vertex_colors": colors}

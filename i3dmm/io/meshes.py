"""Meshes: loading with completeness and texture checks, atomic writing (PLY, textured OBJ)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from i3dmm.contract import ScanError
from i3dmm.contract.meshfile import (
    check_mesh_arrays,
    check_obj_faces,
    check_obj_text,
    check_ply_counts,
    check_texture_image,
    glb_images,
    obj_missing_vertex,
    ply_declared_text,
    ply_header_counts,
)
from i3dmm.geometry.colors import texture_source, vertex_colors
from i3dmm.io.files import atomic_path, read_npz, write_npz

__all__ = [
    "write_texture",
    "read_texture",
    "load_mesh",
    "write_mesh",
    "MeshArrays",
    "read_mesh_arrays",
]


def load_mesh(path: str | os.PathLike, scan: str = "?", process: bool = False):
    """Load a mesh file (OBJ+MTL+texture, PLY, GLB, ...) as one ``trimesh.Trimesh``.

    Scenes (GLB) are flattened into one mesh in world coordinates. Raises :class:`ScanError`
    naming the scan, the file and the defect for a missing, unreadable, empty or truncated
    file (OBJ lines and count comments, PLY header counts), non-finite vertices, faces that
    refer to missing vertices, and a missing or undecodable texture image.
    """
    path = Path(path)
    if not path.exists():
        raise ScanError(scan, f"mesh file {str(path)!r} does not exist")
    suffix, name = path.suffix.lower(), str(path)
    data = path.read_bytes() if suffix in (".obj", ".glb") else _read_head(path)
    obj_counts = check_obj_text(scan, name, data) if suffix == ".obj" else None
    declared = ply_header_counts(data) if suffix == ".ply" else {}
    try:
        # An OBJ is read with its vertices split where a vertex has several texture
        # coordinates (seams) and without unreferenced vertices: trimesh's order-keeping
        # reading keeps one UV per vertex, or none at all when a vertex is unreferenced.
        mesh, single = _load_one_mesh(scan, path, process, declared, suffix != ".obj")
    except ScanError:
        if obj_counts is not None:  # a clearer cause than trimesh's IndexError
            obj_missing_vertex(scan, name, data, obj_counts[0])
        raise
    check_mesh_arrays(scan, name, mesh.vertices, mesh.faces)
    if declared:
        check_ply_counts(scan, name, declared, len(mesh.vertices), len(mesh.faces), not process)
    textures: list[str] = []
    if obj_counts is not None:
        check_obj_faces(scan, name, obj_counts, mesh.faces, single, data)
        textures = _check_obj_texture(scan, path, data)
    if suffix == ".glb":
        textures = _check_glb_textures(scan, path, data)
    if textures and texture_source(mesh) is None:
        raise ScanError(
            scan,
            f"mesh file {name!r} declares the texture {textures[0]!r} but yields no texture "
            "colours (no texture coordinates reach its faces: 'vt' lines and 'f v/vt' "
            "indices in an OBJ); fix the file or remove the texture to use vertex colours",
        )
    return mesh


@dataclass(frozen=True)
class MeshArrays:
    """A triangle mesh as arrays: ``vertices`` (V, 3) float64, ``faces`` (F, 3) int64 and
    ``colors`` (V, 3) uint8 per vertex (None: the file has none)."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None


#: PLY scalar types -> numpy (little-endian).
_PLY_TYPES = {
    **dict.fromkeys(("float", "float32"), "<f4"),
    **dict.fromkeys(("double", "float64"), "<f8"),
    **dict.fromkeys(("uchar", "uint8"), "u1"),
    **dict.fromkeys(("int", "int32"), "<i4"),
    **dict.fromkeys(("uint", "uint32"), "<u4"),
}


def read_mesh_arrays(path: str | os.PathLike, scan: str = "?") -> MeshArrays:
    """A mesh file's vertices, faces and vertex colours (:class:`MeshArrays`) without trimesh,
    whose import (~0.9 s) costs a sample job more than its sampling: binary little-endian PLY
    files of triangles with x, y, z and optional uchar red, green, blue (as the pipeline writes
    its heads) are read by numpy, with :func:`load_mesh`'s checks for them (truncated file,
    non-finite vertices, faces beyond the vertices); any other file through :func:`load_mesh`
    (a textured one: colours sampled from the texture at the vertices)."""
    path = Path(path)
    if path.suffix.lower() == ".ply" and path.is_file():
        arrays = _binary_ply_arrays(scan, str(path), path.read_bytes())
        if arrays is not None:
            return arrays
    mesh = load_mesh(path, scan)
    return MeshArrays(
        np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), vertex_colors(mesh)
    )


def _binary_ply_arrays(scan: str, name: str, data: bytes) -> MeshArrays | None:
    """:class:`MeshArrays` of a binary little-endian triangle PLY (vertex x, y, z [, uchar
    red, green, blue, ...]; face ``list uchar int``); None for any other layout."""
    marker = b"end_header\n"
    end = data.find(marker, 0, 1 << 16)
    if not data.startswith(b"ply\n") or end < 0:
        return None
    lines = [ln.split() for ln in data[:end].decode("ascii", "replace").splitlines()]
    if ["format", "binary_little_endian", "1.0"] not in lines:
        return None
    elements: list[tuple[str, int, list[list[str]]]] = []
    for words in lines:
        if words[:1] == ["element"] and len(words) == 3:
            elements.append((words[1], int(words[2]), []))
        elif words[:1] == ["property"] and elements:
            elements[-1][2].append(words[1:])
    if [e[0] for e in elements] != ["vertex", "face"]:
        return None
    (_, nv, vprops), (_, nf, fprops) = elements
    if len(fprops) != 1 or fprops[0][:3] != ["list", "uchar", "int"]:
        return None
    if any(len(p) != 2 or p[0] not in _PLY_TYPES for p in vprops):
        return None
    names = [p[1] for p in vprops]
    if names[:3] != ["x", "y", "z"]:
        return None
    vdt = np.dtype([(n, _PLY_TYPES[t]) for t, n in vprops])
    fdt = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    body = memoryview(data)[end + len(marker) :]
    need = nv * vdt.itemsize + nf * fdt.itemsize
    if len(body) < need:  # faces have at least 3 corners: shorter is cut off
        raise ScanError(
            scan,
            f"mesh file {name!r}{ply_declared_text({'vertex': nv, 'face': nf})} but holds "
            f"{len(body)} of their {need} bytes: the file is truncated",
        )
    if len(body) > need:  # polygons with more corners
        return None
    v = np.frombuffer(body, vdt, nv)
    f = np.frombuffer(body, fdt, nf, offset=nv * vdt.itemsize)
    if (f["n"] != 3).any():
        return None
    vertices = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    faces = f["i"].astype(np.int64)
    if nf == 0:
        raise ScanError(scan, f"mesh file {name!r} is empty (no triangles)")
    check_mesh_arrays(scan, name, vertices, faces)
    rgb = ("red", "green", "blue")
    has_rgb = all(c in names and vdt[c] == np.uint8 for c in rgb)
    colors = np.stack([v[c] for c in rgb], axis=1) if has_rgb else None
    return MeshArrays(vertices, faces, colors)


def _load_one_mesh(
    scan: str, path: Path, process: bool, declared: dict[str, int], keep_order: bool = True
):
    """trimesh's reading of ``path`` as one non-empty Trimesh, and whether it was one object;
    ``keep_order``: trimesh's ``maintain_order`` (vertices as in the file)."""
    import trimesh

    try:
        loaded = trimesh.load(path, process=process, maintain_order=keep_order)
    except Exception as exc:  # trimesh raises many types for broken files
        what = f"mesh file {str(path)!r} cannot be read{ply_declared_text(declared)}"
        raise ScanError(scan, f"{what}: {exc}") from exc
    single = not isinstance(loaded, trimesh.Scene)
    if not single:
        geoms = [g for g in loaded.dump(concatenate=False) if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            raise ScanError(scan, f"mesh file {str(path)!r} holds no triangle mesh")
        loaded = geoms[0] if len(geoms) == 1 else trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        points = len(getattr(loaded, "vertices", ()))
        cloud = f"; {points} vertices: a point cloud or a truncated file" if points else ""
        raise ScanError(scan, f"mesh file {str(path)!r} is empty (no triangles{cloud})")
    return loaded, single


def _read_head(path: Path, size: int = 1 << 16) -> bytes:
    with open(path, "rb") as f:
        return f.read(size)


def _check_obj_texture(scan: str, path: Path, data: bytes) -> list[str]:
    """An OBJ that names a texture must have it on disk, decodable (trimesh silently drops a
    missing or broken one and every vertex turns grey). Returns the texture files named."""
    found = []
    for line in data.decode(errors="replace").splitlines():
        if line.startswith("mtllib"):
            mtl = path.parent / line.split(maxsplit=1)[1].strip()
            if not mtl.exists():
                raise ScanError(scan, f"material file {str(mtl)!r} does not exist")
            for mline in mtl.read_text(errors="replace").splitlines():
                if mline.strip().startswith("map_Kd"):
                    tex = mtl.parent / mline.split(maxsplit=1)[1].strip()
                    if not tex.exists():
                        raise ScanError(scan, f"texture image {str(tex)!r} does not exist")
                    check_texture_image(scan, str(tex), tex.read_bytes())
                    found.append(str(tex))
    return found


def _check_glb_textures(scan: str, path: Path, data: bytes) -> list[str]:
    """Every image of a GLB (embedded in its binary chunk or a file beside it) decodes.
    Returns the images' names."""
    found = []
    for label, embedded, uri in glb_images(data):
        if embedded is not None:
            check_texture_image(scan, f"{path}#{label}", embedded)
            found.append(f"{path}#{label}")
        elif uri is not None:
            tex = path.parent / uri
            if not tex.exists():
                raise ScanError(scan, f"texture image {str(tex)!r} does not exist")
            check_texture_image(scan, str(tex), tex.read_bytes())
            found.append(str(tex))
    return found


def write_mesh(path: str | os.PathLike, mesh) -> None:
    """Write a trimesh mesh atomically; format from the suffix (PLY keeps vertex colours).

    OBJ export writes its MTL and texture beside the OBJ (named after the OBJ's stem).
    """
    path = Path(path)
    if path.suffix.lower() == ".obj":
        _write_textured_obj(path, mesh)
        return
    with atomic_path(path) as tmp:
        mesh.export(tmp)


def _write_textured_obj(path: Path, mesh) -> None:
    from trimesh.exchange.obj import export_obj

    stem = path.stem
    text, files = export_obj(
        mesh, include_texture=True, return_texture=True, mtl_name=f"{stem}.mtl"
    )
    # trimesh names the texture after the material; rename it after the mesh.
    renames = {}
    for name, data in files.items():
        if name.endswith(".mtl"):
            continue
        new = f"{stem}{Path(name).suffix}"
        renames[name] = new
        with atomic_path(path.parent / new) as tmp:
            tmp.write_bytes(data)
    for name, data in files.items():
        if name.endswith(".mtl"):
            mtl = data.decode()
            for old, new in renames.items():
                mtl = mtl.replace(old, new)
            with atomic_path(path.parent / f"{stem}.mtl") as tmp:
                tmp.write_text(mtl)
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_texture(path: str | os.PathLike, face_uv, image, n_faces: int) -> None:
    """A head's texture file (npz): ``face_uv`` (F, 3, 2) float32 texture coordinates per face
    corner, NaN for faces without texture, and ``image_png``, the texture image as PNG bytes
    (lossless; an 8k RGB image is 0.2 GB raw). ``image``: (H, W, 3) uint8, or the PNG bytes
    (N,) uint8 of ``read_texture(..., decode=False)``, or None: the scan has no texture (its
    colours are the mesh's vertex colours; ``image_png`` empty)."""
    if face_uv is None or image is None:
        face_uv, png = np.full((n_faces, 3, 2), np.nan), np.zeros(0, np.uint8)
    else:
        png = np.asarray(image, np.uint8)
        png = png if png.ndim == 1 else _png_bytes(png)
    write_npz(path, face_uv=np.asarray(face_uv, np.float32), image_png=png)


def read_texture(path: str | os.PathLike | None, decode: bool = True) -> dict | None:
    """A texture file of :func:`write_texture` as ``face_uv`` (F, 3, 2) and ``image``: (H, W, 3)
    uint8, (0, 0, 3) without texture; ``decode=False``: the PNG bytes (N,) uint8, to copy
    them to another texture file (None: no file). Files with the raw image (``image``, as
    earlier versions wrote them) read as they are."""
    if path is None:
        return None
    data = read_npz(path)
    if "face_uv" not in data or not {"image_png", "image"} & set(data):
        raise ValueError(f"{os.fspath(path)!r} is not a texture file (face_uv, image_png)")
    if "image_png" not in data:  # written raw before the PNG: (H, W, 3) uint8
        return {"face_uv": data["face_uv"], "image": data["image"]}
    png = data["image_png"]
    if decode:
        png = _png_image(png) if png.size else np.zeros((0, 0, 3), np.uint8)
    return {"face_uv": data["face_uv"], "image": png}


def _png_bytes(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 -> its PNG file (N,) uint8 (zlib level 1: 5 s for 8k, level 6 18 s for
    a fifth less)."""
    from io import BytesIO

    from PIL import Image

    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"texture image must have shape (H, W, 3), got {image.shape}")
    buf = BytesIO()
    Image.fromarray(image).save(buf, format="PNG", compress_level=1)
    return np.frombuffer(buf.getbuffer(), np.uint8).copy()


def _png_image(png: np.ndarray) -> np.ndarray:
    """PNG bytes (N,) uint8 -> (H, W, 3) uint8."""
    from io import BytesIO

    from PIL import Image

    with Image.open(BytesIO(png.tobytes())) as im:
        return np.asarray(im.convert("RGB"))

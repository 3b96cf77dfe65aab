"""Raw mesh files of the contract: completeness of OBJ/PLY bytes, vertex/face arrays, texture
images. Pure checks on bytes and arrays (reading the files is done by :mod:`i3dmm.io`); each
raises :class:`i3dmm.contract.ScanError` naming the scan, the file and the defect.
"""

from __future__ import annotations

import re

import numpy as np

from i3dmm.contract import ScanError

#: A raw OBJ whose faces leave more than this fraction of its vertices unused is taken as cut
#: short (ours: a file truncated in its face block keeps every vertex; scans have few strays).
MAX_UNUSED_VERTEX_FRACTION = 0.25
#: Smallest side (pixels) of a texture image taken as a real texture (ours).
MIN_TEXTURE_SIDE = 2
_OBJ_DECLARED = re.compile(
    rb"^#[ \t]*(?:(\d+)[ \t]+(vertices|faces)\b|(vertices|faces)[ \t]*:[ \t]*(\d+))",
    re.MULTILINE | re.IGNORECASE,
)
_PLY_ELEMENT = re.compile(rb"^element[ \t]+(\w+)[ \t]+(\d+)", re.MULTILINE)


def obj_line_count(data: bytes, keyword: bytes) -> int:
    """Number of lines of OBJ text ``data`` that start with ``keyword`` (``b"v"``, ``b"f"``)."""
    n = int(data.startswith(keyword + b" ") or data.startswith(keyword + b"\t"))
    return n + data.count(b"\n" + keyword + b" ") + data.count(b"\n" + keyword + b"\t")


def _face_group_kinds(tokens: list[bytes]) -> set[tuple[bool, ...]]:
    """The shapes of a face line's vertex groups (``1/2/3``, ``1//3``, ``1``): which of
    vertex/texture/normal index each gives."""
    return {tuple(bool(i) for i in t.split(b"/")) for t in tokens[1:]}


def _complete_obj_line(line: bytes, previous_face: bytes | None) -> bool:
    """Whether the last OBJ line has all its fields (``v x y z``, ``f a b c ...``); a face
    line's vertex groups must all have the shape of the previous face line's."""
    tokens = line.split()
    need = {b"v": 4, b"vn": 4, b"vt": 2, b"f": 4}.get(tokens[0] if tokens else b"", 0)
    if len(tokens) < need:
        return False
    try:
        if tokens[0] == b"f":
            [int(i) for t in tokens[1:] for i in t.split(b"/") if i]
        elif need:
            [float(t) for t in tokens[1:need]]
    except ValueError:
        return False
    if tokens[0] == b"f":
        kinds = _face_group_kinds(tokens)
        before = _face_group_kinds(previous_face.split()) if previous_face else kinds
        return len(kinds) == 1 and kinds == before
    return True


def check_obj_text(scan: str, name: str, data: bytes) -> tuple[int, int]:
    """Completeness of an OBJ file's bytes: the last line whole, and at least as many vertex
    and face lines as a count comment declares (``# Faces: N``, ``# N faces``).

    Returns (vertex lines, face lines). Raises :class:`ScanError` naming the scan and file.
    """
    counts = {"vertices": obj_line_count(data, b"v"), "faces": obj_line_count(data, b"f")}
    declared = {"vertices": 0, "faces": 0}
    for m in _OBJ_DECLARED.finditer(data):
        kind = (m.group(2) or m.group(3)).decode().lower()
        declared[kind] = max(declared[kind], int(m.group(1) or m.group(4)))
    for kind, have in counts.items():
        if declared[kind] > have:
            raise ScanError(
                scan,
                f"mesh file {name!r} declares {declared[kind]} {kind} but holds {have}: "
                "the file is truncated",
            )
    if data and not data.endswith(b"\n"):
        last = data.rsplit(b"\n", 1)[-1].strip()
        at = data.rfind(b"\nf ", 0, len(data) - len(last) - 1)
        previous = data[at + 1 : data.find(b"\n", at + 1)] if at >= 0 else None
        if not _complete_obj_line(last, previous):
            raise ScanError(
                scan,
                f"mesh file {name!r} ends in the middle of a line "
                f"({last[:40].decode(errors='replace')!r}): the file is truncated",
            )
    return counts["vertices"], counts["faces"]


def obj_missing_vertex(scan: str, name: str, data: bytes, n_vertices: int) -> None:
    """Raise :class:`ScanError` for the first OBJ face line that refers to a vertex the file
    does not have (1-based, or negative counted back from the end); a slow pass, run only
    when the OBJ could not be read."""
    for number, line in enumerate(data.splitlines(), start=1):
        if not line.startswith(b"f "):
            continue
        for group in line.split()[1:]:
            try:
                k = int(group.split(b"/")[0])
            except ValueError:
                continue
            if not (1 <= k <= n_vertices or -n_vertices <= k <= -1):
                raise ScanError(
                    scan,
                    f"mesh file {name!r}: face on line {number} refers to vertex {k} but the "
                    f"file has only {n_vertices} vertices (truncated or corrupt)",
                )


def ply_header_counts(data: bytes) -> dict[str, int]:
    """The element counts a PLY header declares (``{"vertex": N, "face": M}``); {} if the
    bytes hold no complete header."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        return {}
    return {m.group(1).decode(): int(m.group(2)) for m in _PLY_ELEMENT.finditer(data[:end])}


def ply_declared_text(counts: dict[str, int]) -> str:
    """' (its header declares N vertices and M faces)' for a PLY header's counts, or ''."""
    if not counts:
        return ""
    return (
        f" (its header declares {counts.get('vertex', 0)} vertices and "
        f"{counts.get('face', 0)} faces)"
    )


def check_ply_counts(
    scan: str, name: str, declared: dict[str, int], n_vertices: int, n_faces: int, exact: bool
) -> None:
    """A PLY read in full: as many vertices as declared (when ``exact``: read unmerged) and
    at least the declared faces (polygons become several triangles)."""
    short = exact and n_vertices != declared.get("vertex", 0)
    if short or n_faces < declared.get("face", 0):
        raise ScanError(
            scan,
            f"mesh file {name!r}{ply_declared_text(declared)} but holds {n_vertices} "
            f"vertices and {n_faces} faces: the file is truncated",
        )


def check_obj_faces(
    scan: str, name: str, counts: tuple[int, int], faces, single: bool, data: bytes = b""
):
    """Every face line of an OBJ read (trimesh drops malformed ones: ``faces`` (F, 3) must
    have at least one triangle per line); for a one-object OBJ (a scene's parts each keep
    every vertex), few of the ``counts[0]`` vertices unused. ``faces`` may index vertices split
    at texture seams; then the OBJ text ``data`` tells which of its vertices faces use."""
    n_vertices, n_face_lines = counts
    if len(faces) < n_face_lines:
        raise ScanError(
            scan,
            f"mesh file {name!r}: only {len(faces)} of its {n_face_lines} face lines "
            "could be read (malformed or cut-off faces)",
        )
    if single:
        used = len(np.unique(np.asarray(faces))) if np.size(faces) else 0
        looks_complete = used >= (1.0 - MAX_UNUSED_VERTEX_FRACTION) * n_vertices
        if looks_complete and b"\nvt" in data:  # maybe split at seams: the file's own indices
            ids = obj_face_vertex_ids(data)
            used = len(np.unique(ids)) if ids is not None else n_vertices
        check_unused_vertices(scan, name, n_vertices, used)


def obj_face_vertex_ids(data: bytes) -> np.ndarray | None:
    """The (1-based) vertex indices that the face lines of OBJ text ``data`` use, or None
    where a face counts back from the end (negative indices)."""
    groups = re.findall(rb"^f[ \t]+(.*)$", data, re.MULTILINE)
    ids = re.findall(rb"(?:^|\s)(-?\d+)", b" ".join(groups))
    out = np.array(ids, dtype=np.int64) if ids else np.zeros(0, np.int64)
    return None if (out < 0).any() else out


def glb_images(data: bytes) -> list[tuple[str, bytes | None, str | None]]:
    """The images of a binary glTF (GLB) file's bytes: (label ``images[k]``, embedded bytes
    or None, external uri or None); [] for bytes that are no GLB container."""
    import json
    import struct

    if len(data) < 20 or data[:4] != b"glTF":
        return []
    (json_len,) = struct.unpack_from("<I", data, 12)
    doc = json.loads(data[20 : 20 + json_len])
    bin_start = 20 + json_len + 8  # the BIN chunk's data follows its 8-byte chunk header
    out = []
    for k, image in enumerate(doc.get("images", [])):
        embedded = uri = None
        if "bufferView" in image:
            view = doc["bufferViews"][image["bufferView"]]
            at = bin_start + view.get("byteOffset", 0)
            embedded = data[at : at + view["byteLength"]]
        elif not str(image.get("uri", "data:")).startswith("data:"):
            uri = image["uri"]
        out.append((f"images[{k}]", embedded, uri))
    return out


def check_mesh_arrays(scan: str, name: str, vertices, faces) -> None:
    """(V, 3) finite vertices and (F, 3) faces indexing them, else a :class:`ScanError`."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ScanError(scan, f"mesh file {name!r}: vertices have shape {v.shape}, need (V, 3)")
    bad = ~np.all(np.isfinite(v), axis=1)
    if bad.any():
        raise ScanError(
            scan,
            f"mesh file {name!r}: {int(bad.sum())} of {len(v)} vertices have NaN or infinite "
            f"coordinates (first: vertex {int(np.flatnonzero(bad)[0])})",
        )
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ScanError(
            scan,
            f"mesh file {name!r}: faces refer to vertex {int(f.max())} but the file has "
            f"only {len(v)} vertices (truncated or corrupt)",
        )


def check_unused_vertices(scan: str, name: str, n_vertices: int, used) -> None:
    """Raise :class:`ScanError` when faces leave over ``MAX_UNUSED_VERTEX_FRACTION`` of the
    ``n_vertices`` unused (a file cut short in its face block); ``used``: how many vertices
    the faces use, or the faces (F, 3) themselves."""
    if not isinstance(used, int | np.integer):
        used = len(np.unique(np.asarray(used))) if np.size(used) else 0
    unused = n_vertices - int(used)
    if n_vertices and unused > MAX_UNUSED_VERTEX_FRACTION * n_vertices:
        raise ScanError(
            scan,
            f"mesh file {name!r}: {unused} of {n_vertices} vertices ({unused / n_vertices:.0%}) "
            "belong to no face: the file looks truncated (faces missing)",
        )


def rgb8_image(image) -> np.ndarray:
    """A PIL image as (H, W, 3) uint8 RGB, by what its pixels mean: 16-bit (PIL modes
    ``I;16*`` and ``I``, as PNG's 16-bit greyscale opens) scaled from 0..65535, float (``F``)
    from 0..1, greyscale, palette and alpha images through PIL's conversion (PIL's own
    ``convert("RGB")`` clips 16-bit values to 255: every such texture turns white)."""
    mode = image.mode
    if mode.startswith("I;16") or mode == "I":
        grey = np.asarray(image).astype(np.float64) / 257.0
    elif mode == "F":
        grey = np.asarray(image).astype(np.float64) * 255.0
    elif mode == "RGB":
        return np.asarray(image)  # convert("RGB") would copy it first
    else:
        return np.asarray(image.convert("RGB"))
    grey = np.clip(np.round(grey), 0, 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def _rgb_extrema(image) -> list[tuple[int, int]]:
    """(min, max) of each RGB channel of a PIL image, decoded as :func:`rgb8_image` does."""
    if image.mode.startswith("I") or image.mode == "F":
        rgb = rgb8_image(image)
        return [(int(rgb[..., k].min()), int(rgb[..., k].max())) for k in range(3)]
    if image.mode == "RGB":
        return list(image.getextrema())  # convert("RGB") would copy it first
    return list(image.convert("RGB").getextrema())


def check_texture_image(scan: str, name: str, data: bytes) -> None:
    """A texture image's bytes must decode to an image of at least ``MIN_TEXTURE_SIDE``
    pixels a side that is not one flat colour; else a :class:`ScanError` naming it."""
    import io as _bytes_io

    from PIL import Image, UnidentifiedImageError

    if not data:
        raise ScanError(scan, f"texture image {name!r} is empty (0 bytes)")
    try:
        with Image.open(_bytes_io.BytesIO(data)) as im:
            im.load()
            size, extrema = im.size, _rgb_extrema(im)
    except UnidentifiedImageError as exc:
        raise ScanError(
            scan,
            f"texture image {name!r} cannot be decoded: no image format "
            "recognised (corrupt or not an image)",
        ) from exc
    except (OSError, SyntaxError, ValueError) as exc:
        raise ScanError(scan, f"texture image {name!r} cannot be decoded: {exc}") from exc
    if min(size) < MIN_TEXTURE_SIDE:
        raise ScanError(scan, f"texture image {name!r} is {size[0]} x {size[1]} pixels")
    if all(lo == hi for lo, hi in extrema):
        raise ScanError(
            scan, f"texture image {name!r} is one flat colour {[lo for lo, _ in extrema]}"
        )

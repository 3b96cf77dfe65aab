"""Contact sheet of raw scans (``results/qa/contact_sheet.png``): per scan a front view and a
view from behind and above, with the defects a repair must deal with marked: open edges
(holes, the bust bottom) as red dots, non-manifold edges as yellow dots, and the back of the
surface (seen through holes or where the winding is flipped) tinted magenta.

Works on any scan sheet (generated or real): it reads only the sheet's meshes and landmarks.
"""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd

from i3dmm.contract import Camera
from i3dmm.geometry.pieces import edge_uses

#: Colours (RGB 0-255) of the defect marks.
OPEN_EDGE_RGB = (230, 20, 20)
NONMANIFOLD_RGB = (240, 200, 0)
BACK_FACE_RGB = np.array([200, 40, 200])


def pick_scans(sheet: pd.DataFrame, max_tiles: int) -> list[str]:
    """A deterministic subset covering many subjects, expressions and hairstyles: greedily the
    scan with the most unseen values and the least used ones; sheet order kept."""
    scans = list(sheet["scan"])
    if len(scans) <= max_tiles:
        return scans
    weights = {"subject": 0.6, "hairstyle": 0.25, "expression": 0.15}
    used: dict[str, dict] = {c: {} for c in weights}
    picked: list[str] = []
    remaining = scans[:]

    def score(s):
        vals = {c: sheet.loc[s, c] for c in weights}
        new = sum(vals[c] not in used[c] for c in weights)
        return new - sum(w * used[c].get(vals[c], 0) for c, w in weights.items())

    while remaining and len(picked) < max_tiles:
        best = max(remaining, key=score)
        picked.append(best)
        remaining.remove(best)
        for c in weights:
            used[c][sheet.loc[best, c]] = used[c].get(sheet.loc[best, c], 0) + 1
    order = {s: k for k, s in enumerate(scans)}
    return sorted(picked, key=order.get)


def defect_vertices(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertex ids on open edges (one face) and on non-manifold edges (three or more faces) of
    ``faces`` (F, 3), duplicate faces counted once."""
    edges, counts = edge_uses(np.unique(np.sort(np.asarray(faces), axis=1), axis=0))
    proper = edges[:, 0] != edges[:, 1]  # a degenerate face's collapsed edge is no edge
    edges, counts = edges[proper], counts[proper]
    return np.unique(edges[counts == 1]), np.unique(edges[counts > 2])


def back_view(cam: Camera, target: np.ndarray, width: int, height: int) -> Camera:
    """A camera behind and 35 degrees above ``target`` (3,), opposite ``cam``, same distance."""
    from i3dmm.render import look_at_camera

    up, fwd = -cam.R[1], cam.R[2]
    dist = float(np.linalg.norm(cam.center() - target))
    el = np.radians(35.0)
    eye = target + dist * (np.cos(el) * fwd + np.sin(el) * up)
    fov = np.degrees(2 * np.arctan(0.5 * height / cam.K[1, 1]))
    return look_at_camera(eye, target, up, fov, width, height)


def marked_render(mesh, cam: Camera, width: int, height: int, marks) -> np.ndarray:
    """Render with back faces tinted and the vertices ``marks`` = [(ids, rgb), ...] dotted
    where visible. Returns (H, W, 3) uint8."""
    from i3dmm.render import draw_points, render_mesh

    r = render_mesh(mesh, cam, width, height)
    img = r.image().astype(np.float64)
    hit = r.triangle >= 0
    normals = np.asarray(mesh.face_normals)[r.triangle[hit]]
    rays = np.asarray(mesh.triangles_center)[r.triangle[hit]] - cam.center()
    back = np.zeros_like(hit)
    back[hit] = np.einsum("ij,ij->i", normals, rays) > 0
    img[back] = 0.45 * img[back] + 0.55 * BACK_FACE_RGB
    img = img.astype(np.uint8)
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    tol = 0.01 * float(np.linalg.norm(np.ptp(verts, axis=0)))
    for ids, rgb in marks:
        if len(ids) == 0:
            continue
        px = cam.project(verts[ids])
        z = (verts[ids] @ cam.R.T + cam.t)[:, 2]
        ix = np.round(px).astype(int)
        inside = (ix[:, 0] >= 0) & (ix[:, 0] < width) & (ix[:, 1] >= 0) & (ix[:, 1] < height)
        ix, z, px = ix[inside], z[inside], px[inside]
        seen = z <= r.depth[ix[:, 1], ix[:, 0]] + tol
        img = draw_points(img, px[seen], color=rgb, radius=1.0)
    return img


def scan_views(mesh, landmarks, width: int, height: int) -> list[np.ndarray]:
    """The front and back-above views (each (H, W, 3) uint8) of one scan, defects marked."""
    from i3dmm.render import front_camera

    open_ids, nm_ids = defect_vertices(mesh.faces)
    marks = [(open_ids, OPEN_EDGE_RGB), (nm_ids, NONMANIFOLD_RGB)]
    cam = front_camera(mesh, landmarks, width, height)
    target = np.median(np.asarray(mesh.vertices), axis=0)
    views = [marked_render(mesh, cam, width, height, marks)]
    views.append(marked_render(mesh, back_view(cam, target, width, height), width, height, marks))
    return views


def contact_sheet(
    sheet: pd.DataFrame, max_tiles: int = 24, cols: int = 6, tile: tuple[int, int] = (200, 250)
) -> np.ndarray:
    """Front and back-above renders of (up to ``max_tiles``) scans of a sheet in a labelled
    grid, defects marked (see the module docstring).

    ``sheet`` is a scan sheet as returned by :func:`i3dmm.io.read_sheet` (absolute paths);
    ``tile`` is (width, height) of one render; each scan takes two renders side by side, and
    ``cols`` scans make a row. Returns an (H, W, 3) uint8 image.
    """
    from i3dmm.contract import ScanError
    from i3dmm.io import load_mesh, read_raw_landmarks
    from i3dmm.render import put_label, tile_images

    if len(sheet) == 0:
        raise ValueError("sheet must hold at least one scan")
    if max_tiles < 1:
        raise ValueError(f"max_tiles must be positive, got {max_tiles}")
    w, h = tile
    images = []
    for scan in pick_scans(sheet, max_tiles):
        row = sheet.loc[scan]
        try:
            mesh = load_mesh(row["mesh"], scan)
        except ScanError as exc:  # the scan's own steps report it; the others are shown
            logging.getLogger(__name__).warning("contact sheet: %s", exc)
            blank = np.full((h, w, 3), 255, np.uint8)
            images += [put_label(blank, f"{scan}\n{row['split']}\nunreadable"), blank]
            continue
        try:
            lm = read_raw_landmarks(scan, row["landmarks"])
        except ScanError:
            lm = None
        front, back = scan_views(mesh, lm, w, h)
        images += [put_label(front, f"{scan}\n{row['split']}"), back]
    return tile_images(images, cols=2 * min(cols, len(images) // 2))

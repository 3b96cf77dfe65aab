"""A small ray-cast renderer for QA images (open3d ``RaycastingScene``).

Pixel convention (the same as :class:`i3dmm.contract.Camera`): pixel ``(x, y)`` is column ``x``,
row ``y``, and integer coordinates are pixel centres. Meshes are ``trimesh.Trimesh`` objects with
either a UV texture (``TextureVisuals``) or vertex/face colours; anything else renders grey.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from i3dmm.contract import Camera
from i3dmm.geometry.colors import mesh_color_source
from i3dmm.geometry.colors import surface_colors as geometry_surface_colors

#: Grey used for meshes without colour, RGB in [0, 1].
DEFAULT_GREY = (0.7, 0.7, 0.7)


@dataclass(frozen=True)
class Render:
    """One rendered view, all (H, W, ...) arrays.

    ``rgb`` shaded colour float32 in [0, 1] (background where ``mask`` is False);
    ``albedo`` unshaded surface colour float32 in [0, 1]; ``depth`` float64 camera z
    (distance along the optical axis, ``inf`` on background); ``mask`` bool;
    ``triangle`` int64 triangle id (-1 on background); ``bary`` float32 (H, W, 3) barycentric
    weights of the hit triangle's three vertices; ``normal`` float32 (H, W, 3) unit surface
    normals (zero on background); ``view`` float32 (H, W, 3) unit ray directions (camera to
    scene).
    """

    rgb: np.ndarray
    albedo: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    triangle: np.ndarray
    bary: np.ndarray
    normal: np.ndarray
    view: np.ndarray

    def image(self) -> np.ndarray:
        """``rgb`` as (H, W, 3) uint8."""
        return to_uint8(self.rgb)


def to_uint8(img: np.ndarray) -> np.ndarray:
    """Float image in [0, 1] -> uint8 (rounded); uint8 passes through."""
    img = np.asarray(img)
    if img.dtype == np.uint8:
        return img
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def look_at_camera(
    eye: np.ndarray,
    target: np.ndarray,
    up: np.ndarray,
    fov_deg: float,
    width: int,
    height: int,
) -> Camera:
    """A pinhole camera at ``eye`` looking at ``target`` with ``up`` pointing up in the image.

    ``fov_deg`` is the vertical field of view; square pixels, principal point at the image
    centre ((W - 1) / 2, (H - 1) / 2).
    """
    eye = np.asarray(eye, dtype=np.float64).reshape(3)
    target = np.asarray(target, dtype=np.float64).reshape(3)
    up = np.asarray(up, dtype=np.float64).reshape(3)
    if not 0.0 < fov_deg < 180.0:
        raise ValueError(f"fov_deg must be in (0, 180), got {fov_deg}")
    if width < 1 or height < 1:
        raise ValueError(f"width and height must be positive, got {width}x{height}")
    fwd = target - eye
    if np.linalg.norm(fwd) < 1e-12:
        raise ValueError("eye and target must differ")
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("up must not be parallel to the viewing direction")
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    f = 0.5 * height / np.tan(np.radians(fov_deg) / 2.0)
    K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    return Camera(K=K, R=R, t=-R @ eye)


def image_size(camera: Camera) -> tuple[int, int]:
    """(width, height) implied by a centred principal point: (2 cx + 1, 2 cy + 1)."""
    return int(round(2 * camera.K[0, 2] + 1)), int(round(2 * camera.K[1, 2] + 1))


def surface_colors(
    mesh, triangle: np.ndarray, bary: np.ndarray, default: tuple = DEFAULT_GREY
) -> np.ndarray:
    """Colour of ``mesh`` at surface points given by triangle ids (N,) and barycentric weights
    (N, 3): texture (bilinear), else vertex colours, else face colours, else ``default``.

    Returns (N, 3) float64 in [0, 1].
    """
    source = mesh_color_source(mesh)
    if source is None:
        return np.broadcast_to(np.asarray(default, dtype=np.float64), (len(triangle), 3)).copy()
    bary = np.asarray(bary, dtype=np.float64)
    rgb = geometry_surface_colors(np.asarray(mesh.faces), triangle, bary[:, 1:], **source)
    return rgb.astype(np.float64)


def pixel_rays(camera: Camera, width: int, height: int) -> np.ndarray:
    """Unit world directions (H * W, 3) of the rays through every pixel centre, row-major.

    The same as ``camera.rays`` for a pixel grid, computed without (N, 3) matrix products.
    """
    K, R = camera.K, camera.R
    x = (np.arange(width, dtype=np.float64) - K[0, 2])[None, :]
    y = (np.arange(height, dtype=np.float64) - K[1, 2])[:, None]
    cy = np.broadcast_to(y / K[1, 1], (height, width)).ravel()
    cx = np.broadcast_to((x - K[0, 1] * y / K[1, 1]) / K[0, 0], (height, width)).ravel()
    d = cx[:, None] * R[0] + cy[:, None] * R[1] + R[2]
    d /= np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
    return d


def _cast(mesh, camera: Camera, width: int, height: int):
    """Cast one ray per pixel: directions (N, 3), hit distance (N,), triangle (N,) (-1 off the
    mesh), barycentric weights (N, 3) of the hit triangle's vertices; N = H * W, row-major."""
    from i3dmm.geometry.open3d_import import open3d

    o3d = open3d()

    verts = np.asarray(mesh.vertices, dtype=np.float32)
    faces = np.asarray(mesh.faces, dtype=np.uint32)
    if len(faces) == 0:
        raise ValueError("mesh has no triangles")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(faces))
    dirs = pixel_rays(camera, width, height)
    rays = np.empty((len(dirs), 6), dtype=np.float32)
    rays[:, :3] = camera.center()
    rays[:, 3:] = dirs
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    t_hit = ans["t_hit"].numpy().astype(np.float64)
    tri = ans["primitive_ids"].numpy().astype(np.int64)
    hit = np.isfinite(t_hit)
    tri[~hit] = -1
    buv = ans["primitive_uvs"].numpy().astype(np.float64)
    bary = np.stack([1.0 - buv[:, 0] - buv[:, 1], buv[:, 0], buv[:, 1]], axis=1)
    bary[~hit] = 0.0
    return dirs, t_hit, tri, bary


def surface_normals(mesh, triangle: np.ndarray, bary: np.ndarray, smooth: bool = True):
    """Unit normals (N, 3) at surface points (triangle ids (N,), barycentric weights (N, 3)):
    interpolated vertex normals if ``smooth``, else face normals."""
    if smooth:
        vn = np.asarray(mesh.vertex_normals)
        normal = np.einsum("nk,nkd->nd", bary, vn[np.asarray(mesh.faces)[triangle]])
    else:
        normal = np.asarray(mesh.face_normals)[triangle].copy()
    return normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)


def render_mesh(
    mesh,
    camera: Camera,
    width: int,
    height: int,
    background: tuple = (1.0, 1.0, 1.0),
    ambient: float = 0.35,
    light_dir: np.ndarray | None = None,
    smooth: bool = True,
) -> Render:
    """Ray-cast ``mesh`` (a ``trimesh.Trimesh``) through every pixel of ``camera``.

    Shading is Lambertian, two-sided: ``ambient + (1 - ambient) * |n . l|`` with ``l`` the
    viewing ray (a head light) unless ``light_dir`` (world, pointing from the light towards the
    scene) is given; ``smooth`` interpolates vertex normals, else face normals are used.
    """
    if width < 1 or height < 1:
        raise ValueError(f"width and height must be positive, got {width}x{height}")
    if not 0.0 <= ambient <= 1.0:
        raise ValueError(f"ambient must be in [0, 1], got {ambient}")
    dirs, t_hit, tri, bary = _cast(mesh, camera, width, height)
    hit = tri >= 0
    rgb = np.empty((len(dirs), 3))
    rgb[:] = np.asarray(background, dtype=np.float64)
    albedo = rgb.copy()
    normal = np.zeros((len(dirs), 3))
    if hit.any():
        th, bh = tri[hit], bary[hit]
        col = surface_colors(mesh, th, bh)
        normal[hit] = surface_normals(mesh, th, bh, smooth)
        if light_dir is None:
            ldir = dirs[hit]
        else:
            ldir = np.asarray(light_dir, dtype=np.float64).reshape(1, 3)
            ldir = ldir / np.linalg.norm(ldir)
        lam = np.abs(np.sum(normal[hit] * ldir, axis=1, keepdims=True))
        albedo[hit] = col
        rgb[hit] = col * (ambient + (1.0 - ambient) * lam)
    depth = np.full(len(dirs), np.inf)
    depth[hit] = t_hit[hit] * (dirs[hit] @ camera.R[2])
    shape = (height, width)
    return Render(
        rgb=rgb.reshape(*shape, 3).astype(np.float32),
        albedo=albedo.reshape(*shape, 3).astype(np.float32),
        depth=depth.reshape(shape),
        mask=hit.reshape(shape),
        triangle=tri.reshape(shape),
        bary=bary.reshape(*shape, 3).astype(np.float32),
        normal=normal.reshape(*shape, 3).astype(np.float32),
        view=dirs.reshape(*shape, 3).astype(np.float32),
    )


def draw_points(
    img: np.ndarray,
    px: np.ndarray,
    color: tuple = (255, 0, 0),
    radius: float = 3.0,
) -> np.ndarray:
    """A copy of ``img`` (H, W, 3) with filled discs at pixel positions ``px`` (N, 2) = (x, y).

    Rows with NaN are skipped. ``color`` is in the image's value range (0-255 for uint8).
    """
    out = np.array(img, copy=True)
    if out.ndim != 3:
        raise ValueError(f"img must be (H, W, 3), got shape {out.shape}")
    px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
    h, w = out.shape[:2]
    r = int(np.ceil(radius))
    for x, y in px:
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        x0, x1 = max(int(np.floor(x)) - r, 0), min(int(np.ceil(x)) + r + 1, w)
        y0, y1 = max(int(np.floor(y)) - r, 0), min(int(np.ceil(y)) + r + 1, h)
        if x0 >= x1 or y0 >= y1:
            continue
        yy, xx = np.mgrid[y0:y1, x0:x1]
        disc = (xx - x) ** 2 + (yy - y) ** 2 <= radius**2
        out[y0:y1, x0:x1][disc] = color
    return out


def put_label(img: np.ndarray, text: str, color: tuple = (0, 0, 0)) -> np.ndarray:
    """A copy of the uint8 image with ``text`` written in its top-left corner, wrapped at
    spaces where a line would be wider than the image."""
    from PIL import Image, ImageDraw

    pil = Image.fromarray(to_uint8(img))
    draw = ImageDraw.Draw(pil)
    lines = [""]
    for word in text.split(" "):
        trial = f"{lines[-1]} {word}" if lines[-1] else word
        if lines[-1] and draw.textlength(trial) > pil.width - 8:
            lines.append(word)
        else:
            lines[-1] = trial
    draw.multiline_text((4, 2), "\n".join(lines), fill=tuple(int(c) for c in color))
    return np.asarray(pil)


def tile_images(images: list[np.ndarray], cols: int, pad: int = 2) -> np.ndarray:
    """Arrange equally sized (H, W, 3) uint8 images in a grid with ``cols`` columns (white gaps)."""
    if not images:
        raise ValueError("images must not be empty")
    if cols < 1:
        raise ValueError(f"cols must be positive, got {cols}")
    h, w = images[0].shape[:2]
    if any(im.shape[:2] != (h, w) for im in images):
        raise ValueError("images must all have the same size")
    rows = -(-len(images) // cols)
    out = np.full((rows * (h + pad) + pad, cols * (w + pad) + pad, 3), 255, dtype=np.uint8)
    for k, im in enumerate(images):
        r, c = divmod(k, cols)
        y, x = pad + r * (h + pad), pad + c * (w + pad)
        out[y : y + h, x : x + w] = to_uint8(im)[..., :3]
    return out


def front_camera(
    mesh, landmarks=None, width: int = 256, height: int = 320, fov_deg: float = 40.0
) -> Camera:
    """A camera looking at the face of a raw scan.

    ``landmarks`` is a :class:`i3dmm.contract.RawLandmarks` or None. Uses its ``camera`` when
    present (rescaled to ``width`` x ``height`` around the principal point), else a look-at from
    the ``face_3d`` landmarks (eyes/mouth plane normal, away from the mesh centre), else looks
    along -z at the bounding box centre.
    """
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    lo, hi = verts.min(0), verts.max(0)
    centre = (lo + hi) / 2.0
    extent = float(np.linalg.norm(hi - lo))
    if landmarks is not None and landmarks.camera is not None:
        cam = landmarks.camera
        w0, h0 = image_size(cam)
        s = min(width / w0, height / h0)
        K = np.array(cam.K, dtype=np.float64)
        K[:2, :2] *= s
        K[0, 2], K[1, 2] = (width - 1) / 2.0, (height - 1) / 2.0
        return Camera(K=K, R=cam.R, t=cam.t)
    if landmarks is not None and landmarks.face_3d is not None:
        f3 = landmarks.face_3d
        eyes = f3[[0, 1, 2, 3]].mean(0)
        mouth = f3[[5, 6]].mean(0)
        across = f3[3] - f3[0]
        down = mouth - eyes
        normal = np.cross(down, across)
        target = (eyes + mouth) / 2.0
        if np.dot(normal, target - centre) < 0:
            normal = -normal
        normal /= np.linalg.norm(normal)
        up = -down / np.linalg.norm(down)
        dist = 0.9 * extent / np.tan(np.radians(fov_deg) / 2.0) / 2.0
        return look_at_camera(target + dist * normal, target, up, fov_deg, width, height)
    dist = 0.6 * extent / np.tan(np.radians(fov_deg) / 2.0)
    eye = centre + np.array([0.0, 0.0, dist])
    return look_at_camera(eye, centre, np.array([0.0, 1.0, 0.0]), fov_deg, width, height)

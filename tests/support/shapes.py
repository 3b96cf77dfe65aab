"""Analytic test meshes shared by the preprocessing tests (surfaces of revolution about y)."""

import numpy as np


def revolution(radius, ys, n_around=64, top_pole=True):
    """Open-bottom surface of revolution: rings at heights ``ys`` (top first) with radii
    ``radius(y)``; outward-facing triangles; a pole vertex closes the top.

    Returns vertices (V, 3), faces (F, 3).
    """
    ys = np.asarray(ys, dtype=np.float64)
    ang = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    rings = []
    for y in ys:
        r = radius(y)
        rings.append(np.stack([r * np.sin(ang), np.full_like(ang, y), r * np.cos(ang)], axis=1))
    verts = np.concatenate(rings)
    faces = []
    for k in range(len(ys) - 1):
        a = k * n_around + np.arange(n_around)
        b = k * n_around + (np.arange(n_around) + 1) % n_around
        c, d = a + n_around, b + n_around
        faces.append(np.stack([a, c, b], axis=1))
        faces.append(np.stack([b, c, d], axis=1))
    faces = np.concatenate(faces)
    if top_pole:
        pole = len(verts)
        verts = np.concatenate([verts, [[0.0, ys[0], 0.0]]])
        a = np.arange(n_around)
        b = (a + 1) % n_around
        faces = np.concatenate([faces, np.stack([np.full(n_around, pole), a, b], axis=1)])
    return verts, faces


def head_radius(y):
    """Head (y in [-90, 100]), neck down to y = -250, shoulders below (mm)."""
    if y > -60:
        return max(90.0 * np.sqrt(max(1 - ((y - 10) / 95.0) ** 2, 0.0)), 2.0)
    if y > -250:
        return 55.0
    return 55.0 + 1.2 * (-250 - y)


#: Face landmarks (mm) on/near the front of the head of ``head_radius`` (x left, y up).
HEAD_FACE = np.array(
    [
        [-45.0, 20.0, 70.0],
        [-15.0, 20.0, 85.0],
        [15.0, 20.0, 85.0],
        [45.0, 20.0, 70.0],
        [0.0, -20.0, 100.0],
        [-25.0, -45.0, 80.0],
        [25.0, -45.0, 80.0],
        [0.0, -75.0, 70.0],
    ]
)


def head_mesh():
    """Head-neck-shoulders surface (mm), open at the bottom: vertices, faces."""
    ys = np.concatenate([np.linspace(105.0, -250.0, 120), np.linspace(-255.0, -330.0, 16)])
    return revolution(head_radius, ys, n_around=96)


def write_scan(root, scan, subject=0, split="train", seed=0, units="mm", face=None, ears=None):
    """Write one posed head scan (PLY with vertex colours + landmarks JSON) under ``root``.

    ``subject`` scales the head; the pose is random from ``seed``; ``face`` (8, 3) and ``ears``
    (4, 3, left ear; the right one is always covered) in canonical mm override the landmarks.
    Returns the sheet row (dict) and the true pose (4, 4, canonical mm -> raw units).
    """
    import json
    from pathlib import Path

    import trimesh
    from scipy.spatial.transform import Rotation

    from i3dmm import io
    from i3dmm.contract import UNITS_TO_MM

    rng = np.random.default_rng(seed)
    s = np.array([1.0 + 0.05 * subject, 1.0 - 0.03 * subject, 1.0 + 0.02 * subject])
    v, f = head_mesh()
    v = v * s
    face = HEAD_FACE * s if face is None else np.asarray(face)
    if ears is None:  # the left ear's four points, moved onto the surface
        from i3dmm.geometry.surface import query_surface

        ears = np.array([[88.0, 30, 0], [88, -30, 0], [90, 0, 15], [90, 0, -15]]) * s
        ears = query_surface(v, f, ears, sign_rays=1).closest.astype(np.float64)
    R = Rotation.from_euler("xyz", rng.uniform(-30, 30, 3), degrees=True).as_matrix()
    unit = UNITS_TO_MM[units]
    pose = np.eye(4)
    pose[:3, :3] = R / unit
    pose[:3, 3] = rng.uniform(-100, 100, 3) / unit

    def tf(p):
        return p @ pose[:3, :3].T + pose[:3, 3]

    colors = np.stack([128 + v[:, 1] / 3, 128 + v[:, 0] / 3, 128 + v[:, 2] / 3], 1)
    mesh = trimesh.Trimesh(tf(v), f, vertex_colors=colors.clip(0, 255).astype(np.uint8))
    d = Path(root) / "scans" / scan
    io.write_mesh(d / "mesh.ply", mesh)
    doc = {
        "units": units,
        "face_3d": tf(face).tolist(),
        "ears_3d": {"left": tf(ears).tolist(), "right": None},
    }
    d.mkdir(parents=True, exist_ok=True)
    (d / "landmarks.json").write_text(json.dumps(doc))
    row = {
        "scan": scan,
        "subject": f"p{subject}",
        "expression": "neutral",
        "hairstyle": "short",
        "split": split,
        "mesh": f"scans/{scan}/mesh.ply",
        "landmarks": f"scans/{scan}/landmarks.json",
    }
    return row, pose

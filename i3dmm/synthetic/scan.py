"""One raw scan in memory: the bust surface with scanner defects and debris, random pose and
units, texture, front photo, landmarks document and ground truth."""

from __future__ import annotations

import numpy as np

from i3dmm.contract import ALL_LANDMARKS, UNITS_TO_MM, Camera
from i3dmm.synthetic.common import NECK_V, rotation_xyz
from i3dmm.synthetic.dataset_spec import ScanSpec
from i3dmm.synthetic.defects import ScanMesh, apply_defects, vertex_normals
from i3dmm.synthetic.hair import extra_hair, hair_weight, waves
from i3dmm.synthetic.mesh import debris_blobs, ring_params, stitch_rings
from i3dmm.synthetic.settings import SynthConfig
from i3dmm.synthetic.shape import mean_subject
from i3dmm.synthetic.surface import surface_points
from i3dmm.synthetic.template import Template
from i3dmm.synthetic.texture import make_texture


def front_camera_canonical(rng: np.random.Generator, width: int, height: int) -> Camera:
    """Front camera in the canonical frame (mm), about 60 cm in front of the face."""
    from i3dmm.render import look_at_camera

    eye = np.array([0.0, -60.0, 700.0]) + rng.uniform(-15, 15, 3)
    target = np.array([0.0, -85.0, 0.0]) + rng.uniform(-5, 5, 3)
    return look_at_camera(eye, target, np.array([0.0, 1.0, 0.0]), 40.0, width, height)


def make_scan(cfg: SynthConfig, tpl: Template, spec: ScanSpec, index: int, texels: tuple) -> dict:
    """Build one scan in memory: mesh, texture, landmarks document, truth.

    ``texels`` = (texel_B, texel_u) from the template. Returns a dict with ``mesh``
    (trimesh, raw coordinates), ``front`` (H, W, 3) uint8, ``landmarks`` (JSON document),
    ``truth`` (JSON document) and ``truth_arrays`` (template_points, param_uv, extra_hair).
    """
    rng = np.random.default_rng([cfg.seed, 1, index])
    tilt = float(rng.uniform(*cfg.head_tilt_deg))
    mesh, clumps = scan_surface(cfg, tpl, spec, tilt, rng)
    counts = apply_defects(mesh, spec.defects, tpl, rng)
    n_surface = len(mesh.X)
    n_debris, n_debris_vertices = add_debris(mesh, cfg.debris, rng)
    # true landmarks (noise-free surface), covered ears -> NaN
    lu, lv = tpl.landmark_uv[:, 0], tpl.landmark_uv[:, 1]
    sp = spec.subject_params
    lm = surface_points(tpl, sp, spec.expression, spec.hairstyle, lu, lv, None, clumps, tilt)
    if spec.hairstyle == "long":
        lm[8:] = np.nan
    pose, euler, R, t = random_pose(cfg, spec.units, rng)
    tex = make_texture(texels[0], texels[1], sp, spec.expression, spec.hairstyle, rng)
    raw_mesh = _textured_mesh(mesh.X @ pose[:3, :3].T + pose[:3, 3], mesh.faces, mesh.uv, tex)
    lm_raw = lm @ pose[:3, :3].T + pose[:3, 3]
    cam, front = front_photo(cfg, raw_mesh, R, t, 1.0 / UNITS_TO_MM[spec.units], rng)
    doc = landmark_document(cfg, spec, cam, lm_raw, rng)
    pose_info = {"pose": pose, "euler": euler, "R": R, "t": t, "tilt": tilt}
    debris = (n_surface, n_debris, n_debris_vertices)
    truth, arrays = _truth_record(spec, mesh, lm, lm_raw, pose_info, debris, counts)
    arrays["extra_hair"] = extra_hair(
        tpl, spec.hairstyle, mesh.param[:, 0], mesh.param[:, 1]
    ).astype(np.float32)
    return {
        "mesh": raw_mesh,
        "front": front,
        "landmarks": doc,
        "truth": truth,
        "truth_arrays": arrays,
    }


def _truth_record(spec: ScanSpec, mesh, lm, lm_raw, pose_info: dict, debris: tuple, counts):
    """The scan's truth document and arrays (the generator's record, never read by the
    pipeline): pose, landmarks, generating parameters, template correspondences."""
    n_surface, n_debris, n_debris_vertices = debris
    params = {
        "subject": spec.subject,
        "expression": spec.expression,
        "hairstyle": spec.hairstyle,
        "split": spec.split,
        "subject_params": spec.subject_params,
        "rotation_euler_xyz_deg": pose_info["euler"],
        "rotation": pose_info["R"],
        "translation_mm": pose_info["t"],
        "head_tilt_deg": pose_info["tilt"],
        "n_vertices": len(mesh.X),
        "n_surface_vertices": n_surface,
        "n_debris": n_debris,
        "n_debris_vertices": n_debris_vertices,
        "defects": counts,
        "landmark_kind": spec.landmark_kind,
    }
    truth = {
        "scan": spec.scan,
        "pose": pose_info["pose"],
        "units": spec.units,
        "landmarks_3d": lm_raw,
        "landmarks_canonical": lm,
        "names": list(ALL_LANDMARKS),
        "params": params,
    }
    arrays = {
        "template_points": mesh.template.astype(np.float32),
        "param_uv": mesh.param.astype(np.float32),
    }
    return truth, arrays


def scan_surface(
    cfg: SynthConfig, tpl: Template, spec: ScanSpec, tilt: float, rng: np.random.Generator
) -> tuple[ScanMesh, tuple]:
    """The noisy bust surface of a scan (canonical mm) with its truth, and its hair clumps."""
    sp = spec.subject_params
    n_target = int(cfg.vertices * rng.uniform(0.9, 1.1))
    u, v, counts = ring_params(tpl, n_target, rng)
    faces = stitch_rings(u, counts)
    hw = hair_weight(tpl, spec.hairstyle, u, v)
    sigma = cfg.noise_mm * (1 - hw) + cfg.hair_noise_mm * hw
    noise = rng.normal(0.0, 1.0, len(u)) * sigma
    clumps = waves(rng, 8, (12.0, 40.0))
    X = surface_points(tpl, sp, spec.expression, spec.hairstyle, u, v, noise, clumps, tilt)
    T = surface_points(tpl, mean_subject(), "neutral", "short", u, v)
    mesh = ScanMesh(X, faces, tpl.texture_uv(u, v), T, np.stack([u, v], axis=1))
    return mesh, clumps


def add_debris(mesh: ScanMesh, max_pieces: int, rng: np.random.Generator) -> tuple[int, int]:
    """Append 0..``max_pieces`` floating blobs (no template point, no ``(u, v)``); returns the
    number of pieces and of their vertices."""
    n = int(rng.integers(0, max_pieces + 1)) if max_pieces else 0
    N = vertex_normals(mesh.X, mesh.faces)
    head = mesh.param[:, 1] <= NECK_V[0]
    dv, df, anchor = debris_blobs(rng, mesh.X, N, n, head)
    nan = np.full((len(dv), 3), np.nan)
    start = len(mesh.X)
    mesh.add_vertices(dv, mesh.uv[anchor], nan, nan[:, :2])
    mesh.faces = np.concatenate([mesh.faces, df + start])
    return n, len(dv)


def random_pose(
    cfg: SynthConfig, units: str, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pose (4, 4) canonical mm -> raw units (scaled rotation, translation), its Euler angles
    (3,) in degrees, rotation (3, 3) and translation (3,) in mm."""
    scale = 1.0 / UNITS_TO_MM[units]
    euler = rng.uniform(-cfg.max_rotation_deg, cfg.max_rotation_deg, 3)
    R = rotation_xyz(euler)
    t = rng.uniform(-cfg.max_translation_mm, cfg.max_translation_mm, 3)
    pose = np.eye(4)
    pose[:3, :3] = scale * R
    pose[:3, 3] = scale * t
    return pose, euler, R, t


def _textured_mesh(verts: np.ndarray, faces: np.ndarray, uv: np.ndarray, tex: np.ndarray):
    import trimesh
    from PIL import Image

    visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
    return trimesh.Trimesh(verts, faces, visual=visual, process=False)


def front_photo(cfg: SynthConfig, mesh, R, t, scale: float, rng: np.random.Generator):
    """The front camera in raw coordinates and its (H, W, 3) uint8 render of ``mesh``;
    ``R``, ``t`` the pose's rotation and mm translation, ``scale`` raw units per mm."""
    from i3dmm.render import render_mesh

    cam_c = front_camera_canonical(rng, cfg.image_width, cfg.image_height)
    # canonical camera -> raw: x_cam = Rc x + tc with x = R^T (x_raw / s - t)
    Rr = cam_c.R @ R.T
    cam = Camera(K=cam_c.K, R=Rr, t=scale * (cam_c.t - Rr @ t))
    front = render_mesh(  # a copy: normals cached on ``mesh`` would go into the OBJ
        mesh.copy(), cam, cfg.image_width, cfg.image_height, background=(0.86, 0.87, 0.9)
    ).image()
    return cam, front


def landmark_document(
    cfg: SynthConfig, spec: ScanSpec, cam: Camera, lm_raw: np.ndarray, rng: np.random.Generator
) -> dict:
    """The scan's landmarks JSON: noisy face landmarks (2D, 3D or none) and ear landmarks."""
    scale = 1.0 / UNITS_TO_MM[spec.units]
    doc: dict = {"units": spec.units, "image": "front.png", "camera": cam.to_dict()}
    noise_3d = rng.normal(0, cfg.landmark_noise_mm * scale, (8, 3))
    noise_2d = rng.normal(0, cfg.face_2d_noise_px, (8, 2))
    if spec.landmark_kind == "face_3d":
        doc["face_3d"] = lm_raw[:8] + noise_3d
    elif spec.landmark_kind == "face_2d":
        doc["face_2d"] = cam.project(lm_raw[:8]) + noise_2d
    ears = {}
    for side, sl in (("left", slice(8, 12)), ("right", slice(12, 16))):
        if spec.hairstyle != "long":
            ears[side] = lm_raw[sl] + rng.normal(0, cfg.landmark_noise_mm * scale, (4, 3))
        else:
            ears[side] = None
    doc["ears_3d"] = ears
    return doc

"""Real and real-derived heads through lift -> crop -> register -> close -> sample.

The data lives outside the repository (``../shared/data``, see its README; never copied here)
and the tests skip where it is absent. Each test builds a raw scan in the contract of
``config/README.md`` from it (millimetres or centimetres, a random pose, a front photo rendered
with its camera, landmarks detected by dlib or given as ``face_3d``) and registers it against
the small generator training set of :mod:`tests.support.synth_data`.
"""

import json
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from i3dmm import io
from i3dmm.contract import UNITS_TO_MM
from i3dmm.preprocess.landmarks import LandmarkConfig
from i3dmm.preprocess.steps import PreprocessConfig, run_close, run_crop, run_lift, run_register
from i3dmm.render import look_at_camera, render_mesh
from i3dmm.sampling import SamplingConfig, run_sample
from i3dmm.synthetic.ict import FACE_LANDMARK_IDS, LEFT_EAR_IDS, RIGHT_EAR_IDS
from tests.support import SHARED_DATA
from tests.support.synth_data import preprocessed

LPS = SHARED_DATA / "lee-perry-smith"
ICT = SHARED_DATA / "ict-facekit"

#: Millimetres per unit of LeePerrySmith.glb (the data README: measured by fitting the ICT model).
LPS_MM = 50.9
#: The 8 face landmarks of the Lee Perry-Smith scan (glb coordinates x LPS_MM, mm) as a person
#: puts them: picked by hand on a zoomed textured front render (eye corners at the ends of the
#: closed lids' line, the nose tip, the mouth corners at the ends of the lip line, the lowest
#: point of the chin) and lifted onto the mesh.
LPS_FACE = np.array(
    [
        [-50.3, 82.9, 86.6],
        [-21.4, 86.8, 93.5],
        [11.1, 86.2, 93.8],
        [39.9, 83.2, 86.0],
        [-5.4, 58.0, 131.2],
        [-24.6, 19.6, 106.0],
        [16.7, 21.2, 105.8],
        [-3.7, -25.7, 102.9],
    ]
)
#: Vertices 0-11247 are the ICT skin (face, ears, head and neck); the rest is inside.
ICT_SKIN = 11248


def random_pose(seed: int, unit_mm: float) -> np.ndarray:
    """(4, 4) scan frame (mm) -> raw mesh units: rotation up to 25 deg about each axis, a
    shift up to 0.5 m, then the unit."""
    rng = np.random.default_rng(seed)
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("xyz", rng.uniform(-25, 25, 3), degrees=True).as_matrix()
    pose[:3, 3] = rng.uniform(-500, 500, 3)
    return np.diag([1 / unit_mm] * 3 + [1.0]) @ pose


def apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.asarray(p) @ T[:3, :3].T + T[:3, 3]


def lps_mesh() -> trimesh.Trimesh:
    """The Lee Perry-Smith scan in mm with its colour map (V flipped: the map is stored
    top-down for the glb's UVs, as the render of the textured face shows)."""
    from PIL import Image

    mesh = trimesh.load(LPS / "LeePerrySmith.glb", force="mesh", process=False)
    uv = np.asarray(mesh.visual.uv, dtype=np.float64).copy()
    uv[:, 1] = 1.0 - uv[:, 1]
    image = Image.open(LPS / "Map-COL.jpg").convert("RGB")
    return trimesh.Trimesh(
        vertices=np.asarray(mesh.vertices) * LPS_MM,
        faces=mesh.faces,
        visual=trimesh.visual.TextureVisuals(uv=uv, image=image),
        process=False,
    )


def write_raw_scan(root: Path, mesh, face_mm, units: str, seed: int, give_face: bool, ears=None):
    """Write mesh (scan frame, mm) posed at random in ``units`` + a front photo + landmarks
    JSON under ``root``; returns (mesh path, landmarks path, (4, 4) pose mm -> raw)."""
    unit = UNITS_TO_MM[units]
    T = random_pose(seed, unit)
    raw = mesh.copy()
    raw.vertices = apply(T, mesh.vertices)
    suffix = ".obj" if getattr(mesh.visual, "kind", None) == "texture" else ".ply"
    io.write_mesh(root / f"mesh{suffix}", raw)
    # the front camera in the scan frame: 700 mm in front of the face, head up
    centre = np.mean(face_mm[[0, 3, 5, 6]], axis=0)
    eye = apply(T, centre + [0.0, 0.0, 700.0])
    cam = look_at_camera(eye, apply(T, centre), T[:3, :3] @ [0.0, 1.0, 0.0], 30.0, 480, 640)
    io.write_image(root / "front.png", render_mesh(raw, cam, 480, 640).image())
    doc = {"units": units, "image": "front.png", "camera": cam.to_dict()}
    if give_face:
        doc["face_3d"] = apply(T, face_mm).tolist()
    doc["ears_3d"] = ears(T) if ears else {"left": None, "right": None}
    (root / "landmarks.json").write_text(json.dumps(doc))
    return root / f"mesh{suffix}", root / "landmarks.json", T


def run_chain(scan: str, mesh_path, lm_path, out: Path) -> dict:
    """lift -> crop -> register (against the generator training set) -> close -> sample;
    returns seconds per step and the output paths."""
    train = preprocessed(noise=False)
    cfg = PreprocessConfig()
    times, t = {}, time.perf_counter()

    def tick(name):
        nonlocal t
        times[name] = round(time.perf_counter() - t, 2)
        t = time.perf_counter()

    run_lift(
        scan=scan,
        mesh_path=mesh_path,
        landmarks_path=lm_path,
        cfg=LandmarkConfig(),
        out=out / "lm.json",
    )
    tick("lift")
    run_crop(
        scan=scan,
        mesh_path=mesh_path,
        lifted_path=out / "lm.json",
        cfg=cfg.crop,
        out=out / "crop.ply",
        out_texture=out / "crop_texture.npz",
    )
    tick("crop")
    run_register(
        scan=scan,
        lifted_path=out / "lm.json",
        cropped_path=out / "crop.ply",
        summary_path=train / "align/summary.json",
        patches_path=train / "align/patches.npz",
        cfg=cfg.align,
        out=out / "align.json",
    )
    tick("register")
    run_close(
        scan=scan,
        cropped_path=out / "crop.ply",
        lifted_path=out / "lm.json",
        align_path=out / "align.json",
        cfg=cfg.close,
        out_head=out / "head.ply",
        out_transform=out / "transform.json",
        out_landmarks=out / "landmarks.json",
        cropped_texture=out / "crop_texture.npz",
        out_texture=out / "texture.npz",
    )
    tick("close")
    run_sample(
        scan,
        out / "head.ply",
        out / "landmarks.json",
        out / "transform.json",
        SamplingConfig(num_samples=20000),
        out / "samples.npz",
        texture_path=out / "texture.npz",
    )
    tick("sample")
    print(scan, "seconds per step:", times)
    return times


def check_head(out: Path, neck_width_mm: float) -> tuple[trimesh.Trimesh, float]:
    """Watertight, inside the cube, and no shoulder: below the chin the head is no wider
    (across, x of the model frame) than ``neck_width_mm``. Returns the head and mm per unit."""
    head = io.load_mesh(out / "head.ply")
    mpu = io.read_json(out / "transform.json")["mm_per_unit"]
    assert head.is_watertight and head.is_winding_consistent and head.volume > 0
    assert np.abs(head.vertices).max() <= 1.0
    lm = io.read_landmarks(out / "landmarks.json")
    below = head.vertices[:, 1] < lm[7, 1] - 20.0 / mpu  # 2 cm below the chin
    assert below.any()
    width = float(np.ptp(head.vertices[below, 0]) * mpu)
    height = float(np.ptp(head.vertices[:, 1]) * mpu)
    print(out.name, f"width below the chin {width:.0f} mm, height {height:.0f} mm")
    assert width < neck_width_mm
    samples = io.read_npz(out / "samples.npz")
    assert np.isfinite(samples["sdf"]).all() and (samples["sdf"] < 0).any()
    return head, mpu


lps_needed = pytest.mark.skipif(not LPS.is_dir(), reason=f"{LPS} not present")
ict_needed = pytest.mark.skipif(not ICT.is_dir(), reason=f"{ICT} not present")


@lps_needed
@pytest.mark.parametrize("give_face", [False, True], ids=["detected", "face_3d"])
def test_lee_perry_smith_bust_becomes_a_closed_head_without_shoulders(tmp_path, give_face):
    pytest.importorskip("dlib")
    mesh = lps_mesh()
    scan = "lps_face3d" if give_face else "lps_detect"
    mesh_path, lm_path, T = write_raw_scan(tmp_path, mesh, LPS_FACE, "mm", 7, give_face)
    out = tmp_path / scan
    run_chain(scan, mesh_path, lm_path, out)
    # a real neck is well under 16 cm wide; these shoulders are 43 cm
    head, _ = check_head(out, neck_width_mm=160.0)
    # the head keeps the scan's 1024^2 colour map on every face but the neck wall and patch
    tex = io.read_texture(out / "texture.npz")
    assert tex["image"].shape == (1024, 1024, 3)
    textured = np.isfinite(tex["face_uv"]).all(axis=(1, 2))
    assert len(textured) == len(head.faces) and textured.mean() > 0.9
    lifted = np.array(io.read_json(out / "lm.json")["landmarks"], dtype=float)[:8]
    err = np.linalg.norm(lifted - apply(T, LPS_FACE), axis=1)
    print(scan, "landmark error mm", np.round(err, 1))
    # dlib's 68-point model puts the outer corners of closed eyes on the upper lid, 7-14 mm
    # from the corner a person marks; every other landmark is within 5 mm.
    assert np.all(np.delete(err, [0, 3]) < 5.0)
    assert np.all(err[[0, 3]] < (5.0 if give_face else 15.0))


def obj_triangles(path: Path) -> np.ndarray:
    """(F, 3) vertex ids of an OBJ's faces, polygons fanned (trimesh would split the vertices
    at UV seams and renumber them; the model's arrays use the file's vertex order)."""
    tris = []
    for line in path.read_text().splitlines():
        if line.startswith("f "):
            ids = [int(tok.split("/")[0]) - 1 for tok in line.split()[1:]]
            tris += [(ids[0], ids[k], ids[k + 1]) for k in range(1, len(ids) - 1)]
    return np.array(tris, dtype=np.int64)


def ict_head(seed: int) -> tuple[trimesh.Trimesh, np.ndarray, np.ndarray]:
    """An ICT-FaceKit identity (w ~ N(0, 1)), skin only, in mm with vertex colours (a skin tone
    varying with position: the model has none); returns the mesh, face (8, 3) and ears (8, 3)."""
    model = np.load(ICT / "ict_model.npz")
    rng = np.random.default_rng(seed)
    w = rng.normal(0.0, 1.0, len(model["id_modes"]))
    verts = (model["neutral"] + np.tensordot(w, model["id_modes"], axes=1)) * 10.0  # cm -> mm
    faces = obj_triangles(ICT / "generic_neutral_mesh.obj")
    skin = faces[(faces < ICT_SKIN).all(axis=1)]
    colors = np.stack(
        [200 + verts[:, 1] / 8, 160 + verts[:, 0] / 8, 140 + verts[:, 2] / 8], axis=1
    ).clip(0, 255)
    mesh = trimesh.Trimesh(
        verts[:ICT_SKIN], skin, vertex_colors=colors[:ICT_SKIN].astype(np.uint8), process=False
    )
    ears = verts[[*LEFT_EAR_IDS, *RIGHT_EAR_IDS]]
    return mesh, verts[list(FACE_LANDMARK_IDS)], ears


@ict_needed
@pytest.mark.parametrize("seed", [0, 1])
def test_ict_facekit_heads_close_and_fit_the_cube(tmp_path, seed):
    mesh, face, ears = ict_head(seed)

    def ear_doc(T):
        e = apply(T, ears)
        return {"left": e[:4].tolist(), "right": e[4:].tolist()}

    scan = f"ict{seed}"
    mesh_path, lm_path, T = write_raw_scan(tmp_path, mesh, face, "cm", seed, True, ear_doc)
    out = tmp_path / scan
    run_chain(scan, mesh_path, lm_path, out)
    check_head(out, neck_width_mm=160.0)

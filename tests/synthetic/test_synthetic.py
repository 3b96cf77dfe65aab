"""Synthetic raw-scan generator: contract, geometry, truth, determinism."""

import hashlib
from pathlib import Path

import numpy as np
import pytest

from i3dmm.config import from_mapping
from i3dmm.contract import SCAN_ID, UNITS_TO_MM
from i3dmm.io import load_mesh, read_json, read_npz, read_raw_landmarks, read_sheet
from i3dmm.synthetic import generator as S

TINY = dict(
    n_train_subjects=1,
    n_test_subjects=1,
    train_expressions=("neutral", "mouth_open"),
    test_expressions=("smile",),
    extra_hairstyles=("cap1",),
    vertices=22000,
    texture_size=256,
    image_width=256,
    image_height=320,
    cm_fraction=0.4,
    face_3d_fraction=0.4,
)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    cfg = S.SynthConfig(**TINY)
    sheet = S.generate_dataset(cfg, out)
    return cfg, out, sheet


@pytest.fixture(scope="module")
def template():
    return S.build_template()


def _crop_sides(points: np.ndarray, lm: np.ndarray) -> np.ndarray:
    """Signed distance to the paper's crop plane; negative = the kept (face) side."""
    v = lm[4] - lm[:4].mean(0)
    n = v / np.linalg.norm(v)
    return (points - (lm[7] + v / 2)) @ n


def test_sheet_and_files(tiny):
    cfg, out, sheet = tiny
    assert sheet.equals(read_sheet(out / "scans.tsv"))
    assert list(sheet["scan"]) == [
        "s01_neutral_short",
        "s01_mouth_open_short",
        "s01_neutral_cap1",
        "s01_neutral_long",
        "s02_smile_short",
    ]
    assert set(sheet["split"]) == {"train", "test"}
    assert all(SCAN_ID.match(s) for s in sheet["scan"])
    for scan in sheet["scan"]:
        assert (out / "scans" / scan / "front.png").exists()
        assert (out / "scans" / scan / "mesh.png").exists()
        assert (out / "truth" / f"{scan}.json").exists()
    assert (out / "truth" / "template.ply").exists()


def test_meshes_load_open_textured_and_sized(tiny):
    import open3d as o3d

    cfg, out, sheet = tiny
    for scan, row in sheet.iterrows():
        mesh = load_mesh(row["mesh"], scan)
        truth = read_json(out / "truth" / f"{scan}.json")
        n_main = len(mesh.vertices) - truth["params"]["n_debris_vertices"]
        assert 0.88 * cfg.vertices <= n_main <= 1.12 * cfg.vertices
        assert mesh.visual.kind == "texture" and mesh.visual.uv.shape == (len(mesh.vertices), 2)
        defects = set(truth["params"]["defects"])
        closed = "closed_bottom" in defects and defects <= {"closed_bottom", "flipped_patches"}
        assert mesh.is_watertight == closed
        o3 = o3d.io.read_triangle_mesh(row["mesh"], True)
        assert len(o3.triangles) == len(mesh.faces) and o3.has_textures()
        # head height (crown to chin, hair included) in the canonical frame
        pose = np.array(truth["pose"])
        can = (mesh.vertices - pose[:3, 3]) @ np.linalg.inv(pose[:3, :3]).T
        lm = np.array(truth["landmarks_canonical"], dtype=float)
        top = can[:n_main, 1].max()
        assert 180.0 <= top - lm[7, 1] <= 240.0, scan
        # shoulders: much wider than the head
        assert np.ptp(can[:n_main, 0]) > 330.0


def test_default_config_sizes():
    cfg = S.SynthConfig()
    assert 20000 <= 0.9 * cfg.vertices and 1.1 * cfg.vertices <= 60000
    specs = S.dataset_specs(cfg)
    assert 35 <= len(specs) <= 45
    train = {(s.expression) for s in specs if s.split == "train"}
    test = {(s.expression) for s in specs if s.split == "test"}
    assert not train & test
    assert {s.hairstyle for s in specs} == {"short", "long", "cap1", "cap2"}
    assert len({s.scan for s in specs}) == len(specs)


def test_truth_pose_maps_landmarks_within_noise(tiny):
    cfg, out, sheet = tiny
    kinds = set()
    for scan, row in sheet.iterrows():
        truth = read_json(out / "truth" / f"{scan}.json")
        lm = read_raw_landmarks(scan, row["landmarks"])
        pose = np.array(truth["pose"])
        scale = 1.0 / UNITS_TO_MM[truth["units"]]
        assert lm.units == truth["units"]
        sv = np.linalg.svd(pose[:3, :3], compute_uv=False)
        assert np.allclose(sv, scale)
        assert np.linalg.det(pose[:3, :3]) > 0
        assert np.linalg.norm(pose[:3, 3]) / scale <= cfg.max_translation_mm * np.sqrt(3)
        can = np.array(truth["landmarks_canonical"], dtype=float)
        raw = np.array(truth["landmarks_3d"], dtype=float)
        mapped = can @ pose[:3, :3].T + pose[:3, 3]
        assert np.allclose(mapped, raw, equal_nan=True)
        noise_3d = 5 * cfg.landmark_noise_mm * scale
        if lm.face_3d is not None:
            kinds.add("3d")
            assert np.abs(lm.face_3d - mapped[:8]).max() < noise_3d
        else:
            kinds.add("2d")
            assert (
                np.abs(lm.camera.project(mapped[:8]) - lm.face_2d).max() < 5 * cfg.face_2d_noise_px
            )
        if row["hairstyle"] == "long":
            assert np.isnan(lm.ears_3d).all() and np.isnan(raw[8:]).all()
        else:
            assert np.abs(lm.ears_3d - mapped[8:]).max() < noise_3d
        kinds.add(truth["units"])
    assert kinds == {"2d", "3d", "mm", "cm"}  # both paths occur with this seed


def test_front_image_shows_the_face(tiny):
    from i3dmm.io import read_image

    cfg, out, sheet = tiny
    for scan, row in sheet.iterrows():
        lm = read_raw_landmarks(scan, row["landmarks"])
        img = read_image(lm.image)
        assert img.shape == (cfg.image_height, cfg.image_width, 3)
        truth = read_json(out / "truth" / f"{scan}.json")
        px = lm.camera.project(np.array(truth["landmarks_3d"], dtype=float)[:8])
        assert (px > 0).all() and (px[:, 0] < cfg.image_width).all()
        assert (px[:, 1] < cfg.image_height).all()
        # the subject's right eye is on the image left, the nose between the eyes
        assert px[0, 0] < px[1, 0] < px[4, 0] < px[2, 0] < px[3, 0]
        assert px[1, 1] < px[4, 1] < px[5, 1] < px[7, 1]
        bg = img[2, 2].astype(int)
        nose = img[int(round(px[4, 1])), int(round(px[4, 0]))].astype(int)
        assert np.abs(nose - bg).sum() > 30


def test_dense_correspondence_at_landmarks(tiny):
    from scipy.spatial import cKDTree

    cfg, out, sheet = tiny
    tpl_lm = np.array(read_json(out / "truth" / "template.json")["landmarks"], dtype=float)
    for scan, row in sheet.iterrows():
        mesh = load_mesh(row["mesh"], scan)
        truth = read_json(out / "truth" / f"{scan}.json")
        arrays = read_npz(out / "truth" / f"{scan}.npz")
        tp = arrays["template_points"]
        assert tp.shape == (len(mesh.vertices), 3) and tp.dtype == np.float32
        n_debris = truth["params"]["n_debris_vertices"]
        # no template point: the debris (last) and the centre of a closed bust bottom
        n_cap = "closed_bottom" in truth["params"]["defects"]
        assert np.isnan(tp[len(tp) - n_debris :]).all()
        assert np.isnan(tp[: len(tp) - n_debris]).any(axis=1).sum() == n_cap
        raw = np.array(truth["landmarks_3d"], dtype=float)
        ok = np.isfinite(raw[:, 0])
        _, idx = cKDTree(mesh.vertices[: len(tp) - n_debris]).query(raw[ok])
        # the vertex nearest a true landmark corresponds to the template's landmark
        assert np.linalg.norm(tp[idx] - tpl_lm[ok], axis=1).max() < 6.0, scan


def test_debris_are_small_separate_pieces(tiny):
    import trimesh

    cfg, out, sheet = tiny
    found = 0
    for scan, row in sheet.iterrows():
        mesh = load_mesh(row["mesh"], scan)
        truth = read_json(out / "truth" / f"{scan}.json")
        # pieces of more than a few faces (trimesh also splits at non-manifold edges and
        # stray triangles): the bust and the debris blobs
        parts = [p for p in mesh.split(only_watertight=False) if len(p.faces) >= 40]
        sizes = sorted(len(p.vertices) for p in parts)
        assert len(parts) == 1 + truth["params"]["n_debris"]
        assert sum(sizes[:-1]) == truth["params"]["n_debris_vertices"]
        found += truth["params"]["n_debris"]
        assert isinstance(parts[0], trimesh.Trimesh)
    assert found > 0


def test_crop_plane_cuts_the_neck_on_generated_scans(tiny):
    cfg, out, sheet = tiny
    for scan, row in sheet.iterrows():
        mesh = load_mesh(row["mesh"], scan)
        truth = read_json(out / "truth" / f"{scan}.json")
        v = read_npz(out / "truth" / f"{scan}.npz")["param_uv"][:, 1]
        sd = _crop_sides(mesh.vertices, np.array(truth["landmarks_3d"], dtype=float))
        assert (sd[v <= S.NECK_V[0]] < 0).all(), scan  # whole head (and face) kept
        assert (sd[v >= S.N_RINGS - 1.5] > 0).all(), scan  # the bust bottom dropped


def test_crop_plane_keeps_the_head_and_meets_the_shoulders(template):
    """The paper's crop plane keeps the whole head with slack for every subject, expression and
    head tilt; with adult proportions it reaches the trapezius behind the neck of most busts
    (what a crop of real busts must cope with), never the bottom of the bust."""
    u, v, _ = S.ring_params(template, 6000, None)
    lu, lv = template.landmark_uv.T
    margins, reach = [], []
    for k in range(6):
        sp = S.sample_subject(np.random.default_rng([123, 0, k]))
        tilts = np.linspace(-12.0, 20.0, len(S.EXPRESSIONS))
        for expr, tilt in zip(S.EXPRESSIONS, tilts, strict=True):
            X = S.surface_points(template, sp, expr, "short", u, v, tilt_deg=tilt)
            lm = S.surface_points(template, sp, expr, "short", lu, lv, tilt_deg=tilt)
            nose = lm[4] - lm[:4].mean(0)
            assert 38.0 < -nose[1] < 50.0 and 15.0 < nose[2] < 30.0  # realistic nose
            sd = _crop_sides(X, lm)
            margins.append((-sd[v <= S.NECK_V[0]].max(), sd[v >= S.N_RINGS - 1.5].min()))
            reach.append((sd[v >= S.NECK_V[1]] < 0).any())
    margins = np.array(margins)
    assert margins[:, 0].min() > 10.0  # mm of slack: the head is kept
    assert margins[:, 1].min() > 0.0  # the bust bottom is dropped
    assert np.mean(reach) > 0.5


def test_template_mesh_is_an_oriented_open_disc(template):
    import trimesh

    mesh = S.template_mesh(template, 8000)
    edges = mesh.edges_sorted
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    assert counts.max() == 2  # manifold
    boundary = uniq[counts == 1]
    assert len(mesh.vertices) - len(uniq) + len(mesh.faces) == 1  # Euler characteristic: disc
    # the only boundary is the bottom ring
    bottom = template.rings[-1, 1]
    assert np.allclose(mesh.vertices[np.unique(boundary), 1], bottom, atol=1.0)
    # faces point outward (away from the vertical axis / up at the crown)
    c = mesh.triangles_center
    radial = c - np.array([0.0, 0.0, -10.0]) * [0, 0, 1]
    radial[:, 1] = np.where(c[:, 1] > 60, c[:, 1] - 0.0, 0.0)
    assert np.mean(np.sum(mesh.face_normals * radial, axis=1) > 0) > 0.97
    assert isinstance(mesh.visual, trimesh.visual.ColorVisuals)


@pytest.mark.parametrize(
    "expr,hair,tilt",
    [
        ("neutral", "long", 0.0),
        ("mouth_open", "long", 0.0),
        ("puff", "cap2", 0.0),
        ("neutral", "long", -12.0),
        ("mouth_open", "short", 20.0),
    ],
)
def test_surfaces_do_not_self_intersect(template, expr, hair, tilt):
    import pymeshlab

    u, v, counts = S.ring_params(template, 12000, np.random.default_rng(0))
    faces = S.stitch_rings(u, counts)
    for k in (1, 6):
        sp = S.sample_subject(np.random.default_rng([0, 0, k]))
        X = S.surface_points(template, sp, expr, hair, u, v, tilt_deg=tilt)
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(X, faces))
        ms.compute_selection_by_self_intersections_per_face()
        assert ms.current_mesh().selected_face_number() == 0


def test_expressions_deform_the_face(template):
    sp = S.mean_subject()
    lu, lv = template.landmark_uv.T

    def lm(expr):
        return S.surface_points(template, sp, expr, "short", lu, lv)

    neutral, open_, smile = lm("neutral"), lm("mouth_open"), lm("smile")
    assert open_[7, 1] < neutral[7, 1] - 8.0  # chin drops
    assert np.allclose(open_[:5], neutral[:5])  # eyes and nose stay
    assert (smile[5:7, 1] > neutral[5:7, 1] + 3.0).all()  # mouth corners up
    # the open mouth is a cavity: the lip-line centre lies deep behind the neutral lips
    u0, v0 = np.array([0.0]), np.array([lv[5]])
    n_pt = S.surface_points(template, sp, "neutral", "short", u0, v0)
    o_pt = S.surface_points(template, sp, "mouth_open", "short", u0, v0)
    assert o_pt[0, 2] < n_pt[0, 2] - 12.0


def test_ears_protrude_unless_long_hair_covers_them(template):
    sp = S.mean_subject()
    lu, lv = template.landmark_uv.T
    centre_u = np.array([lu[8:12].mean(), lu[12:16].mean()])
    centre_v = np.array([lv[8:12].mean(), lv[12:16].mean()])
    head = S.base_surface(S.subject_rings(sp), centre_u, centre_v)
    ears = S.surface_points(template, sp, "neutral", "short", centre_u, centre_v)
    # displacement outward beyond the head side, for the left (+x) and right (-x) ear
    assert ears[0, 0] > head[0, 0] + 3.0 and ears[1, 0] < head[1, 0] - 3.0
    rim = S.surface_points(template, sp, "neutral", "short", lu[8:], lv[8:])
    base = S.base_surface(S.subject_rings(sp), lu[8:], lv[8:])
    assert (np.abs(rim[:, 0]) > np.abs(base[:, 0]) + 8.0).all()
    hair = S.surface_points(template, sp, "neutral", "long", lu[8:], lv[8:])
    assert (np.abs(hair[:, 0]) > np.abs(rim[:, 0])).all()  # hair lies over the ears


def _digest(folder: Path) -> dict:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_same_seed_identical_files_different_seed_different(tmp_path):
    one = dict(
        TINY,
        n_test_subjects=0,
        train_expressions=("smile",),
        test_expressions=(),
        extra_hairstyles=(),
        extra_long=False,
        vertices=8000,
        texture_size=128,
        image_width=96,
        image_height=120,
    )
    cfg = S.SynthConfig(**one)
    S.generate_dataset(cfg, tmp_path / "a")
    S.generate_dataset(cfg, tmp_path / "b")
    S.generate_dataset(S.SynthConfig(**dict(one, seed=1)), tmp_path / "c")
    a, b, c = (_digest(tmp_path / k) for k in "abc")
    assert len(a) == 10 and a == b
    assert a.keys() == c.keys()
    for name in ("scans/s01_smile_short/mesh.obj", "scans/s01_smile_short/mesh.png"):
        assert a[name] != c[name]
    assert a["scans/s01_smile_short/front.png"] != c["scans/s01_smile_short/front.png"]


def test_argument_validation(template):
    u = np.zeros(3)
    with pytest.raises(ValueError, match="hairstyle"):
        S.surface_points(template, S.mean_subject(), "neutral", "bald", u, u)
    with pytest.raises(ValueError, match="expression"):
        S.surface_points(template, S.mean_subject(), "yawn", "short", u, u)
    with pytest.raises(ValueError, match="u and v"):
        S.base_surface(template.rings, u, np.zeros(2))


def test_config_validation():
    with pytest.raises(ValueError, match="unseen"):
        S.SynthConfig(train_expressions=("neutral", "smile"), test_expressions=("smile",)).check()
    with pytest.raises(ValueError, match="unknown expressions"):
        S.SynthConfig(train_expressions=("neutral", "yawn")).check()
    with pytest.raises(ValueError, match="cm_fraction"):
        S.SynthConfig(cm_fraction=1.5).check()
    with pytest.raises(ValueError, match="unknown config keys"):
        from_mapping(S.SynthConfig, {"subjects": 3})
    with pytest.raises(ValueError, match="defects.crown_hole"):
        from_mapping(S.SynthConfig, {"defects": {"crown_hole": 1.5}})
    with pytest.raises(ValueError, match="unknown config keys"):
        from_mapping(S.SynthConfig, {"defects": {"holes": 0.1}})
    with pytest.raises(ValueError, match="head_tilt_deg"):
        from_mapping(S.SynthConfig, {"head_tilt_deg": [10.0, -10.0]})
    cfg = from_mapping(S.SynthConfig, {"defects": {"chin_hole": 0.0}, "head_tilt_deg": [0, 5]})
    assert cfg.defects.chin_hole == 0.0 and cfg.defects.crown_hole == 0.25
    assert cfg.head_tilt_deg == (0.0, 5.0)
    cfg = from_mapping(S.SynthConfig, {"out": "x", "seed": 3, "train_expressions": ["neutral"]})
    assert cfg.seed == 3 and cfg.train_expressions == ("neutral",)


def test_contact_sheet_of_generated_scans(tiny):
    from i3dmm.synthetic.contact_sheet import OPEN_EDGE_RGB, contact_sheet

    cfg, out, sheet = tiny
    img = contact_sheet(sheet, max_tiles=4, cols=2, tile=(80, 100))
    # two scans per row, each a front and a back view
    assert img.dtype == np.uint8 and img.shape == (2 * 102 + 2, 4 * 82 + 2, 3)
    # every tile shows something besides the white background
    for r in range(2):
        for c in range(4):
            tile = img[2 + r * 102 : 2 + r * 102 + 100, 2 + c * 82 : 2 + c * 82 + 80]
            assert (tile.astype(int).sum(2) < 600).mean() > 0.1
    # open edges (at least the bust bottom of the open scans) are marked
    assert (np.abs(img.astype(int) - OPEN_EDGE_RGB).sum(2) < 30).sum() > 10


def test_contact_sheet_shows_the_other_scans_when_one_is_unreadable(tiny, tmp_path):
    import shutil

    from i3dmm.synthetic.contact_sheet import contact_sheet

    cfg, out, sheet = tiny
    first = sheet.index[0]
    broken = tmp_path / "broken"
    shutil.copytree(Path(sheet.loc[first, "mesh"]).parent, broken)
    for png in broken.glob("*.png"):
        png.write_bytes(b"")  # the texture (and the photo) empty
    sheet = sheet.iloc[:2].copy()
    sheet.loc[first, "mesh"] = str(broken / Path(sheet.loc[first, "mesh"]).name)
    img = contact_sheet(sheet, max_tiles=2, cols=2, tile=(80, 100))
    assert img.shape == (102 + 2, 4 * 82 + 2, 3)
    tiles = [img[2:102, 2 + c * 82 : 2 + c * 82 + 80].astype(int).sum(2) < 600 for c in range(4)]
    shown = sorted(float(t.mean()) for t in tiles)
    assert shown[0] < 0.05 and shown[-1] > 0.1  # a blank (labelled) pair and the other scan


def test_unit_and_landmark_kind_fractions_are_exact():
    cfg = S.SynthConfig(cm_fraction=0.25, face_3d_fraction=0.1, detect_fraction=0.2)
    specs = S.dataset_specs(cfg)
    n = len(specs)
    assert sum(s.units == "cm" for s in specs) == round(0.25 * n)
    assert sum(s.landmark_kind == "face_3d" for s in specs) == round(0.1 * n)
    assert sum(s.landmark_kind == "detect" for s in specs) == round(0.2 * n)
    assert specs == S.dataset_specs(cfg)  # deterministic


def test_bust_proportions_fall_in_the_documented_adult_ranges(template):
    from i3dmm.synthetic.shape import BUST_RANGES

    lu, lv = template.landmark_uv.T
    front, side, back = 0.0, np.pi / 2, np.pi
    seen = {k: [] for k in ("chin_notch", "c7_drop", "shoulder_drop")}
    for k in range(40):
        sp = S.sample_subject(np.random.default_rng([5, 0, k]))
        lm = S.surface_points(template, sp, "neutral", "short", lu, lv)
        u = np.array([front, back, side, side])
        v = np.array([S.NECK_V[1], S.NECK_V[1], S.NECK_V[1], S.N_RINGS - 2.0])
        notch, c7, neck_side, acromion = S.surface_points(template, sp, "neutral", "short", u, v)
        menton = lm[7, 1]
        seen["chin_notch"].append(menton - notch[1])
        seen["c7_drop"].append(menton - c7[1])
        seen["shoulder_drop"].append(neck_side[1] - acromion[1])
        assert 150.0 < acromion[0] < 240.0  # half the shoulder width
    for name, values in seen.items():
        lo, hi = BUST_RANGES[name]
        values = np.array(values)
        # within the range (3 mm of collar and chin shape), and spread over most of it
        assert lo - 3.0 <= values.min() and values.max() <= hi + 3.0, (name, values)
        assert np.ptp(values) > 0.6 * (hi - lo), name
    # shoulders close under the chin for some subjects: trapezius <= 80 mm below the menton
    assert min(seen["chin_notch"]) < 70.0


def test_head_tilt_turns_the_bust_not_the_head(template):
    sp = S.sample_subject(np.random.default_rng([0, 0, 2]))
    u, v, _ = S.ring_params(template, 6000, None)
    lu, lv = template.landmark_uv.T
    straight = S.surface_points(template, sp, "neutral", "short", u, v)
    for tilt in (-12.0, 8.0, 20.0):
        X = S.surface_points(template, sp, "neutral", "short", u, v, tilt_deg=tilt)
        lm = S.surface_points(template, sp, "neutral", "short", lu, lv, tilt_deg=tilt)
        head = v <= S.NECK_V[0]
        assert np.allclose(X[head], straight[head])
        assert np.allclose(lm, S.surface_points(template, sp, "neutral", "short", lu, lv))
        # the bottom ring (horizontal untilted) rises towards the front by the tilt angle
        ring = v >= v.max() - 1e-9
        slope = np.polyfit(X[ring, 2], X[ring, 1], 1)[0]
        assert abs(np.degrees(np.arctan(slope)) - tilt) < 1.0, tilt


def _loop_places(loops, template_points, v, tpl_lm) -> dict[str, int]:
    """Count boundary loops by where they are on the template (>3 vertices: no stray
    triangles)."""
    ears = [tpl_lm[8:12].mean(0), tpl_lm[12:16].mean(0)]
    out = dict.fromkeys(("crown", "nostril", "ear", "chin", "neck", "bottom"), 0)
    for loop in loops:
        if len(loop) <= 3:
            continue
        t = np.nanmean(template_points[loop], axis=0)
        vm = np.nanmean(v[loop])
        if np.nanmin(v[loop]) < 0.6:
            out["crown"] += 1
        elif vm > S.N_RINGS - 1.5:
            out["bottom"] += 1
        elif np.linalg.norm(t - tpl_lm[4]) < 20.0:
            out["nostril"] += 1
        elif min(np.linalg.norm(t - e) for e in ears) < 25.0:
            out["ear"] += 1
        elif vm < S.NECK_V[0] + 0.7:
            out["chin"] += 1
        else:
            out["neck"] += 1
    return out


@pytest.fixture(scope="module")
def defective(tmp_path_factory):
    """Six scans, every defect class in half of them (exactly three scans each)."""
    from i3dmm.synthetic.defects import DEFECT_CLASSES, DefectRates

    out = tmp_path_factory.mktemp("defects")
    rates = DefectRates(**dict.fromkeys(DEFECT_CLASSES, 0.5))
    cfg = S.SynthConfig(
        **dict(TINY, n_train_subjects=2, extra_hairstyles=(), vertices=16000),
        defects=rates,
    )
    sheet = S.generate_dataset(cfg, out)
    assert len(sheet) == 6
    return cfg, out, sheet


def test_defects_occur_at_the_configured_rates(defective):
    from bench.mesh_census import census
    from i3dmm.synthetic.defects import DEFECT_CLASSES

    cfg, out, sheet = defective
    tpl_lm = np.array(read_json(out / "truth" / "template.json")["landmarks"], dtype=float)
    found = {k: set() for k in DEFECT_CLASSES}
    told_all = {}
    for scan, row in sheet.iterrows():
        mesh = load_mesh(row["mesh"], scan)
        truth = read_json(out / "truth" / f"{scan}.json")
        arrays = read_npz(out / "truth" / f"{scan}.npz")
        told = told_all[scan] = truth["params"]["defects"]
        c = census(mesh.vertices, mesh.faces)
        places = _loop_places(
            c["loops"], arrays["template_points"], arrays["param_uv"][:, 1], tpl_lm
        )
        measured = {
            "duplicate_faces": c["duplicate_faces"],
            "degenerate_faces": c["degenerate_faces"],
            "nonmanifold_edges": c["nonmanifold_edges"],
            "nonmanifold_vertices": c["nonmanifold_vertices"],
            "flipped_patches": c["misoriented_edges"] > 0,
            "nostril_holes": places["nostril"],
            "ear_holes": places["ear"],
            "chin_hole": places["chin"],
            "crown_hole": places["crown"],
            "neck_openings": places["neck"],
            "closed_bottom": places["bottom"] == 0,
        }
        for name, value in measured.items():
            if value:
                found[name].add(scan)
        for name in ("duplicate_faces", "degenerate_faces", "nonmanifold_edges", "chin_hole"):
            assert measured[name] == told.get(name, 0), (scan, name, measured[name], told)
        assert measured["nonmanifold_vertices"] == told.get("nonmanifold_vertices", 0), scan
        assert places["neck"] == told.get("neck_openings", 0), (scan, places, told)
        assert 0 < places["nostril"] <= 2 if "nostril_holes" in told else not places["nostril"]
        assert places["bottom"] == (0 if "closed_bottom" in told else 1)
    for name in DEFECT_CLASSES:
        listed = {
            s
            for s in sheet.index
            if name in read_json(out / "truth" / f"{s}.json")["params"]["defects"]
        }
        assert found[name] == listed, name
        assert len(listed) == round(getattr(cfg.defects, name) * len(sheet)), name


def test_defects_leave_the_truth_consistent(defective):
    """Landmarks and head tilt do not depend on defects; every vertex's template point lies
    within a few mm of where its (u, v) puts it on the template."""
    import dataclasses

    from i3dmm.synthetic.defects import DEFECT_CLASSES, DefectRates

    cfg, _, _ = defective
    cfg = dataclasses.replace(cfg, texture_size=64, image_width=64, image_height=80)
    clean = dataclasses.replace(cfg, defects=DefectRates(**dict.fromkeys(DEFECT_CLASSES, 0.0)))
    tpl = S.build_template()
    spec = next(s for s in S.dataset_specs(cfg) if len(s.defects) >= 5)
    texels = (np.zeros((1, 3)), np.zeros(1))
    a = S.make_scan(cfg, tpl, spec, 0, texels)
    b = S.make_scan(clean, tpl, dataclasses.replace(spec, defects=()), 0, texels)
    lm_a, lm_b = (np.array(r["truth"]["landmarks_canonical"], float) for r in (a, b))
    assert np.allclose(lm_a, lm_b, equal_nan=True)
    assert a["truth"]["params"]["head_tilt_deg"] == b["truth"]["params"]["head_tilt_deg"]
    tp, uv = a["truth_arrays"]["template_points"], a["truth_arrays"]["param_uv"]
    ok = np.isfinite(tp).all(axis=1)
    assert ok.sum() > 0.9 * len(tp)
    on_tpl = S.surface_points(tpl, S.mean_subject(), "neutral", "short", uv[ok, 0], uv[ok, 1])
    assert np.linalg.norm(on_tpl - tp[ok], axis=1).max() < 8.0


def test_extra_hair_marks_the_long_hair_whose_truth_is_the_skin_under_it(template):
    """``extra_hair`` is 0 but on long hair beyond the template's short hair; there the raw
    surface lies well off the subject's own short-hair surface at the vertex's (u, v) (its
    template truth), elsewhere on it."""
    cfg = S.SynthConfig(vertices=22000, texture_size=64, image_width=64, image_height=80)
    texels = (np.zeros((1, 3)), np.zeros(1))
    specs = {s.hairstyle: s for s in S.dataset_specs(cfg) if s.expression == "neutral"}
    flat = (np.zeros((1, 3)), np.zeros(1))  # no hair clumps
    for hairstyle in ("short", "cap1", "long"):
        spec = specs[hairstyle]
        scan = S.make_scan(cfg, template, spec, 0, texels)
        extra, uv = scan["truth_arrays"]["extra_hair"], scan["truth_arrays"]["param_uv"]
        verts = np.asarray(scan["mesh"].vertices, float)
        assert extra.shape == (len(verts),) and extra.dtype == np.float32
        assert 0.0 <= extra.min() and extra.max() <= 1.0
        if hairstyle != "long":
            assert not extra.any(), hairstyle
            continue
        pose = np.asarray(scan["truth"]["pose"], float)
        canonical = (verts - pose[:3, 3]) @ pose[:3, :3]
        ok = np.isfinite(uv).all(axis=1)
        tilt = scan["truth"]["params"]["head_tilt_deg"]
        own = S.surface_points(
            template, spec.subject_params, spec.expression, "short", uv[ok, 0], uv[ok, 1],
            None, flat, tilt,
        )  # fmt: skip
        off = np.linalg.norm(canonical[ok] - own, axis=1)
        hair, bare = extra[ok] > 0.5, extra[ok] == 0
        assert 0.03 < hair.mean() < 0.3
        assert np.median(off[hair]) > 10.0 and np.percentile(off[hair], 5) > 3.0
        assert np.median(off[bare]) < 1.0

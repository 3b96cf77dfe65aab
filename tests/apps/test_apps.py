"""Applications: correspondences, their evaluation, annotation transfer, editing, sampling."""

import dataclasses

import numpy as np
import pytest
import torch
import trimesh

from i3dmm.apps.annotation import landmark_errors
from i3dmm.apps.common import AppsConfig
from i3dmm.apps.completion import completion_start, face_only, hairstyle_regularizer
from i3dmm.apps.correspondence import correspondence_evaluation
from i3dmm.apps.editing import edit_fit
from i3dmm.apps.latent import (
    Edit,
    LatentSpace,
    apply_edit,
    latent_pca,
    parse_edit,
    pc_coefficients,
    sample_codes,
    set_component,
)
from i3dmm.config import from_mapping
from i3dmm.inference import correspond as cr
from i3dmm.inference.extract import ExtractConfig, extract_model_mesh
from tests.support import ROOT
from tests.support.tiny_models import tiny_model, write_tiny_checkpoint

pytestmark = pytest.mark.usefixtures("one_thread")


def tiny_space(seed=0) -> LatentSpace:
    rng = np.random.default_rng(seed)
    tables = {
        "geo_id": rng.normal(size=(6, 4)),
        "geo_ex": rng.normal(size=(3, 3)),
        "geo_h": rng.normal(size=(4, 2)),
        "col_id": rng.normal(size=(6, 4)),
        "col_h": rng.normal(size=(3, 2)),
    }
    return LatentSpace(tables=tables, expressions=("neutral", "smile", "open"))


def sphere_points(n=500, seed=0):
    x = np.random.default_rng(seed).normal(size=(n, 3))
    return 0.5 * x / np.linalg.norm(x, axis=1, keepdims=True)


# --- correspondences ---------------------------------------------------------------------------


def test_to_reference_is_x_plus_delta():
    model = tiny_model()
    zg = torch.randn(model.geo_dim)
    x = sphere_points(50)
    ref = cr.to_reference(model, zg, x, batch=7)
    delta = model.deform(torch.as_tensor(x, dtype=torch.float32), zg).detach().double().numpy()
    assert np.allclose(ref, x + delta, atol=1e-6)


def test_identity_transfer_has_zero_error_with_a_model():
    model = tiny_model()
    zg = torch.randn(model.geo_dim) * 0.1
    verts = sphere_points(400)
    raw = trimesh.creation.icosphere(subdivisions=2, radius=0.5)  # coarser than the fit
    template = raw.vertices * 200.0 + 3.0  # any injective truth, mm
    template[:3] = np.nan  # vertices without truth (debris) are left out
    tmpl, dist = cr.template_of(verts, raw.vertices, raw.faces, template)
    assert np.isfinite(tmpl).all() and dist.max() < 0.1
    frame = cr.FitFrame(verts, cr.to_reference(model, zg, verts), tmpl, np.ones(400, bool), 100.0)
    e = cr.correspondence_errors(frame, frame)
    assert len(e) == 400 and np.max(e) < 1e-9


def test_correspondence_error_of_known_mismatch():
    # B is A moved rigidly, with the same reference and truth: no error; a wrong reference
    # (permuted against the truth) gives a known error.
    a = sphere_points(300)
    rot = trimesh.transformations.rotation_matrix(0.3, [0, 1, 0])[:3, :3]
    b = a @ rot.T + 0.1
    template = a * 100.0
    fa = cr.FitFrame(a, a.copy(), template, np.ones(300, bool), 2.0)
    fb = cr.FitFrame(b, a.copy(), template.copy(), np.ones(300, bool), 2.0)
    assert np.max(cr.correspondence_errors(fa, fb)) < 1e-9
    # now the reference of B is permuted: point i of A maps to point perm[i] of B
    perm = np.roll(np.arange(300), 1)
    fb2 = cr.FitFrame(b[perm], a[perm], template[perm], np.ones(300, bool), 2.0)
    assert np.max(cr.correspondence_errors(fa, fb2)) < 1e-9  # consistent relabelling: 0
    fb3 = cr.FitFrame(b, a[perm], template.copy(), np.ones(300, bool), 2.0)
    e = cr.correspondence_errors(fa, fb3)
    expected = np.linalg.norm(b[np.argsort(perm)] - b, axis=1) * 2.0
    assert np.allclose(np.sort(e), np.sort(expected))


def test_template_gap_excludes_points_without_counterpart():
    a = sphere_points(100)
    fa = cr.FitFrame(a, a, a * 100, np.ones(100, bool), 1.0)
    fb = cr.FitFrame(a[:50], a[:50], a[:50] * 100 + 0.0, np.ones(50, bool), 1.0)
    e = cr.correspondence_errors(fa, fb, max_template_gap_mm=1e-6)
    assert len(e) == 50


def test_evaluation_table_diagonal_is_zero():
    a = sphere_points(200)
    frames = {
        "s0": cr.FitFrame(a, a, a * 100, np.ones(200, bool), 1.0),
        "s1": cr.FitFrame(a * 1.1, a + 0.001, a * 100, np.ones(200, bool), 1.1),
    }
    table, pooled = correspondence_evaluation(frames, AppsConfig())
    assert len(table) == 4
    diag = table[table.source == table.target]
    assert np.allclose(diag["mean_mm"], 0.0)
    assert len(pooled) == 400


def test_label_transfer_and_landmark_snap():
    ref = sphere_points(300)
    labels = (ref[:, 0] > 0).astype(int)
    assert np.array_equal(cr.transfer_values(labels, ref, ref), labels)
    lm = np.vstack([ref[:3], np.full((1, 3), np.nan)])
    moved = ref + np.array([0.0, 0.0, 1.0])
    out = cr.transfer_landmarks(lm, ref, moved)
    assert np.allclose(out[:3], moved[:3]) and np.isnan(out[3]).all()
    assert np.allclose(cr.snap_to_scan(out, moved), out, equal_nan=True)


def test_reference_match_breaks_a_fold_by_position():
    """Two parts of a target, 0.5 apart, folded onto one reference region: the nearest in
    reference space is the wrong part; within the tie, the part at the query's position wins."""
    rng = np.random.default_rng(0)
    ref_q = rng.uniform(-0.1, 0.1, (40, 3))
    x_q = ref_q + np.array([0.5, 0.0, 0.0])  # the query part, where it is in the model frame
    near = ref_q + rng.normal(0, 1e-3, ref_q.shape)  # the right counterpart: 1e-3 off in ref
    wrong = ref_q + rng.normal(0, 1e-4, ref_q.shape)  # a folded part: nearer in reference space
    target_ref = np.vstack([near, wrong])
    target_x = np.vstack([x_q + 0.01, ref_q - np.array([0.5, 0.0, 0.0])])
    plain = cr.reference_match(ref_q, target_ref)
    assert (plain >= 40).mean() > 0.9  # the fold wins without the tie
    tied = cr.reference_match(ref_q, target_ref, x_q, target_x, tie=0.01)
    assert np.array_equal(tied, np.arange(40))
    lm = cr.transfer_landmarks(ref_q[:3], target_ref, target_x, x_q[:3], tie=0.01)
    assert np.allclose(lm, target_x[:3])
    with pytest.raises(ValueError, match="own positions"):
        cr.reference_match(ref_q, target_ref, tie=0.01)


def test_annotate_segments_regions():
    lm = np.array(
        [
            [-0.3, 0.2, 0.8],
            [-0.1, 0.2, 0.85],
            [0.1, 0.2, 0.85],
            [0.3, 0.2, 0.8],
            [0.0, 0.0, 1.0],
            [-0.15, -0.25, 0.85],
            [0.15, -0.25, 0.85],
            [0.0, -0.45, 0.8],
        ]
        + [[0.7, 0.1, 0.0]] * 4
        + [[np.nan] * 3] * 4
    )
    pts = np.array([[0, 0, 0.95], [0.7, 0.1, 0.02], [-0.7, 0.1, 0.0], [0, 0.9, 0], [0, -0.9, 0]])
    names = [cr.SEGMENTS[k] for k in cr.annotate_segments(pts, lm)]
    assert names == ["face", "left_ear", "back", "scalp", "neck"]
    assert cr.label_colors(np.array([0, 5])).shape == (2, 3)


def test_landmark_errors_known_transform():
    m = np.diag([2.0, 2.0, 2.0, 1.0])
    m[:3, 3] = [1.0, 0.0, 0.0]
    true_raw = np.arange(48, dtype=float).reshape(16, 3)
    truth = {"landmarks_3d": [r.tolist() for r in true_raw[:15]] + [None]}
    pred = true_raw @ m[:3, :3].T + m[:3, 3]
    pred[0, 1] += 0.5
    df = landmark_errors("s", pred, truth, {"matrix": m.tolist(), "mm_per_unit": 10.0})
    assert len(df) == 15
    assert np.isclose(df.error_mm.iloc[0], 5.0) and np.allclose(df.error_mm.iloc[1:], 0.0)


# --- editing and sampling -----------------------------------------------------------------------


def test_pca_recovers_known_directions():
    rng = np.random.default_rng(0)
    basis = np.linalg.qr(rng.normal(size=(5, 5)))[0][:, :2].T  # 2 orthonormal rows
    coef = np.array([[3.0, 1.0], [3.0, -1.0], [-3.0, 1.0], [-3.0, -1.0]])  # uncorrelated
    codes = coef @ basis + 0.5
    pca = latent_pca(codes)
    assert len(pca.components) == 3
    assert np.allclose(np.abs(pca.components[:2] @ basis.T), np.eye(2), atol=1e-8)
    assert np.allclose(pca.std[:2], [np.sqrt(12.0), np.sqrt(4.0 / 3.0)])
    assert np.allclose(pca.singular[:2], [6.0, 2.0])
    assert np.allclose(pca.std[2:], 0, atol=1e-9)


def test_set_component_back_is_identity_and_edit_reproduces_mesh():
    space = tiny_space()
    model = tiny_model()
    zg = np.random.default_rng(1).normal(size=9).astype(np.float32) * 0.3
    zc = np.random.default_rng(2).normal(size=6).astype(np.float32) * 0.3
    pca = space.pca("geo_id")
    z_id = zg[:4].astype(np.float64)
    c = pc_coefficients(z_id, pca)
    assert np.array_equal(set_component(z_id, pca, 1, c[1]), z_id)
    # move PC 0 by +2 sd, then set it back to its original value
    zg2, zc2 = apply_edit(zg, zc, Edit("geo_id", component=0, sigmas=2.0), space)
    assert not np.allclose(zg2, zg)
    parts = space.split(zg2, zc2)
    parts["geo_id"] = set_component(parts["geo_id"], pca, 0, c[0])
    zg3, zc3 = space.join(parts)
    assert np.allclose(zg3, zg, atol=1e-6) and np.array_equal(zc3, zc)
    cfg = ExtractConfig(resolution=32, coarse_resolution=32)
    m0, _ = extract_model_mesh(model, torch.as_tensor(zg), torch.as_tensor(zc), cfg)
    m3, _ = extract_model_mesh(model, torch.as_tensor(zg3), torch.as_tensor(zc3), cfg)
    assert len(m0.vertices) > 0
    assert m0.vertices.shape == m3.vertices.shape
    assert np.allclose(m0.vertices, m3.vertices, atol=1e-4)


def test_semantic_edits_replace_only_their_part():
    space = tiny_space()
    zg = np.zeros(9, np.float32)
    zc = np.zeros(6, np.float32)
    g, c = edit_fit(space, zg, zc, ["expression:smile"])
    assert np.allclose(g[4:7], space.tables["geo_ex"][1]) and np.all(g[:4].numpy() == 0)
    g, c = edit_fit(space, zg, zc, ["hairstyle:cap2"])
    assert np.allclose(g[7:], space.tables["geo_h"][3]) and np.allclose(
        c[4:], space.tables["col_h"][2]
    )
    g, c = edit_fit(space, zg, zc, ["cap:cap1"])
    assert np.all(g.numpy() == 0) and np.allclose(c[4:], space.tables["col_h"][1])


def test_parse_edit():
    assert parse_edit("geo_id:1:-2.5") == Edit("geo_id", component=1, sigmas=-2.5)
    assert parse_edit("hairstyle:long").name == "long"
    for bad in ("nose:1", "geo_id:1", "hairstyle:mohawk", "cap:", "col_id:x:1"):
        with pytest.raises(ValueError):
            parse_edit(bad)


def test_sampling_is_deterministic_per_seed():
    space = tiny_space()
    a = sample_codes(space, 5, seed=3)
    b = sample_codes(space, 5, seed=3)
    c = sample_codes(space, 5, seed=4)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x["z_geo"], y["z_geo"]) and np.array_equal(x["z_col"], y["z_col"])
    assert not np.allclose(a[0]["z_geo"], c[0]["z_geo"])
    for s in a:
        hair = s["hairstyle"]
        assert np.allclose(s["z_geo"][7:], space.row("geo_h", hair))
        assert s["z_geo"].shape == (9,) and s["z_col"].shape == (6,)


def test_sampling_with_zero_std_gives_the_mean():
    from i3dmm.apps.latent import SampleRecipe

    space = tiny_space()
    s = sample_codes(space, 1, seed=0, recipe=SampleRecipe(0.0, 0.0, 0.0))[0]
    assert np.allclose(s["z_geo"][:4], space.tables["geo_id"].mean(0))
    assert np.allclose(s["z_col"][:4], space.tables["col_id"].mean(0))


# --- completion ----------------------------------------------------------------------------------


def test_face_only_and_hairstyle_regulariser():
    pts = np.array([[0, 0, 1.0], [0, 0, 0.8], [0, 0, -1.0]])
    lm = np.full((16, 3), np.nan)
    lm[4] = [0, 0, 1.0]
    s = face_only(
        {"points": pts, "sdf": np.zeros(3), "rgb": np.zeros((3, 3)), "landmarks": lm}, 0.5
    )
    assert len(s["points"]) == 2
    space = tiny_space()
    zg, zc = completion_start(space, np.zeros(9), np.zeros(6), "long")
    reg = hairstyle_regularizer(space, "long", 2.0)
    assert float(reg(zg, zc)) == 0.0
    zg2 = zg.clone()
    zg2[8] += 1.0
    assert np.isclose(float(reg(zg2, zc)), 2.0)


def test_apps_config_from_mapping():
    cfg = from_mapping(AppsConfig, {"edits": ["cap:cap2"], "trace": {"gamma": 0.5}})
    assert cfg.trace.gamma == 0.5 and cfg.edits == ("cap:cap2",)
    with pytest.raises(ValueError):
        from_mapping(AppsConfig, {"edits": ["nose:1"]})
    with pytest.raises(ValueError):
        from_mapping(AppsConfig, {"unknown": 1})


# --- whole steps on files (a tiny model whose reference shape is a sphere) ---------------------


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return write_tiny_checkpoint(tmp_path_factory.mktemp("model") / "model.pt")


SMALL = dict(
    image_size=16,
    mesh_resolution=32,
    mesh_coarse_resolution=16,
    grid_components=1,
    grid_sigmas=[-1.0, 1.0],
    n_samples=2,
    trace={"max_steps": 24, "epsilon": 2e-3},
)


def test_sampling_and_edit_steps_write_their_files(checkpoint, tmp_path, monkeypatch):
    from i3dmm import io
    from i3dmm.apps.editing import run_edit, run_edits
    from i3dmm.apps.samples import run_sampling
    from i3dmm.inference.extract import ExtractConfig

    cfg = from_mapping(AppsConfig, SMALL)
    ext = ExtractConfig(resolution=16, coarse_resolution=16)
    meshes = [str(tmp_path / f"m{k}.ply") for k in range(2)]
    heads = run_sampling(
        model_path=checkpoint,
        n=2,
        seed=5,
        out_meshes=meshes,
        out_png=tmp_path / "s.png",
        out_codes=tmp_path / "c.npz",
        cfg=cfg,
        extract_cfg=ext,
    )
    again = run_sampling(
        model_path=checkpoint,
        n=2,
        seed=5,
        out_meshes=[],
        out_png=tmp_path / "s2.png",
        out_codes=tmp_path / "c2.npz",
        cfg=cfg,
        extract_cfg=ext,
    )
    assert np.array_equal(
        io.read_npz(tmp_path / "c.npz")["z_geo"], io.read_npz(tmp_path / "c2.npz")["z_geo"]
    )
    assert [h["hairstyle"] for h in heads] == [h["hairstyle"] for h in again]
    assert len(io.load_mesh(meshes[0]).vertices) > 0
    assert io.read_image(tmp_path / "s.png").shape[0] > 16
    io.save_torch(tmp_path / "fit.pt", {"z_geo": heads[0]["z_geo"], "z_col": heads[0]["z_col"]})
    outs = [str(tmp_path / "e0.ply"), str(tmp_path / "e1.ply")]
    specs = ["geo_id:0:1", "expression:smile"]
    run_edits(
        model_path=checkpoint,
        latents_path=tmp_path / "fit.pt",
        specs=specs,
        out_meshes=outs,
        out_png=tmp_path / "e.png",
        cfg=cfg,
        extract_cfg=ext,
    )
    assert all(len(io.load_mesh(p).vertices) > 0 for p in outs)
    run_edit(
        model_path=checkpoint,
        latents_path=tmp_path / "fit.pt",
        specs=specs,
        out_mesh=tmp_path / "one.ply",
        cfg=cfg,
        extract_cfg=ext,
        out_png=tmp_path / "o.png",
    )
    assert io.read_image(tmp_path / "o.png").shape[:2] == (16 * 2 + 6, 16 * 2 + 6)
    # a colour edit with the fit's mesh: the same mesh as an extraction, none made
    import i3dmm.inference.extract as extract

    def colour_edit(name: str, **kw):
        out = tmp_path / f"c_{name}.ply"
        run_edits(model_path=checkpoint, latents_path=tmp_path / "fit.pt", specs=["col_id:0:2"],
                  out_meshes=[str(out)], out_png=tmp_path / f"c_{name}.png", cfg=cfg,
                  extract_cfg=ext, **kw)  # fmt: skip
        return io.load_mesh(out)

    a = colour_edit("extracted")
    calls = []
    real = extract.extract_model_mesh
    monkeypatch.setattr(
        extract, "extract_model_mesh", lambda *args, **kw: calls.append(1) or real(*args, **kw)
    )
    b = colour_edit("recoloured", mesh_path=meshes[0])
    assert not calls
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert np.array_equal(a.visual.vertex_colors, b.visual.vertex_colors)


def test_texture_transfer_and_components_steps(checkpoint, tmp_path):
    from i3dmm import io
    from i3dmm.apps.editing import run_components
    from i3dmm.apps.texture import run_texture_transfer
    from i3dmm.inference.extract import ExtractConfig, extract_model_mesh
    from i3dmm.model.checkpoint import load_checkpoint

    cfg = from_mapping(AppsConfig, SMALL)
    ckpt = load_checkpoint(checkpoint)
    fits = {}
    for name, scans in (("a", ["s0"]), ("b", ["s1"])):
        zg, zc = ckpt.codes(scans)
        mesh, _ = extract_model_mesh(ckpt.model, zg[0], zc[0], ExtractConfig(16, 16))
        io.write_mesh(tmp_path / f"{name}.ply", mesh)
        io.save_torch(tmp_path / f"{name}.pt", {"z_geo": zg[0], "z_col": zc[0]})
        fits[name] = {"latents": tmp_path / f"{name}.pt", "mesh": tmp_path / f"{name}.ply"}
    run_texture_transfer(
        model_path=checkpoint,
        fit_a=fits["a"],
        fit_b=fits["b"],
        out_png=tmp_path / "t.png",
        out_mesh=tmp_path / "t.ply",
        cfg=cfg,
    )
    out = io.load_mesh(tmp_path / "t.ply")
    assert len(out.vertices) == len(io.load_mesh(fits["b"]["mesh"]).vertices)
    assert io.read_image(tmp_path / "t.png").shape[1] == 4 * 16 + 5 * 2
    run_components(
        model_path=checkpoint,
        latents_path=fits["a"]["latents"],
        out_png=tmp_path / "g.png",
        cfg=cfg,
    )
    assert io.read_image(tmp_path / "g.png").shape[0] > 3 * 16


def test_completion_keeps_the_chosen_hairstyle(checkpoint, tmp_path):
    from i3dmm import io
    from i3dmm.apps.completion import run_completion, run_completion_figure
    from i3dmm.inference.extract import ExtractConfig
    from i3dmm.inference.fit import FitConfig
    from i3dmm.model.checkpoint import load_checkpoint

    pts = sphere_points(3000, seed=4) * np.random.default_rng(5).uniform(0.8, 1.2, (3000, 1))
    lm = np.full((16, 3), np.nan)
    lm[:8] = [0.0, 0.0, 0.5]
    samples = {
        "points": pts.astype(np.float32),
        "sdf": (np.linalg.norm(pts, axis=1) - 0.5).astype(np.float32),
        "rgb": np.full((3000, 3), 0.5, np.float32),
        "landmarks": lm.astype(np.float32),
    }
    io.write_npz(tmp_path / "samples.npz", **samples)
    fit_cfg = FitConfig(iterations=30, samples_per_step=512, eval_samples=512, autocast=False)
    ext = ExtractConfig(resolution=16, coarse_resolution=16)
    space_rows = load_checkpoint(checkpoint).latents.geo_h.weight.detach().numpy()
    gaps = {}
    for weight in (0.0, 100.0):
        cfg = from_mapping(AppsConfig, dict(SMALL, completion_weight=weight))
        out = tmp_path / f"long_{weight}.pt"
        run_completion(
            model_path=checkpoint,
            samples_path=tmp_path / "samples.npz",
            hairstyle="long",
            out_mesh=tmp_path / "c.ply",
            out_latents=out,
            cfg=cfg,
            fit_cfg=fit_cfg,
            extract_cfg=ext,
        )
        z_geo = io.load_torch(out)["z_geo"].numpy()
        gaps[weight] = np.linalg.norm(z_geo[-2:] - space_rows[1])
    assert gaps[100.0] < gaps[0.0] and gaps[100.0] < 1e-2
    head = trimesh.creation.icosphere(2, 0.5)
    io.write_mesh(tmp_path / "head.ply", head)
    io.write_json(tmp_path / "lm.json", {"landmarks": lm})
    run_completion_figure(
        model_path=checkpoint,
        head_path=tmp_path / "head.ply",
        landmarks_path=tmp_path / "lm.json",
        latents={"long": tmp_path / "long_100.0.pt"},
        out_png=tmp_path / "f.png",
        cfg=from_mapping(AppsConfig, SMALL),
    )
    assert io.read_image(tmp_path / "f.png").shape[1] == 2 * 16 + 3 * 2


def _sphere_scans(checkpoint, tmp_path, hair_t0=None):
    """Two raw spheres (t0, t1) posed differently, one fit (training scan s0's codes) for both,
    their truth; ``hair_t0`` (V,) is t0's ``extra_hair``, and where it exceeds 0.5 t0's
    template truth is mirrored (z -> -z: another point of the sphere, as the skin under hair
    is another point than the hair). -> (scans, truths, annotation outputs)."""
    from i3dmm import io
    from i3dmm.inference.extract import ExtractConfig, extract_model_mesh
    from i3dmm.model.checkpoint import load_checkpoint

    ckpt = load_checkpoint(checkpoint)
    zg, zc = ckpt.codes(["s0"])
    fit, _ = extract_model_mesh(ckpt.model, zg[0], zc[0], ExtractConfig(32, 32))
    io.write_mesh(tmp_path / "fit.ply", fit)
    io.save_torch(tmp_path / "fit.pt", {"z_geo": zg[0], "z_col": zc[0]})
    sphere = trimesh.creation.icosphere(4, 0.5)
    # landmarks on the sphere: 8 face points around +z, both ears at +-x
    face = np.array(
        [
            [-0.3, 0.15],
            [-0.1, 0.15],
            [0.1, 0.15],
            [0.3, 0.15],
            [0, 0],
            [-0.15, -0.2],
            [0.15, -0.2],
            [0, -0.35],
        ]
    )
    lm = np.concatenate([face, np.sqrt(0.25 - (face**2).sum(1, keepdims=True))], axis=1)
    ears = np.array([[0.5, 0.0, 0.0]] * 4 + [[-0.5, 0.0, 0.0]] * 4)
    lm = np.vstack([lm, ears])
    scans, truths, outs = {}, {}, {}
    for k, name in enumerate(["t0", "t1"]):
        pose = trimesh.transformations.rotation_matrix(0.4 * k + 0.1, [0, 1, 0])
        pose[:3, :3] *= 50.0 + 10 * k  # model -> raw (raw units)
        pose[:3, 3] = [10.0, -5.0, 3.0 * k]
        raw = sphere.copy()
        raw.apply_transform(pose)
        io.write_mesh(tmp_path / f"{name}_raw.ply", raw)
        matrix = np.linalg.inv(pose)
        io.write_json(tmp_path / f"{name}_tf.json", {"matrix": matrix, "mm_per_unit": 100.0})
        io.write_json(tmp_path / f"{name}_lm.json", {"landmarks": lm})
        arrays = {"template_points": sphere.vertices * 100.0}
        if name == "t0" and hair_t0 is not None:
            arrays["extra_hair"] = np.asarray(hair_t0, np.float32)
            arrays["template_points"][hair_t0 > 0.5, 2] *= -1.0
        io.write_npz(tmp_path / f"{name}.npz", **arrays)
        true_raw = lm @ pose[:3, :3].T + pose[:3, 3]
        io.write_json(tmp_path / f"{name}_truth.json", {"landmarks_3d": true_raw})
        scans[name] = {
            "latents": tmp_path / "fit.pt",
            "mesh": tmp_path / "fit.ply",
            "transform": tmp_path / f"{name}_tf.json",
            "landmarks": tmp_path / f"{name}_lm.json",
            "raw": tmp_path / f"{name}_raw.ply",
            "truth": tmp_path / f"{name}.npz",
        }
        truths[name] = tmp_path / f"{name}_truth.json"
        outs[name] = tmp_path / f"{name}_labels.ply"
    return scans, truths, outs


def test_correspondence_and_annotation_steps_on_files(checkpoint, tmp_path):
    from i3dmm import io
    from i3dmm.apps.annotation import run_annotation
    from i3dmm.apps.correspondence import run_correspondence

    scans, truths, outs = _sphere_scans(checkpoint, tmp_path)
    cfg = from_mapping(AppsConfig, dict(SMALL, region="head", max_points=500))
    summary = run_correspondence(
        model_path=checkpoint,
        scans=scans,
        out_table=tmp_path / "c.csv",
        out_png=tmp_path / "c.png",
        out_json=tmp_path / "c.json",
        cfg=cfg,
    )
    assert summary["identity_mean_mm"] < 1e-6
    assert summary["cross"]["n"] == 1000 and summary["cross"]["median"] < 1e-6
    assert summary["no_deformation"]["n"] == 1000
    raw = summary["raw_vertices"]  # the same raw sphere in both: exact matches
    assert raw["i3dmm"]["n"] == 1000 and raw["i3dmm"]["median"] < 1e-3
    assert raw["no_deformation"]["median"] < 1e-3 and raw["i3dmm"]["p90"] < 1e-3
    assert set(io.read_table(tmp_path / "c.csv")["points"]) == {"fit_vertices", "raw_vertices"}
    table = run_annotation(
        model_path=checkpoint,
        source="t0",
        scans=scans,
        truths=truths,
        out_meshes=outs,
        out_png=tmp_path / "a.png",
        out_table=tmp_path / "a.csv",
        cfg=cfg,
    )
    # the fit is a sphere of radius ~0.5: snapping to the raw scan costs < ~ a vertex spacing
    assert len(table) == 64 and table.error_mm.max() < 5.0
    assert (table.groupby("method").size() == 32).all()
    labelled = io.load_mesh(outs["t1"])
    assert len(labelled.vertices) == len(io.load_mesh(scans["t1"]["raw"]).vertices)
    assert io.read_image(tmp_path / "a.png").shape[1] == 3 * 32 + 4 * 2


def test_correspondence_leaves_out_hair_the_template_lacks(checkpoint, tmp_path):
    """Source points on extra hair (truth ``extra_hair``) carry the truth of the skin under the
    hair: with that truth elsewhere, they would dominate the errors; they are left out."""
    from i3dmm.apps.correspondence import run_correspondence

    z = trimesh.creation.icosphere(4, 0.5).vertices[:, 2]
    hair = (z > 0.3).astype(np.float32)  # a cap of the sphere, a fifth of its area
    cfg = from_mapping(AppsConfig, dict(SMALL, region="head", max_points=5000))
    summaries = {}
    for limit in (1.0, 0.05):
        scans, _, _ = _sphere_scans(checkpoint, tmp_path, hair_t0=hair)
        summaries[limit] = run_correspondence(
            model_path=checkpoint,
            scans=scans,
            out_table=tmp_path / "c.csv",
            out_png=tmp_path / "c.png",
            out_json=tmp_path / "c.json",
            cfg=dataclasses.replace(cfg, max_extra_hair=limit),
        )
    for key in ("i3dmm", "no_deformation"):
        kept, left_out = summaries[1.0]["raw_vertices"][key], summaries[0.05]["raw_vertices"][key]
        assert kept["p90"] > 10.0 and left_out["p90"] < 1e-3, key
        assert left_out["n"] < kept["n"] - 0.05 * len(z)
    assert summaries[0.05]["cross"]["p90"] < 1e-6 < 10.0 < summaries[1.0]["cross"]["p90"]


def test_cli_sample_and_edit(checkpoint, tmp_path):
    import yaml

    from i3dmm import io
    from i3dmm.cli import main

    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(
        yaml.safe_dump({"apps": SMALL, "extract": {"resolution": 16, "coarse_resolution": 16}})
    )
    base = ["sample", "--model", str(checkpoint), "-n", "2", "--seed", "1", "--config", str(cfg)]
    main([*base, "--out", str(tmp_path / "a"), "--device", "cpu"])
    main([*base, "--out", str(tmp_path / "b"), "--no-meshes"])
    a, b = io.read_npz(tmp_path / "a" / "codes.npz"), io.read_npz(tmp_path / "b" / "codes.npz")
    assert np.array_equal(a["z_col"], b["z_col"]) and (tmp_path / "a" / "sample_1.ply").exists()
    io.save_torch(tmp_path / "fit.pt", {"z_geo": a["z_geo"][0], "z_col": a["z_col"][0]})
    out = tmp_path / "edited.ply"
    main(
        [
            "edit",
            "--model",
            str(checkpoint),
            "--latents",
            str(tmp_path / "fit.pt"),
            "--edit",
            "hairstyle:long",
            "--edit",
            "geo_id:0:-1",
            "--out",
            str(out),
            "--config",
            str(cfg),
        ]
    )
    assert len(io.load_mesh(out).vertices) > 0


def test_as_paths():
    from pathlib import Path

    from i3dmm.apps.common import as_paths

    assert as_paths("a/b.ply") == ["a/b.ply"]
    assert as_paths(["x", Path("y")]) == ["x", "y"]
    assert as_paths([]) == []


def test_default_pairs_prefer_another_subject():
    from i3dmm.apps.texture import default_pairs

    assert default_pairs(["a"]) == []
    assert default_pairs(["a", "b", "c"]) == [("a", "b"), ("b", "a")]
    subjects = {"a": "s1", "b": "s1", "c": "s2"}
    assert default_pairs(["a", "b", "c"], subjects) == [("a", "c"), ("c", "a")]


# --- figure sizes and renderers ---------------------------------------------------------------


def test_demo_figures_have_tiles_of_at_least_256_pixels(checkpoint, tmp_path):

    from i3dmm import io
    from i3dmm.apps.samples import run_sampling
    from i3dmm.config import load_yaml
    from i3dmm.inference.extract import ExtractConfig
    from i3dmm.settings import stage_configs

    cfg = stage_configs(load_yaml(ROOT / "config" / "config.yaml"))["apps"]
    assert cfg.image_size >= 256 and cfg.renderer == "raycast"
    ext = ExtractConfig(resolution=32, coarse_resolution=16)
    meshes = [str(tmp_path / "m.ply")]
    run_sampling(
        model_path=checkpoint,
        n=1,
        seed=0,
        out_meshes=meshes,
        out_png=tmp_path / "s.png",
        out_codes=tmp_path / "c.npz",
        cfg=cfg,
        extract_cfg=ext,
    )
    img = io.read_image(tmp_path / "s.png")  # colour over geometry, 2 px gaps
    assert img.shape[:2] == (2 * cfg.image_size + 3 * 2, cfg.image_size + 2 * 2)
    tile = img[2 : 2 + cfg.image_size, 2 : 2 + cfg.image_size]
    assert (tile.min(axis=2) < 250).mean() > 0.05  # the head is drawn, not a blank tile


def test_ray_cast_and_sphere_traced_renders_agree(checkpoint):
    from i3dmm.apps.common import render_codes
    from i3dmm.model.checkpoint import load_checkpoint

    ckpt = load_checkpoint(checkpoint)
    zg, zc = ckpt.codes(["s1"])
    base = dict(SMALL, image_size=48, mesh_resolution=64, trace={"max_steps": 64})
    renders = {}
    for renderer in ("raycast", "spheretrace"):
        cfg = from_mapping(AppsConfig, dict(base, renderer=renderer, autocast=False))
        renders[renderer] = render_codes(ckpt.model, zg[0], zc[0], cfg)
    masks = {k: geo.min(axis=2) < 255 for k, (geo, _) in renders.items()}
    inter = (masks["raycast"] & masks["spheretrace"]).sum()
    union = (masks["raycast"] | masks["spheretrace"]).sum()
    assert union > 200 and inter / union > 0.9
    both = masks["raycast"] & masks["spheretrace"]
    for k in (0, 1):  # geometry shading and colours
        a, b = (renders[r][k][both].astype(float) for r in ("raycast", "spheretrace"))
        assert np.abs(a - b).mean() < 12.0

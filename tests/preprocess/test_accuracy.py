"""Accuracy of the preprocessing chain on generator data, checked against its truth/."""

import dataclasses
import importlib.util

import numpy as np
import pytest
from scipy.spatial import cKDTree

from i3dmm import io
from i3dmm.contract import UNITS_TO_MM
from i3dmm.preprocess.align import AlignConfig, align_scans, relative_error
from i3dmm.preprocess.crop import crop_plane
from i3dmm.preprocess.icp import rigid_face_patch
from i3dmm.preprocess.landmarks import LandmarkConfig, detect_face_2d, lift_landmarks
from i3dmm.preprocess.steps import read_lifted
from tests.support.synth_data import preprocessed, sheet, synth_dataset, truth

pytest.importorskip("i3dmm.synthetic.generator")


def raw_mm_to_canonical(out, src, scan, records=None):
    """Our transform from raw mm (not raw units) to the canonical frame (alignment records
    in ``records``, default ``out/align``)."""
    rec = io.read_json((records or out / "align") / f"{scan}.json")
    unit = UNITS_TO_MM[io.read_json(src / f"truth/{scan}.json")["units"]]
    return np.array(rec["matrix"]) @ np.diag([1 / unit] * 3 + [1.0])


def test_lifted_landmarks_within_1_5_mm_of_truth():
    src, out = synth_dataset(True), preprocessed(True)
    errors = []
    for scan in sheet(src).index:
        lm, _ = read_lifted(scan, out / f"lm/{scan}.json")
        true, _ = truth(src, scan)
        errors.append(np.linalg.norm(lm[:8] - true[:8], axis=1))
        np.testing.assert_array_equal(np.isnan(lm[8:]), np.isnan(true[8:]))
    assert np.median(errors) < 1.5


@pytest.mark.parametrize("noise", [False, True])
def test_same_head_in_two_poses_and_units(noise):
    src, out = synth_dataset(noise), preprocessed(noise)
    rows = sheet(src)
    units = set()
    for subject in sorted(set(rows["subject"])):
        a, b = (f"{subject}_neutral_short", f"{subject}_neutral_cap1")
        if a not in rows.index:
            continue
        units |= {io.read_json(src / f"truth/{s}.json")["units"] for s in (a, b)}
        la, pa = truth(src, a)
        _, pb = truth(src, b)
        deg, mm = relative_error(
            raw_mm_to_canonical(out, src, a),
            raw_mm_to_canonical(out, src, b),
            np.linalg.inv(pa),
            np.linalg.inv(pb),
            at=la[:8].mean(axis=0),  # translation error measured at the face
        )
        # 1 px face_2d noise alone limits landmark Procrustes to ~0.5 deg; the ICP refinement
        # on the face brings every pair well inside the acceptance (0.5 deg, 1 mm)
        assert deg < 0.5 and mm < 1.0, (subject, deg, mm)
    assert units == {"mm", "cm"} or not noise


def test_different_heads_close_to_the_noise_free_alignment():
    """The same method (landmark synchronisation + ICP refinement) started from the true
    landmarks, on the same cropped heads, is the reference."""
    src, out = synth_dataset(True), preprocessed(True)
    rows = sheet(src)
    train = [s for s in rows.index if rows.loc[s, "split"] == "train"]
    cfg = AlignConfig()
    true = [truth(src, s)[0] for s in train]
    patches = []
    for s, lm in zip(train, true, strict=True):
        mesh = io.load_mesh(out / f"crop/{s}.ply")
        unit = UNITS_TO_MM[io.read_json(src / f"truth/{s}.json")["units"]]
        patches.append(rigid_face_patch(mesh.vertices * unit, mesh.vertex_normals, lm, cfg))
    ideal = align_scans(np.stack(true), patches, cfg)
    ours = [raw_mm_to_canonical(out, src, s) for s in train]
    for i in range(len(train)):
        for j in range(i + 1, len(train)):
            if rows.loc[train[i], "subject"] == rows.loc[train[j], "subject"]:
                continue
            at = truth(src, train[i])[0][:8].mean(axis=0)
            deg, mm = relative_error(
                ours[i], ours[j], ideal.transforms[i], ideal.transforms[j], at=at
            )
            assert deg < 1.0 and mm < 2.0, (train[i], train[j], deg, mm)


def test_preprocessed_heads_are_watertight_in_the_cube_without_shoulders():
    src, out = synth_dataset(True), preprocessed(True)
    for scan, row in sheet(src).iterrows():
        head = io.load_mesh(out / f"pre/{scan}/head.ply")
        assert head.is_watertight and head.is_winding_consistent and head.volume > 0
        assert np.abs(head.vertices).max() <= 1.0
        colors = np.asarray(head.visual.vertex_colors)[:, :3]
        assert colors.std() > 5  # texture carried over as vertex colours
        # every cropped vertex is a raw vertex on the face side of the crop plane, none of
        # them from the shoulders (generator's v >= neck_v[1]); the whole head (v <= neck_v[0])
        raw = io.load_mesh(row.mesh, scan)
        crop = io.load_mesh(out / f"crop/{scan}.ply")
        dist, idx = cKDTree(raw.vertices).query(crop.vertices)
        assert dist.max() < 1e-4
        lm, unit = read_lifted(scan, out / f"lm/{scan}.json")
        point, normal = crop_plane(lm[:8] / unit)
        assert np.all((crop.vertices - point) @ normal < 0)
        v = np.load(src / f"truth/{scan}.npz")["param_uv"][:, 1]
        neck = io.read_json(src / "truth/template.json")["neck_v"]
        assert not np.isnan(v[idx]).any()  # no debris (the generator gives it no (u, v))
        assert v[idx].max() < neck[1]
        head_vertices = np.flatnonzero(v <= neck[0])
        assert np.isin(head_vertices, idx).mean() > 0.999
        # the transform maps the model-frame landmarks back to the lifted ones
        tf = io.read_json(out / f"pre/{scan}/transform.json")
        M = np.array(tf["matrix"])
        model = np.array(io.read_json(out / f"pre/{scan}/landmarks.json")["landmarks"], float)
        back = (model[:8] - M[:3, 3]) @ np.linalg.inv(M[:3, :3]).T
        np.testing.assert_allclose(back * unit, lm[:8], atol=1e-6)


@pytest.mark.skipif(
    importlib.util.find_spec("dlib") is None
    or importlib.util.find_spec("face_recognition_models") is None,
    reason="dlib / face-recognition-models not installed",
)
def test_dlib_finds_the_face_on_a_generator_front_image():
    src = synth_dataset(True)
    rows = sheet(src)
    scan = rows.index[0]
    raw = io.read_raw_landmarks(scan, rows.loc[scan, "landmarks"])
    mesh = io.load_mesh(rows.loc[scan, "mesh"], scan)
    px = detect_face_2d(scan, io.read_image(raw.image))
    undetected = dataclasses.replace(raw, face_2d=None, face_3d=None)
    lm = lift_landmarks(scan, mesh.vertices, mesh.faces, undetected, LandmarkConfig(), px)
    true, _ = truth(src, scan)
    err = np.linalg.norm(lm[:8] - true[:8], axis=1)
    # dlib's eye corners, nose tip and mouth corners land within a few mm of the generator's
    # definitions; its chin (jaw contour point 8) sits lower than the generator's chin point.
    assert np.all(err[:7] < 10.0), err


def test_registered_scan_matches_its_sibling_within_half_a_degree(tmp_path):
    """A scan held out of the synchronisation and registered like a test scan (mean landmarks,
    then ICP against the training patches) lands where the same head's training scan says."""
    from i3dmm.preprocess.steps import run_align, run_register

    src, out = synth_dataset(True), preprocessed(True)
    rows = sheet(src)
    held, sibling = "s01_neutral_cap1", "s01_neutral_short"
    train = [s for s in rows.index if rows.loc[s, "split"] == "train" and s != held]
    run_align(
        scans=train,
        lifted_paths=[out / f"lm/{s}.json" for s in train],
        cropped_paths=[out / f"crop/{s}.ply" for s in train],
        cfg=AlignConfig(),
        outs=[tmp_path / f"{s}.json" for s in train],
        summary_out=tmp_path / "summary.json",
        patches_out=tmp_path / "patches.npz",
    )
    errors = {}
    for refine in ("none", "icp"):
        run_register(
            scan=held,
            lifted_path=out / f"lm/{held}.json",
            cropped_path=out / f"crop/{held}.ply",
            summary_path=tmp_path / "summary.json",
            patches_path=tmp_path / "patches.npz",
            cfg=AlignConfig(refine=refine, tol_mm=0.0, tol_deg=0.0),
            out=tmp_path / f"{held}.json",
        )
        at, pose_h = truth(src, held)
        _, pose_s = truth(src, sibling)
        errors[refine] = relative_error(
            raw_mm_to_canonical(out, src, held, tmp_path),
            raw_mm_to_canonical(out, src, sibling, tmp_path),
            np.linalg.inv(pose_h),
            np.linalg.inv(pose_s),
            at=at[:8].mean(axis=0),
        )
    assert errors["icp"][0] < 0.5 and errors["icp"][1] < 1.0, errors
    assert errors["icp"][0] < errors["none"][0], errors

"""The interactive viewer: its data functions, its HTTP API, and its pages in a real browser
(headless Chromium from Debian, driven by playwright) on a small project: analytic head scans
preprocessed by the workflow, a tiny model and one fit."""

import json
import os
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from i3dmm import io
from tests.support import ROOT

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    # WebGL without a GPU: ANGLE on SwiftShader (Chromium's software rasteriser)
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
PAGES = ("scans", "fits", "model")
PREPROCESS_JOBS_OF_ONE_TEST_SCAN = {
    "lift_landmarks": 1,
    "crop": 1,
    "register": 1,
    "close": 1,
    "qa_render": 1,
    "qa_preprocess": 1,
}


def _tiny_fit(root: Path, scan: str, ckpt_path: Path) -> None:
    """results/fits/{scan}: latents (a training scan's codes) and the extracted mesh in the
    scan's frame (mm) and in the model frame."""
    from i3dmm.inference.extract import ExtractConfig, extract_model_mesh, to_scan_frame
    from i3dmm.model.checkpoint import load_checkpoint

    ckpt = load_checkpoint(ckpt_path)
    zg, zc = ckpt.codes([ckpt.index.scans[0]])
    mesh, _ = extract_model_mesh(ckpt.model, zg[0], zc[0], ExtractConfig(32, 16))
    out = root / "results" / "fits" / scan
    io.save_torch(out / "latents.pt", {"z_geo": zg[0], "z_col": zc[0]})
    io.write_mesh(out / "mesh.ply", mesh)
    transform = io.read_json(root / "results" / "preprocessed" / scan / "transform.json")
    io.write_mesh(out / "mesh_scan_mm.ply", to_scan_frame(mesh, transform))


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A project preprocessed by the workflow (3 training scans, test scan t0), with a tiny
    model, a fit of t0 and its reconstruction rows."""
    import pandas as pd
    from test_apps import write_tiny_checkpoint
    from test_preprocess_workflow import BASE, TARGETS, make_project

    from tests.support.workflow import snakemake

    tmp = tmp_path_factory.mktemp("viewer")
    make_project(tmp, BASE)
    snakemake(tmp, *TARGETS)
    sheet = io.read_sheet(tmp / "data" / "scans.tsv")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        ckpt = write_tiny_checkpoint(tmp / "results" / "model" / "model.pt", sheet)
        _tiny_fit(tmp, "t0", ckpt)
    finally:
        torch.set_num_threads(before)
    rows = [
        {"scan": "t0", "method": "fit", "region": r, "chamfer_mm": c, "fscore": f}
        for r, c, f in (("face", 1.5, 0.9), ("head", 2.5, 0.8))
    ]
    io.write_table(tmp / "results" / "tables" / "reconstruction.csv", pd.DataFrame(rows))
    return tmp


@pytest.fixture(scope="module")
def project(built):
    from i3dmm.viewer.scans import load_project

    return load_project(built / "config" / "config.yaml", built)


@pytest.fixture(scope="module")
def server(project):
    from i3dmm.viewer.server import ViewerApp, make_server

    before = torch.get_num_threads()
    torch.set_num_threads(project.apps.viewer.threads)
    srv = make_server(ViewerApp(project), "127.0.0.1", 0)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}"
    srv.shutdown()
    srv.server_close()
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is missing: `make sysdeps` installs Debian's chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


def open_page(browser, server, name: str):
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    t0 = time.perf_counter()
    page.goto(f"{server}/#{name}")
    page.wait_for_function(
        f"window.viewer && window.viewer.ready && window.viewer.page === '{name}'", timeout=120000
    )
    seconds = time.perf_counter() - t0
    assert page.evaluate("window.viewer.error || ''") == ""
    return page, seconds


def canvas_pixels(page) -> np.ndarray:
    from io import BytesIO

    from PIL import Image

    return np.asarray(Image.open(BytesIO(page.locator("#canvas").screenshot())).convert("RGB"))


def post(url: str, body) -> tuple[int, dict]:
    req = urllib.request.Request(
        url, json.dumps(body).encode(), {"Content-Type": "application/json"}
    )
    try:
        with urllib.request.urlopen(req) as res:
            return res.status, json.loads(res.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def get(url: str) -> int:
    try:
        with urllib.request.urlopen(url) as res:
            return res.status
    except urllib.error.HTTPError as exc:
        return exc.code


# --- data functions ------------------------------------------------------------------------------


def test_scan_list_has_qa_status_and_flags_a_moved_landmark(project):
    from i3dmm.viewer.scans import expected_landmarks, flagged, raw_landmarks, scan_list

    rows = {r["scan"]: r for r in scan_list(project)}
    assert set(rows) == {"a0", "a1", "b0", "t0"}
    assert all(r["watertight"] for r in rows.values()) and rows["t0"]["split"] == "test"
    assert all(r["residual_mm"] < 10 and not r["failure"] for r in rows.values())
    lm = raw_landmarks(project, "a0")
    expected, unit_mm = expected_landmarks(project, "a0")
    face = np.linalg.norm(lm[:8] - expected[:8], axis=1) * unit_mm
    assert face.max() < project.apps.viewer.flag_mm  # aligned: every face landmark near
    assert flagged(project, "a0", lm) == []
    moved = lm.copy()
    moved[4] += 30.0 / unit_mm  # nose tip 30 mm off
    assert flagged(project, "a0", moved) == [4]


def test_failures_come_from_the_scan_logs(project, built):
    from i3dmm.viewer.scans import log_failure

    log = built / "logs" / "crop" / "b0.log"
    before = log.read_text()
    try:
        log.write_text(before + "i3dmm.contract.ScanError: scan 'b0': mesh is empty\n")
        assert (
            log_failure(project, "b0") == "crop/b0.log: i3dmm.contract.ScanError: scan 'b0': "
            "mesh is empty"
        )
        assert log_failure(project, "b") == "" and log_failure(project, "a0") == ""
    finally:
        log.write_text(before)


def test_save_keeps_units_and_a_backup_and_checks_the_contract(project, tmp_path):
    from i3dmm.contract import ScanError
    from i3dmm.viewer.scans import landmarks_document

    old = {"units": "cm", "face_3d": np.zeros((8, 3)).tolist(), "ears_3d": {"left": None}}
    doc = landmarks_document("x", old, np.ones((8, 3)).tolist(), {"left": None, "right": None})
    assert doc["units"] == "cm" and doc["face_3d"][0] == [1.0, 1.0, 1.0]
    with pytest.raises(ScanError, match="face_3d"):
        landmarks_document("x", old, [[1, 2]], {"left": None, "right": None})
    with pytest.raises(ScanError, match="ears"):
        landmarks_document("x", old, np.ones((8, 3)).tolist(), {"left": None, "../x": None})


def test_textured_mesh_goes_to_the_page_with_uv_and_png():
    from PIL import Image

    from i3dmm.viewer.scans import mesh_arrays, texture_bytes

    box = trimesh.creation.box()
    uv = np.random.default_rng(0).uniform(size=(len(box.vertices), 2))
    img = Image.fromarray(np.full((4, 4, 3), (10, 200, 30), np.uint8))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=img)
    arrays = mesh_arrays(box)
    assert len(arrays["uv"]) == 2 * len(box.vertices) and "colors" not in arrays
    back = np.asarray(Image.open(__import__("io").BytesIO(texture_bytes(box))))
    assert back.shape == (4, 4, 3) and tuple(back[0, 0]) == (10, 200, 30)
    assert texture_bytes(trimesh.creation.box()) is None


def test_model_sliders_round_trip_and_transfer(project, built):
    from i3dmm.viewer.model import apply_sliders, base_codes, coefficients, open_model

    session = open_model(built / "results" / "model" / "model.pt", project.apps)
    fits = {"t0": built / "results" / "fits" / "t0" / "latents.pt"}
    zg, zc = base_codes(session, {"kind": "sample", "seed": 4}, fits)
    zg2, zc2 = apply_sliders(session, zg, zc, coefficients(session, zg, zc))
    assert np.allclose(zg2, zg, atol=1e-5) and np.allclose(zc2, zc, atol=1e-5)
    moved, _ = apply_sliders(session, zg, zc, {"geo_id": [2.0]})
    assert not np.allclose(moved, zg)
    mean_g, mean_c = base_codes(session, {"kind": "mean"}, fits)
    fit_g, fit_c = base_codes(session, {"kind": "fit", "scan": "t0"}, fits)
    tg, tc = base_codes(session, {"kind": "transfer", "geometry": "t0", "colour": "t0"}, fits)
    assert np.array_equal(tg, fit_g) and np.array_equal(tc, fit_c)
    with pytest.raises(KeyError):
        base_codes(session, {"kind": "fit", "scan": "../results/model/model"}, fits)


def test_fit_view_colours_the_fit_by_distance(project):
    from i3dmm.viewer.fits import DISTANCE_STOPS, colormap, fit_view

    rgb = colormap(np.array([0.0, 2.5, 5.0, 99.0]), 5.0)
    assert np.allclose(rgb[0], DISTANCE_STOPS[0][1]) and np.allclose(rgb[1], DISTANCE_STOPS[2][1])
    assert np.allclose(rgb[2], rgb[3]) and np.allclose(rgb[3], DISTANCE_STOPS[-1][1])
    v = fit_view(project, "t0")
    n = len(v["fit"]["positions"]) // 3
    assert len(v["fit"]["colors"]) == 3 * n and v["vmax_mm"] > 0
    assert [r["region"] for r in v["table"]] == ["face", "head"]
    with pytest.raises(KeyError):
        fit_view(project, "a0")  # a training scan has no fit page


# --- the HTTP API: only scan ids of the sheet, never paths ---------------------------------------


def test_api_refuses_unknown_scans_and_paths(server, built):
    files = sorted((built / "data").rglob("*"))
    before = {p: p.read_bytes() for p in files if p.is_file()}
    body = {"face_3d": np.zeros((8, 3)).tolist(), "ears_3d": {"left": None, "right": None}}
    for scan in ("nope", "..%2F..%2Fconfig%2Fconfig", "%2Fetc%2Fpasswd", "t0%2F..%2Fa0"):
        code, out = post(f"{server}/api/scans/{scan}/landmarks", body)
        assert code == 404, (scan, out)
    code, _ = post(f"{server}/api/scans/../../config/landmarks", body)
    assert code == 404
    code, out = post(f"{server}/api/scans/t0/landmarks", {"face_3d": [[0, 0]], "ears_3d": {}})
    assert code == 400 and "t0" in out["error"]
    for url in ("/static/../scans.py", "/static/%2e%2e/server.py", "/api/scans/t0/../../x"):
        assert get(server + url) == 404
    after = {p: p.read_bytes() for p in sorted((built / "data").rglob("*")) if p.is_file()}
    assert after == before  # nothing written, nothing added


# --- pages in a real browser ----------------------------------------------------------------------


def test_each_page_renders_a_non_blank_3d_view(browser, server):
    shots = os.environ.get("I3DMM_VIEWER_SCREENSHOTS")
    for name in PAGES:
        page, seconds = open_page(browser, server, name)
        page.wait_for_timeout(300)
        px = canvas_pixels(page)
        drawn = (np.abs(px.astype(int) - 255).sum(axis=2) > 30).mean()
        assert drawn > 0.03, f"{name}: only {drawn:.1%} of the canvas is drawn"
        assert px.reshape(-1, 3).std(axis=0).max() > 20
        print(f"page {name}: loaded in {seconds:.2f} s, {page.evaluate('window.viewer.loadMs')}")
        if shots:
            page.screenshot(path=str(Path(shots) / f"viewer_{name}.png"))
        page.close()


def test_click_places_an_ear_landmark_and_save_moves_only_that_scan(browser, server, built):
    import open3d as o3d
    from test_preprocess_workflow import TARGETS

    from tests.support.workflow import planned_jobs

    page, _ = open_page(browser, server, "scans")
    page.click("tr.scan[data-scan=t0]")
    page.wait_for_function("window.viewer.ready && window.viewer.scan === 't0'")
    page.click(".lm[data-k='8']")  # left ear top
    box = page.locator("#canvas").bounding_box()
    x, y = box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.3
    ray = page.evaluate(f"window.viewer.pixelRay({x}, {y})")
    raw = io.load_mesh(built / "data" / "scans" / "t0" / "mesh.ply")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(raw.vertices, np.float32)),
        o3d.core.Tensor(np.asarray(raw.faces, np.uint32)),
    )
    rays = o3d.core.Tensor(np.array([ray["origin"] + ray["direction"]], np.float32))
    t_hit = float(scene.cast_rays(rays)["t_hit"].numpy()[0])
    assert np.isfinite(t_hit), "the test pixel must see the head"
    surface = np.asarray(ray["origin"]) + t_hit * np.asarray(ray["direction"])
    page.mouse.click(x, y)
    placed = np.asarray(page.evaluate("window.viewer.landmarks[8]"))
    lm_path = built / "data" / "scans" / "t0" / "landmarks.json"
    old = io.read_json(lm_path)
    mm = {"mm": 1.0, "cm": 10.0, "m": 1000.0}[old["units"]]
    assert np.linalg.norm(placed - surface) * mm < 1.0

    page.click("#save")
    page.wait_for_function("window.viewer.saved === 't0'")
    saved = io.read_raw_landmarks("t0", lm_path)  # the contract parser accepts it
    assert saved.units == old["units"]
    assert np.linalg.norm(saved.ears_3d[0] - surface) * mm < 1.0
    assert np.allclose(saved.ears_3d[1:4], np.asarray(old["ears_3d"]["left"])[1:])
    assert np.isnan(saved.ears_3d[4:]).all() and np.allclose(saved.face_3d, old["face_3d"])
    assert io.read_json(lm_path.with_name("landmarks.json.bak1")) == old
    page.close()
    assert planned_jobs(built, *TARGETS) == PREPROCESS_JOBS_OF_ONE_TEST_SCAN


def test_moving_a_slider_changes_the_mesh(browser, server):
    page, _ = open_page(browser, server, "model")
    before = page.evaluate("[window.viewer.meshVersion, window.viewer.meshSum]")
    page.evaluate(
        """() => { const el = document.getElementById('s-geo_id-0');
        el.value = 2.5; el.dispatchEvent(new Event('change')); }"""
    )
    page.wait_for_function(f"window.viewer.meshVersion >= {before[0] + 2}", timeout=60000)
    after = page.evaluate("[window.viewer.meshVersion, window.viewer.meshSum]")
    assert after[1] != pytest.approx(before[1], rel=1e-6)
    print(f"slider: extraction {page.evaluate('window.viewer.lastSeconds'):.2f} s")
    page.click("#random")
    page.wait_for_function(f"window.viewer.meshVersion >= {after[0] + 2}", timeout=60000)
    assert page.evaluate("window.viewer.meshSum") != pytest.approx(after[1], rel=1e-6)
    page.close()


def test_cli_view_serves_the_project_on_localhost(built):
    import subprocess
    import sys

    from i3dmm.cli import build_parser

    args = build_parser().parse_args(["view", "--config", "c.yaml", "--port", "9001"])
    assert args.port == 9001 and args.host is None and args.func.__name__ == "_view"
    cmd = [sys.executable, "-m", "i3dmm.cli", "view", "--config", "config/config.yaml"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [*cmd, "--port", "0"], cwd=built, env=env, stdout=subprocess.PIPE, text=True
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("i3dmm viewer on http://127.0.0.1:"), line
        url = line.split()[3].rstrip("/")
        with urllib.request.urlopen(url + "/api/scans") as res:
            assert [r["scan"] for r in json.loads(res.read())] == ["a0", "a1", "b0", "t0"]
        with urllib.request.urlopen(url + "/") as res:
            assert b'src="/static/app.js"' in res.read()
        assert get(url + "/static/vendor/three.module.min.js") == 200  # vendored, offline
    finally:
        proc.terminate()
        proc.wait(timeout=30)

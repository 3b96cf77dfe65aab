"""Landmark editing in a real browser, scripted as a user would: place, refine, undo, redo,
switch scans with unsaved edits, tick and untick "covered"; the landmarks JSON must be
exactly what the user meant."""

import json
from pathlib import Path

import numpy as np
import pytest

from i3dmm import io
from tests.support.viewer import CHROMIUM, FLAGS, built_project, get_json, open_page, start_server


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    return built_project(tmp_path_factory, "viewer-editing")


@pytest.fixture(scope="module")
def server(built, one_thread):
    from i3dmm.viewer.scans import load_project

    url, stop = start_server(load_project(built / "config" / "config.yaml", built))
    yield url
    stop()


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is missing: `make sysdeps` installs Debian's chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


def landmarks(page) -> list:
    return page.evaluate("window.viewer.landmarks")


def test_scripted_editing_saves_exactly_what_the_user_meant(browser, server, built):
    path = built / "data" / "scans" / "t0" / "landmarks.json"
    old = io.read_json(path)
    page, _ = open_page(browser, server, "scans")
    answers, asked = [], []

    def on_dialog(dialog):
        asked.append(dialog.message)
        dialog.accept() if answers.pop(0) else dialog.dismiss()

    page.on("dialog", on_dialog)
    page.click("tr.scan[data-scan=t0]")
    page.wait_for_function("window.viewer.ready && window.viewer.scan === 't0'")
    start = landmarks(page)
    assert start[:8] == old["face_3d"] and start[8:12] == old["ears_3d"]["left"]

    # place the nose tip, then refine it: the nose stays active, the mouth is never touched
    page.click(".lm[data-k='4']")
    x, y = page.evaluate("window.viewer.project(window.viewer.landmarks[4])")
    page.mouse.click(x + 6, y + 4)
    first = landmarks(page)[4]
    assert first != start[4] and page.evaluate("window.viewer.active") == 4
    page.mouse.click(x - 6, y - 4)
    second = landmarks(page)
    assert second[4] not in (first, start[4]) and second[5] == start[5]
    assert page.evaluate("window.viewer.active") == 4

    # undo twice (back to the file), redo once (the first placement)
    page.keyboard.press("Control+z")
    assert landmarks(page)[4] == first
    page.keyboard.press("Control+z")
    assert landmarks(page) == start and not page.evaluate("window.viewer.dirty()")
    page.keyboard.press("Control+Shift+z")
    assert landmarks(page)[4] == first

    # the live distance to the expected place is the one the server would flag by
    _, view = get_json(f"{server}/api/scans/t0")
    d = np.linalg.norm(np.subtract(first, view["expected"][4])) * view["mm_per_unit"]
    assert page.evaluate("window.viewer.distances()[4]") == pytest.approx(d, rel=1e-9)
    assert f"{d:.1f} mm" in page.locator(".lm[data-k='4']").inner_text()

    # "covered" keeps the ear's points; switching scans with unsaved edits asks first
    page.check("#cover-left")
    assert landmarks(page)[8:12] == start[8:12]
    answers.append(False)  # stay
    page.click("tr.scan[data-scan=a0]")
    page.wait_for_timeout(300)
    assert len(asked) == 1 and "t0" in asked[0] and "unsaved" in asked[0]
    assert page.evaluate("window.viewer.scan") == "t0" and landmarks(page)[4] == first
    page.uncheck("#cover-left")
    assert landmarks(page)[8:12] == start[8:12]

    page.click("#save")
    page.wait_for_function("window.viewer.saves === 1")
    meant = json.loads(json.dumps(old))
    meant["face_3d"][4] = first
    assert io.read_json(path) == meant  # exactly: nothing else moved, the ear kept
    assert not page.evaluate("window.viewer.dirty()")

    # an unsaved edit dropped on purpose leaves the file alone
    page.check("#cover-left")
    answers.append(True)  # drop
    page.click("tr.scan[data-scan=a0]")
    page.wait_for_function("window.viewer.ready && window.viewer.scan === 'a0'")
    assert len(asked) == 2 and io.read_json(path) == meant

    # a covered ear is written as covered only when saved
    page.click("tr.scan[data-scan=t0]")
    page.wait_for_function("window.viewer.ready && window.viewer.scan === 't0'")
    assert len(asked) == 2  # nothing unsaved on a0: no question
    page.check("#cover-left")
    page.click("#save")
    page.wait_for_function("window.viewer.saves === 2")
    covered = json.loads(json.dumps(meant))
    covered["ears_3d"]["left"] = None
    assert io.read_json(path) == covered
    assert landmarks(page)[8:12] == [None] * 4
    page.close()


def test_a_click_behind_an_edge_is_flagged(browser, server, built):
    import open3d as o3d

    page, _ = open_page(browser, server, "scans")
    page.click("tr.scan[data-scan=b0]")
    page.wait_for_function("window.viewer.ready && window.viewer.scan === 'b0'")
    raw = io.load_mesh(built / "data" / "scans" / "b0" / "mesh.ply")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(raw.vertices, np.float32)),
        o3d.core.Tensor(np.asarray(raw.faces, np.uint32)),
    )
    # look down on the head from above: beside its silhouette the rays hit the shoulders
    lm = np.asarray(page.evaluate("window.viewer.landmarks.slice(0, 8)"), dtype=float)
    up = lm[:4].mean(axis=0) - lm[5:7].mean(axis=0)
    up /= np.linalg.norm(up)
    centre = np.asarray(raw.vertices).mean(axis=0)
    front = lm[4] - centre
    front -= up * (front @ up)
    page.evaluate(
        "([p, t, u]) => window.viewer.setView(p, t, u)",
        [(centre + up * 900).tolist(), centre.tolist(), (front / np.linalg.norm(front)).tolist()],
    )
    page.wait_for_timeout(200)
    x0, y = page.evaluate(f"window.viewer.project({centre.tolist()})")
    depth = []
    for x in range(int(x0), int(x0) + 300):  # from the crown outwards over the shoulder
        ray = page.evaluate(f"window.viewer.pixelRay({x}, {y})")
        rays = o3d.core.Tensor(np.array([ray["origin"] + ray["direction"]], np.float32))
        depth.append(float(scene.cast_rays(rays)["t_hit"].numpy()[0]))
    d = np.asarray(depth)
    with np.errstate(invalid="ignore"):  # misses are inf
        steps = np.where(np.isfinite(d[1:]) & np.isfinite(d[:-1]), np.diff(d), -np.inf)
    jump = int(np.argmax(steps))  # the head's silhouette (mm: b0 is in mm)
    assert steps[jump] > 10.0
    page.click(".lm[data-k='7']")
    page.mouse.click(int(x0) + jump + 2, y)  # just beyond the silhouette: on the shoulder
    assert page.evaluate("window.viewer.rimMm") > 5
    assert "behind the surface" in page.locator("#save-msg").inner_text()
    page.mouse.click(int(x0) + 5, y)  # on the crown
    assert page.evaluate("window.viewer.rimMm") < 5
    page.close()

"""Viewer latency in headless Debian Chromium on a finished project: server start, each page's
load, a slider release (16^3 preview, then the fine head) and a second release while the fine
head of the first is being built; optionally the docs' screenshots.

Run (from anywhere): .venv/bin/python bench/viewer.py --project DIR [--code DIR] [--shots DIR]
``--code`` is the folder whose ``i3dmm`` package serves (default: this checkout), so the
same project can be measured with two versions of the viewer.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the browser settings the tests use

from tests.support.viewer import CHROMIUM, FLAGS  # noqa: E402


def start(project: Path, code: Path):
    env = dict(os.environ, PYTHONPATH=str(code))
    # -P: the project folder's own copy of i3dmm (a clone has one) must not shadow ``code``
    which = [sys.executable, "-P", "-c", "import i3dmm.viewer as v; print(v.__file__)"]
    served = subprocess.run(which, cwd=project, env=env, capture_output=True, text=True).stdout
    print(f"viewer code: {served.strip()}", file=sys.stderr)
    cmd = [sys.executable, "-P", "-m", "i3dmm.cli", "view", "--config", "config/config.yaml"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [*cmd, "--port", "0"], cwd=project, env=env, stdout=subprocess.PIPE, text=True
    )
    url = proc.stdout.readline().split()[3].rstrip("/")
    import urllib.request

    with urllib.request.urlopen(url + "/api/scans") as res:
        res.read()
    return proc, url, time.perf_counter() - t0


def ready(page, name: str, timeout=300000):
    page.wait_for_function(
        f"window.viewer && window.viewer.ready && window.viewer.page === '{name}'", timeout=timeout
    )


def release(page, value: float) -> None:
    page.evaluate(
        f"""() => {{ const el = document.getElementById('s-geo_id-0');
        el.value = {value}; el.dispatchEvent(new Event('input'));
        el.dispatchEvent(new Event('change')); }}"""
    )


def after_release(page, value: float) -> tuple[float, float]:
    """Seconds from a slider release to its preview and to its fine head (the next two mesh
    updates of the page; a stale head is never shown)."""
    v = page.evaluate("window.viewer.meshVersion")
    t0 = time.perf_counter()
    release(page, value)
    page.wait_for_function(f"window.viewer.meshVersion > {v}", timeout=300000)
    preview = time.perf_counter() - t0
    page.wait_for_function(f"window.viewer.meshVersion > {v + 1}", timeout=300000)
    return preview, time.perf_counter() - t0


def slider_timings(page) -> dict:
    out = {}
    out["release_preview_s"], out["release_fine_s"] = after_release(page, 1.0)
    v = page.evaluate("window.viewer.meshVersion")
    release(page, 2.0)
    page.wait_for_function(f"window.viewer.meshVersion > {v}", timeout=300000)
    page.wait_for_timeout(300)  # the fine head of this release is now being built
    out["second_release_preview_s"], out["second_release_fine_s"] = after_release(page, -1.0)
    page.wait_for_timeout(500)
    return out


def fit_chamfers(page, project: Path) -> dict:
    """Each fit loaded on the Model page against that fit's extraction with the project's
    ``extract`` settings at the page's grid: symmetric mean vertex distance (mm)."""
    import numpy as np
    from scipy.spatial import cKDTree

    from i3dmm import io
    from i3dmm.config import from_mapping, load_yaml
    from i3dmm.inference.extract import ExtractConfig, extract_model_mesh
    from i3dmm.model.checkpoint import load_checkpoint

    cfg_yaml = load_yaml(project / "config" / "config.yaml")
    res = int(page.evaluate("window.viewer.model.info.resolution"))
    cfg = from_mapping(ExtractConfig, (cfg_yaml.get("extract") or {}) | {"resolution": res})
    ckpt = load_checkpoint(project / "results" / "model" / "model.pt")
    out = {}
    for scan in page.evaluate("window.viewer.model.info.fits"):
        v = page.evaluate("window.viewer.meshVersion")
        page.select_option("#fit-select", scan)
        page.click("#show-fit")
        page.wait_for_function(
            f"window.viewer.ready && window.viewer.meshVersion > {v} && "
            f"window.viewer.meshResolution === {res}",
            timeout=300000,
        )
        shown = np.asarray(page.evaluate("window.viewer.shownMesh().positions")).reshape(-1, 3)
        lat = io.load_torch(project / "results" / "fits" / scan / "latents.pt")
        truth, _ = extract_model_mesh(ckpt.model, lat["z_geo"], lat["z_col"], cfg)
        mm = io.read_json(project / "results" / "preprocessed" / scan / "transform.json")
        a, b = shown * mm["mm_per_unit"], np.asarray(truth.vertices) * mm["mm_per_unit"]
        d = 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())
        out[f"fit_chamfer_mm_{scan}"] = float(d)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--project", type=Path, required=True)
    ap.add_argument("--code", type=Path, default=ROOT)
    ap.add_argument("--shots", type=Path)
    ap.add_argument("--fit", help="test scan loaded on the Model page for the screenshot")
    ap.add_argument("--scan", help="scan shown on the Scans page for the screenshot")
    ap.add_argument("--check-fits", action="store_true", help="each fit against its extraction")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    proc, url, started = start(args.project.resolve(), args.code.resolve())
    result = {"server_start_s": started}
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            for name in ("scans", "fits", "model"):
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                t0 = time.perf_counter()
                page.goto(f"{url}/#{name}")
                ready(page, name)
                result[f"{name}_page_s"] = time.perf_counter() - t0
                if name == "scans" and args.scan:
                    page.click(f"tr.scan[data-scan='{args.scan}']")
                    page.wait_for_function(
                        f"window.viewer.ready && window.viewer.scan === '{args.scan}'"
                    )
                if name == "model":
                    result |= slider_timings(page)
                    if args.check_fits:
                        result |= fit_chamfers(page, args.project.resolve())
                    if args.fit and page.locator("#show-fit").count():
                        page.select_option("#fit-select", args.fit)
                        page.click("#show-fit")
                        page.wait_for_timeout(200)
                        ready(page, name)
                if args.shots:
                    args.shots.mkdir(parents=True, exist_ok=True)
                    page.wait_for_timeout(500)
                    page.screenshot(path=str(args.shots / f"viewer_{name}.png"))
                page.close()
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    print(json.dumps({k: round(v, 4) for k, v in result.items()}, indent=1))


if __name__ == "__main__":
    main()

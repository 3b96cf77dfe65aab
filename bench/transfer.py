"""Expression transfer and identity spread on a finished project's test fits, shared by
bench/fit_variants.py and bench/quality.py (import it with bench/ on ``sys.path``).

Transfer: identity a's fitted identity and hair codes with the expression code (``geo_ex``)
fitted to identity b's scan of expression e2, extracted and compared by face Chamfer (mm)
with the true head (a, e2) (its preprocessed scan), beside no transfer (the fit of (a, e1))
and the oracle (the fit of (a, e2)). Identity spread: distances between the fitted ``geo_id``
codes of one person's scans against those between different people.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from i3dmm import io
from i3dmm.config import from_mapping
from i3dmm.evaluate.metrics import EvaluateConfig, mesh_metrics
from i3dmm.geometry.colors import mesh_color_source, vertex_colors
from i3dmm.inference.extract import ExtractConfig, extract_model_mesh


def project(folder: Path) -> dict:
    """The project's config and scan sheet: {cfg, sheet, sheet_dir, test, train}."""
    cfg = yaml.safe_load((folder / "config" / "config.yaml").read_text())
    sheet_path = folder / cfg["scans"]
    sheet = io.read_sheet(sheet_path)
    return {
        "cfg": cfg,
        "sheet": sheet.set_index("scan", drop=False),
        "sheet_dir": sheet_path.parent,
        "test": list(sheet.loc[sheet["split"] == "test", "scan"]),
        "train": list(sheet.loc[sheet["split"] == "train", "scan"]),
    }


def scan_paths(folder: Path, proj: dict, scan: str, fits: Path) -> dict:
    """The per-scan files of :func:`i3dmm.apps.correspondence.run_correspondence`."""
    pre = folder / "results" / "preprocessed" / scan
    truth = folder / proj["cfg"].get("apps", {}).get("truth", "results/synth/truth")
    return {
        "latents": fits / scan / "latents.pt",
        "mesh": fits / scan / "mesh.ply",
        "transform": pre / "transform.json",
        "landmarks": pre / "landmarks.json",
        "raw": proj["sheet_dir"] / proj["sheet"].loc[scan, "mesh"],
        "truth": truth / f"{scan}.npz",
    }


def raw_scan_frame(folder: Path, proj: dict, scan: str, model, z_geo, acfg, truth=None):
    """The raw scan of ``scan`` mapped to the reference with ``z_geo`` and its truth
    (:func:`i3dmm.apps.correspondence.raw_frame`); ``truth``: its truth arrays if already read."""
    from i3dmm.apps.common import raw_in_model_frame
    from i3dmm.apps.correspondence import exact_truth, raw_frame

    p = scan_paths(folder, proj, scan, folder / "unused")
    tf, raw = io.read_json(p["transform"]), io.load_mesh(p["raw"])
    truth = io.read_npz(p["truth"]) if truth is None else truth
    return raw_frame(model, z_geo, raw_in_model_frame(raw, tf), np.asarray(raw.faces),
                     truth["template_points"], io.read_landmarks(p["landmarks"]),
                     float(tf["mm_per_unit"]), acfg, exact_truth(truth, acfg))  # fmt: skip


def chamfer(folder: Path, scan: str, mesh, ecfg: EvaluateConfig) -> dict[str, float]:
    """Full-head and face Chamfer (mm) of a model-frame mesh against the preprocessed head."""
    pre = folder / "results" / "preprocessed" / scan
    gt = io.load_mesh(pre / "head.ply")
    lm = np.asarray(io.read_json(pre / "landmarks.json")["landmarks"], dtype=float)
    mm = float(io.read_json(pre / "transform.json")["mm_per_unit"])
    src = mesh_color_source(gt, io.read_texture(pre / "texture.npz"))
    rows = mesh_metrics(
        (gt.vertices, gt.faces, src), (mesh.vertices, mesh.faces, vertex_colors(mesh)), lm, mm, ecfg
    )
    return {r["region"]: float(r["chamfer_mm"]) for r in rows}


def triples(sheet, scans: list[str], one_each: bool = False) -> list[tuple[str, str, str]]:
    """(a1, a2, b2) scan triples of ``scans``: a1 = (a, e1), a2 = (a, e2), b2 = (b, e2) with
    b != a, e1 != e2, in sheet order of a1, a2, b2. ``one_each``: per a2 only the triple with
    the first such a1 and the first b after a in sheet order (wrapping round), one transfer per
    scan instead of every combination."""
    s = sheet.loc[scans]
    subjects = list(dict.fromkeys(s["subject"]))
    out = []
    for a1 in scans:
        sa, e1 = s.loc[a1, "subject"], s.loc[a1, "expression"]
        for a2 in s.index[(s["subject"] == sa) & (s["expression"] != e1)]:
            e2 = s.loc[a2, "expression"]
            for b2 in s.index[(s["subject"] != sa) & (s["expression"] == e2)]:
                out.append((a1, a2, b2))
    if not one_each:
        return out
    n = len(subjects)

    def rank(t):
        a = subjects.index(s.loc[t[0], "subject"])
        return scans.index(t[0]), (subjects.index(s.loc[t[2], "subject"]) - a) % n

    best: dict[str, tuple] = {}
    for t in out:
        if t[1] not in best or rank(t) < rank(best[t[1]]):
            best[t[1]] = t
    return sorted(best.values(), key=lambda t: scans.index(t[1]))


def disentangle(folder, proj, ckpt, fits: Path, pick=None) -> list[dict]:
    """Expression transfers (module docstring) over ``pick`` (triples, default: all of the
    test scans') -> rows identity, expression_from, truth, transfer, no_transfer, oracle
    (face Chamfer, mm). ``fits``: the folder with ``<scan>/latents.pt`` and ``mesh.ply``."""
    cfg = proj["cfg"]
    xcfg = from_mapping(ExtractConfig, cfg.get("extract", {}), prefix="extract.")
    ecfg = from_mapping(EvaluateConfig, cfg.get("evaluate", {}), prefix="evaluate.")
    pick = triples(proj["sheet"], proj["test"]) if pick is None else pick
    codes = {s: io.load_torch(fits / s / "latents.pt") for t in pick for s in t}
    parts = ckpt.latents.split_geo
    rows = []
    for a1, a2, b2 in pick:
        z = codes[a1]["z_geo"].clone()
        parts(z)["geo_ex"].copy_(parts(codes[b2]["z_geo"])["geo_ex"])
        mesh, _ = extract_model_mesh(ckpt.model, z, codes[a1]["z_col"], xcfg)
        no = io.load_mesh(fits / a1 / "mesh.ply")
        oracle = io.load_mesh(fits / a2 / "mesh.ply")
        rows.append(
            {"identity": a1, "expression_from": b2, "truth": a2}
            | {
                k: chamfer(folder, a2, m, ecfg)["face"]
                for k, m in (("transfer", mesh), ("no_transfer", no), ("oracle", oracle))
            }
        )
    return rows


def gap_closed(rows: list[dict]) -> dict:
    """Means of the transfer rows and the share of the no transfer - oracle gap the transfer
    closes, (no_transfer - transfer) / (no_transfer - oracle) on the means (None if no rows
    or no gap)."""
    if not rows:
        return {"n": 0, "transfer": None, "no_transfer": None, "oracle": None, "gap_closed": None}
    m = {k: float(np.mean([r[k] for r in rows])) for k in ("transfer", "no_transfer", "oracle")}
    gap = m["no_transfer"] - m["oracle"]
    share = (m["no_transfer"] - m["transfer"]) / gap if gap > 0 else None
    return {"n": len(rows), **m, "gap_closed": share}


def identity_spread(proj, fits: Path, ckpt) -> dict:
    """Distances between the fitted geo_id codes of one person's scans vs different people's."""
    sheet = proj["sheet"].loc[proj["test"]]
    ids = {
        s: ckpt.latents.split_geo(io.load_torch(fits / s / "latents.pt")["z_geo"])["geo_id"]
        for s in proj["test"]
    }
    within, between = [], []
    for i, a in enumerate(proj["test"]):
        for b in proj["test"][i + 1 :]:
            d = float((ids[a] - ids[b]).norm())
            (within if sheet.loc[a, "subject"] == sheet.loc[b, "subject"] else between).append(d)
    w = float(np.mean(within)) if within else None
    b = float(np.mean(between)) if between else None
    return {"within_mean": w, "between_mean": b, "ratio": w / b if w and b else None}

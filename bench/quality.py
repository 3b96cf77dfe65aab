"""Model quality on real-derived heads with exact truth: the whole workflow on ICT-FaceKit heads.

Usage: .venv/bin/python bench/quality.py [--size tiny|demo] [--config config/config.yaml]
       [--out DIR] [--cores 2] [--job-threads 0] [--seed 0] [--data ../shared/data/ict-facekit]

Builds a train/test set from the ICT-FaceKit model (read from ``--data`` at run time, never
copied into the repository; see ``i3dmm.synthetic.ict``): ``demo`` = 12 training identities x
3 expressions (neutral, mouth_open, smile), 3 unseen identities x 2 unseen expressions
(surprise, pucker); ``tiny`` = 3 x 2 and 1 x 2 with the networks and budgets of
``tests/tiny.yaml``. Bald heads (the skin part), smooth procedural vertex colours, random rigid
poses, mm. Writes the raw scans (PLY + landmarks JSON + sheet) and the truth files under
``DIR/ict``, a config (``--config`` with ``scans`` and the truth folders pointed there) under
``DIR/config``, runs ``snakemake align_all`` and then the reconstruction table, the renders and
the correspondence table, and prints (and writes to ``DIR/quality.json`` / ``quality.md``):
full-head and face Chamfer (mm) of the i3DMM fit, the mean shape and the nearest training scan;
dense correspondence on the face (median / mean mm) of the i3DMM fits against the exact vertex
correspondence and of the rigid nearest point after the alignment; the wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import yaml

from i3dmm import io
from i3dmm.synthetic.ict import IctSetConfig, skin_model, write_ict_set

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "ict-facekit"
DEMO_CONFIG = ROOT / "config" / "config.yaml"
SIZES = {
    "demo": IctSetConfig(),
    "tiny": IctSetConfig(
        n_train=3,
        n_test=1,
        train_expressions=("neutral", "mouth_open"),
        test_expressions=("surprise", "pucker"),
    ),  # fmt: skip
}
TARGETS = ["results/tables/reconstruction.csv", "results/tables/correspondence.csv"]


def load_model(folder: Path):
    """The ICT-FaceKit skin model from ``folder`` (ict_model.npz + generic_neutral_mesh.obj)."""
    arrays = io.read_npz(folder / "ict_model.npz")
    return skin_model(arrays, (folder / "generic_neutral_mesh.obj").read_text())


def merge(base: dict, over: dict) -> dict:
    """``over`` merged into ``base`` section by section (nested dicts merged, rest replaced)."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def project_config(config: Path, size: str) -> dict:
    """The run's config: config/config.yaml with ``config`` merged over it (an overlay such as
    config/cpu.yaml, or a complete file), + tests/tiny.yaml for ``tiny``; scans and truth in
    ict/."""
    cfg = merge(yaml.safe_load(DEMO_CONFIG.read_text()), yaml.safe_load(config.read_text()))
    if size == "tiny":
        tiny = yaml.safe_load((ROOT / "tests" / "tiny.yaml").read_text())
        cfg = merge(cfg, {k: v for k, v in tiny.items() if k != "synth"})
    cfg["scans"] = "ict/scans.tsv"
    cfg = merge(cfg, {"evaluate": {"truth": "ict/truth"}, "apps": {"truth": "ict/truth"}})
    return cfg


#: Rules that use several threads (--job-threads sets them).
THREADED_RULES = ("train", "sample", "fit", "extract_fit", "extract_mean")


def snakemake(folder: Path, cores: int, job_threads: int, *targets: str) -> float:
    """Run the workflow on ``folder``; returns the wall time (s). Raises on failure.
    ``job_threads`` > 0 caps the threads of every multi-threaded job (on a machine shared with
    other jobs, one thread per job avoids the stalls of oversubscribed thread pools)."""
    cmd = [sys.executable, "-m", "snakemake", "--workflow-profile",
           str(ROOT / "workflow/profiles/default"), "--cores", str(cores),
           "-s", str(ROOT / "workflow/Snakefile"), "-d", str(folder), *targets]  # fmt: skip
    if job_threads > 0:
        cmd += ["--set-threads", *[f"{r}={job_threads}" for r in THREADED_RULES]]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    log = folder / "bench_snakemake.log"
    with open(log, "a") as fh:
        res = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=folder, env=env)
    if res.returncode != 0:
        raise SystemExit(f"snakemake {' '.join(targets)} failed, see {log}")
    return time.perf_counter() - t0


def scores(folder: Path) -> dict:
    """Means over the test scans from the workflow's tables (mm)."""
    rec = pd.read_csv(folder / "results/tables/reconstruction.csv")
    chamfer = rec.groupby(["method", "region"])["chamfer_mm"].mean()
    corr = io.read_json(folder / "results/apps/correspondence/summary.json")
    return {
        "chamfer_mm": {f"{m}/{r}": float(v) for (m, r), v in chamfer.items()},
        "correspondence_mm": {
            "i3dmm": {k: corr["cross"][k] for k in ("median", "mean", "n")},
            "rigid_nearest": {k: corr["no_deformation"][k] for k in ("median", "mean", "n")},
        },
        "test_scans": sorted(set(rec["scan"])),
    }


def rule_seconds(folder: Path) -> dict[str, dict[str, float]]:
    """Wall and CPU seconds per rule folder of ``benchmarks/`` (summed over its jobs)."""
    out: dict[str, dict[str, float]] = {}
    for path in sorted((folder / "benchmarks").rglob("*.tsv")):
        rel = path.relative_to(folder / "benchmarks")
        key = "/".join(rel.parts[:2]) if rel.parts[0] == "apps" else rel.parts[0]
        key = key.removesuffix(".tsv")
        t = io.read_table(path)
        acc = out.setdefault(key, {"s": 0.0, "cpu_s": 0.0, "jobs": 0})
        acc["s"] += float(t["s"].iloc[-1])
        acc["cpu_s"] += float(t["cpu_time"].iloc[-1])
        acc["jobs"] += 1
    return out


def table(res: dict) -> str:
    """The scores as a Markdown table."""
    c, k = res["chamfer_mm"], res["correspondence_mm"]

    def cell(m, r):
        return f"{c[f'{m}/{r}']:.2f}" if f"{m}/{r}" in c else "-"

    i, b = k["i3dmm"], k["rigid_nearest"]
    return "\n".join([
        "| | i3DMM fit | mean shape | nearest training scan |",
        "|---|---|---|---|",
        *[f"| {name} Chamfer (mm) | {cell('i3dmm', r)} | {cell('mean', r)} | {cell('nearest', r)} |"
          for name, r in (("full head", "full"), ("face", "face"))],
        f"| dense correspondence, face, median / mean (mm) | {i['median']:.2f} / {i['mean']:.2f}"
        f" | - | rigid nearest point after the alignment: {b['median']:.2f} / {b['mean']:.2f} |",
    ])  # fmt: skip


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", choices=sorted(SIZES), default="demo")
    p.add_argument("--config", type=Path, default=DEMO_CONFIG)
    p.add_argument(
        "--out", type=Path, default=None, help="project folder (default results/quality-SIZE)"
    )
    p.add_argument("--data", type=Path, default=DATA)
    p.add_argument("--cores", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--job-threads", type=int, default=0, help="threads per job (0: the rules')")
    a = p.parse_args(argv)
    if not (a.data / "ict_model.npz").exists():
        raise SystemExit(f"ICT-FaceKit data not found in {a.data}")
    out = (a.out or ROOT / "results" / f"quality-{a.size}").resolve()
    t0 = time.perf_counter()
    set_cfg = SIZES[a.size]
    set_cfg = IctSetConfig(**{**set_cfg.__dict__, "seed": a.seed})
    if not (out / "ict" / "scans.tsv").exists():
        write_ict_set(load_model(a.data), set_cfg, out / "ict")
    io.write_text(
        out / "config" / "config.yaml",
        yaml.safe_dump(project_config(a.config, a.size), sort_keys=False),
    )
    t_build = time.perf_counter() - t0
    t_align = snakemake(out, a.cores, a.job_threads, "align_all")
    renders = [
        f"results/renders/{s}.png"
        for s in io.read_sheet(out / "ict/scans.tsv").query("split == 'test'")["scan"]
    ]
    t_main = snakemake(out, a.cores, a.job_threads, *TARGETS, *renders)
    res = scores(out)
    res["rule_seconds"] = rule_seconds(out)
    res |= {"size": a.size, "config": str(a.config), "seed": a.seed, "folder": str(out),
            "cores": a.cores, "job_threads": a.job_threads,
            "wall_s": {"build_set": t_build, "align_all": t_align, "workflow": t_main,
                       "total": time.perf_counter() - t0}}  # fmt: skip
    md = table(res)
    w = res["wall_s"]
    load = os.getloadavg()[0]
    md += (f"\n\nWall time: {w['total'] / 60:.1f} min (set {w['build_set']:.0f} s, align_all "
           f"{w['align_all']:.0f} s, workflow {w['workflow'] / 60:.1f} min); load average at the "
           f"end {load:.1f}; test scans: {', '.join(res['test_scans'])}.")  # fmt: skip
    io.write_json(out / "quality.json", res)
    io.write_text(out / "quality.md", md + "\n")
    print(md)
    print(json.dumps(res["wall_s"]))
    print(json.dumps({k: round(v["s"]) for k, v in res["rule_seconds"].items()}))
    return res


if __name__ == "__main__":
    main()

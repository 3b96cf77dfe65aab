"""The application jobs as Snakemake runs them: job seconds per application rule.

Usage: .venv/bin/python bench/apps_jobs.py --project DIR [--cores 1]

In a finished project (e.g. a copy of a finished demo: its application outputs are rewritten),
forces every application job of `snakemake apps` with this checkout's workflow and library
(``-s``, PYTHONPATH) and prints each job's wall and CPU seconds from Snakemake's own
``benchmarks/apps/`` files (Python start, imports, model load, fits, extractions, renders) and
their sum. Two checkouts compared side by side on one machine: run one copy of the project per
checkout at the same time with ``--cores 1`` each.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The rules behind `snakemake apps`.
RULES = (
    "apps_texture_transfer",
    "apps_correspondence",
    "apps_annotation",
    "apps_components",
    "apps_edit",
    "apps_sample",
    "apps_completion",
    "apps_completion_figure",
)


def job_times(project: Path) -> dict[str, tuple[float, float]]:
    """benchmarks/apps/**.tsv -> {job: (wall s, CPU s)}."""
    out = {}
    for path in sorted((project / "benchmarks/apps").rglob("*.tsv")):
        header, values = path.read_text().splitlines()[:2]
        row = dict(zip(header.split("\t"), values.split("\t"), strict=True))
        job = str(path.relative_to(project / "benchmarks/apps"))[: -len(".tsv")]
        out[job] = (float(row["s"]), float(row["cpu_time"]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--project", type=Path, required=True)
    parser.add_argument("--cores", type=int, default=1)
    args = parser.parse_args()
    project = args.project.resolve()
    shutil.rmtree(project / "benchmarks/apps", ignore_errors=True)
    cmd = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "workflow/Snakefile")]
    cmd += ["-d", str(project), "--cores", str(args.cores), "--rerun-triggers", "mtime"]
    cmd += ["--forcerun", *RULES, "--allowed-rules", *RULES, "apps", "--", "apps"]
    t0 = time.perf_counter()
    run = subprocess.run(cmd, cwd=project, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                         capture_output=True, text=True)  # fmt: skip
    if run.returncode:
        raise SystemExit(run.stdout[-5000:] + run.stderr[-5000:])
    wall = time.perf_counter() - t0
    times = job_times(project)
    print("| job | wall s | CPU s |\n|---|---|---|")
    for job, (s, cpu) in times.items():
        print(f"| {job} | {s:.1f} | {cpu:.1f} |")
    total, cpu = (sum(t[k] for t in times.values()) for k in (0, 1))
    print(f"| **total ({len(times)} jobs)** | **{total:.1f}** | **{cpu:.1f}** |")
    print(f"snakemake invocation {wall:.0f} s")


if __name__ == "__main__":
    main()

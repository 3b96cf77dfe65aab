"""One ``sample`` job as Snakemake runs it: samples per second of job time, process start included.

Usage: .venv/bin/python bench/sample_job.py --project DIR [--scan SCAN] [--repeats 5]

In a project whose ``results/preprocessed/<scan>/`` exist (e.g. a copy of a finished demo; the
job's output is rewritten), runs ``python -m snakemake --forcerun sample --allowed-rules sample``
for one scan's ``results/samples/<scan>.npz`` --repeats times, with this checkout's workflow
and library (``-s``, PYTHONPATH), and reads the job's time from Snakemake's own
``benchmarks/sample/<scan>.tsv`` (the job's wall time: Python start, Snakemake's script
preamble, imports, reading, sampling, writing). Prints each run's job seconds and samples/s and
the median; also the library's own sampling time from the job's log.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def run_job(project: Path, scan: str) -> tuple[float, float, float, int]:
    """(job seconds from the benchmark file, library sampling seconds from the log, seconds of
    the whole Snakemake invocation, samples written)."""
    target = f"results/samples/{scan}.npz"
    cmd = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "workflow/Snakefile")]
    cmd += ["-d", str(project), "--cores", "2", "--forcerun", "sample"]
    cmd += ["--allowed-rules", "sample", "--rerun-triggers", "mtime", "--", target]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=project, env=env, capture_output=True, text=True)
    if out.returncode:
        raise SystemExit(out.stdout + out.stderr)
    total = time.perf_counter() - t0
    bench = (project / f"benchmarks/sample/{scan}.tsv").read_text().splitlines()
    seconds = float(bench[1].split("\t")[0])
    log = (project / f"logs/sample/{scan}.log").read_text()
    lib = re.findall(r"'seconds': ([0-9.e+-]+)", log)
    with np.load(project / target) as d:
        count = len(d["sdf"])
    return seconds, float(lib[-1]) if lib else float("nan"), total, count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--project", type=Path, required=True)
    parser.add_argument("--scan", default=None)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    project = args.project.resolve()
    scan = args.scan or sorted(p.name for p in (project / "results/preprocessed").iterdir())[0]
    rates = []
    for k in range(args.repeats):
        seconds, lib, total, count = run_job(project, scan)
        rates.append(count / seconds)
        print(
            f"run {k + 1}: {count} samples, job {seconds:.2f} s = {count / seconds:,.0f} "
            f"samples/s (library call {lib:.2f} s; snakemake invocation {total:.1f} s)"
        )
    print(f"{scan}: median {statistics.median(rates):,.0f} samples/s per job, "
          f"range {min(rates):,.0f}-{max(rates):,.0f}")  # fmt: skip


if __name__ == "__main__":
    main()

"""Running the workflow by subprocess in a throw-away project directory (shared by tests)."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from tests.support import ROOT


def copy_project(tmp: Path, scans: str | None = None) -> Path:
    """Copy config/, workflow/ and i3dmm/ into ``tmp``; point ``scans`` at ``scans``.

    The copies keep edits of the checkout made while a test runs (rules list library files as
    inputs) from changing the planned jobs.
    """
    ignore = shutil.ignore_patterns("__pycache__", ".snakemake")
    for name in ("config", "workflow", "i3dmm"):
        shutil.copytree(ROOT / name, tmp / name, ignore=ignore)
    shutil.copy(ROOT / "environment.yml", tmp / "environment.yml")
    if scans is not None:
        cfg = (tmp / "config" / "config.yaml").read_text()
        cfg = re.sub(r"(?m)^scans: .*$", f"scans: {scans}", cfg)
        (tmp / "config" / "config.yaml").write_text(cfg)
    return tmp


def snakemake(tmp: Path, *args, check: bool = True, cores: int = 2):
    """Run ``python -m snakemake`` on the copied workflow in ``tmp``."""
    snakefile = tmp / "workflow" / "Snakefile"
    cmd = [sys.executable, "-m", "snakemake", "-s", str(snakefile), "-d", str(tmp)]
    cmd += ["--cores", str(cores), *args]
    env = dict(os.environ, PYTHONPATH=str(tmp))
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp, env=env)
    if check and out.returncode != 0:
        raise AssertionError(out.stdout + out.stderr)
    return out


def planned_jobs(tmp: Path, *targets: str) -> dict[str, int]:
    """Rule -> job count of a dry run (empty when there is nothing to do)."""
    out = snakemake(tmp, "-n", *targets)
    jobs = {}
    for line in (out.stdout + out.stderr).splitlines():
        m = re.match(r"^\s*(\w+)\s+(\d+)\s*$", line)
        if m and m.group(1) not in ("total", "job", "count"):
            jobs[m.group(1)] = int(m.group(2))
    return jobs

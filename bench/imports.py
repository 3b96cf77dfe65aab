"""Import time of each workflow script's imports (the start-up every job of its rule pays).

Usage: .venv/bin/python bench/imports.py [script ...] [--repeats 3] [--top 4]

For each ``workflow/scripts/<name>.py`` (default: all) the script's top-level import statements
run in a fresh ``python -X importtime`` process; prints the best wall time of --repeats runs
(process start included), the total import time and the heaviest top-level packages (own time of
their modules) of the best run. A bare ``python -c pass`` and Snakemake's script preamble
(``import snakemake.script``) are measured the same way for reference. Imports that a
library call makes later, inside its functions, are not counted here (the job pays them only
where it needs them).
"""

from __future__ import annotations

import argparse
import ast
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def import_lines(script: Path) -> str:
    """The script's top-level ``import`` / ``from ... import`` statements, as source."""
    tree = ast.parse(script.read_text())
    nodes = [n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom)]
    return "\n".join(ast.unparse(n) for n in nodes) or "pass"


def measure(code: str) -> tuple[float, dict[str, float]]:
    """Wall seconds of ``python -X importtime -c code`` and the import seconds per top-level
    package (the sum of its modules' own times, so a package is charged for what it imports
    itself, not for the packages it pulls in)."""
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
    )
    wall = time.perf_counter() - t0
    top: dict[str, float] = {}
    for line in out.stderr.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        own, _, name = line.split("|")
        own = own.removeprefix("import time:").strip()
        if not own.isdigit():
            continue
        pkg = name.strip().split(".")[0]
        top[pkg] = top.get(pkg, 0.0) + int(own) / 1e6
    return wall, top


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("scripts", nargs="*")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--top", type=int, default=4)
    args = parser.parse_args()
    names = args.scripts or sorted(p.stem for p in (ROOT / "workflow/scripts").glob("*.py"))
    cases = [("(python -c pass)", "pass"), ("(snakemake preamble)", "import snakemake.script")]
    cases += [(n, import_lines(ROOT / "workflow/scripts" / f"{n}.py")) for n in names]
    print(f"{'script':28s} {'wall s':>7s} {'import s':>8s}  heaviest packages (s)")
    for name, code in cases:
        runs = [measure(code) for _ in range(args.repeats)]
        wall, top = min(runs, key=lambda r: r[0])
        heavy = sorted(top.items(), key=lambda kv: -kv[1])[: args.top]
        listed = ", ".join(f"{k} {v:.2f}" for k, v in heavy)
        print(f"{name:28s} {wall:7.2f} {sum(top.values()):8.2f}  {listed}")


if __name__ == "__main__":
    main()

"""What the quality benchmark's training heads can express: the best affine combination.

Usage: .venv/bin/python bench/span.py [--data ../shared/data/ict-facekit] [--seed 0]

For every held-out head of the ``bench/quality.py`` demo set, the affine combination of the
training heads (weights summing to 1, least squares over all vertices, exact correspondence,
the true pose: no alignment error) closest to it, scored with the workflow's own metric
(``i3dmm.evaluate.metrics.mesh_metrics``: Chamfer in mm, full skin surface and face region).
A model that interpolates its training heads cannot do better than this without extrapolating,
so it is a floor under the benchmark's reconstruction numbers at this training-set size. The
second row uses all 100 identity modes of the model with the training expressions (what more
training identities would give); the third the 36 training heads plus the test expressions on the
mean identity (what more training expressions would give, the identities kept at 12).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from quality import DATA, SIZES, load_model  # noqa: E402

from i3dmm.evaluate.metrics import EvaluateConfig, mesh_metrics  # noqa: E402
from i3dmm.synthetic.ict import (  # noqa: E402
    FACE_LANDMARK_IDS,
    LEFT_EAR_IDS,
    RIGHT_EAR_IDS,
    IctSetConfig,
    head_vertices,
    set_specs,
)

LANDMARK_IDS = list(FACE_LANDMARK_IDS + LEFT_EAR_IDS + RIGHT_EAR_IDS)


def heads(model, cfg: IctSetConfig) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Canonical (unposed) vertices (V, 3) mm of every scan of the set, and its split."""
    verts, split = {}, {}
    for spec in set_specs(cfg).to_dict("records"):
        rng = np.random.default_rng([cfg.seed, 1, spec["index"]])
        weights = rng.normal(0.0, cfg.id_std, cfg.id_modes)
        verts[spec["scan"]] = head_vertices(model, weights, spec["expression"])
        split[spec["scan"]] = spec["split"]
    return verts, split


def affine_fit(basis: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Least-squares affine combination of ``basis`` (K, V, 3) closest to ``target`` (V, 3)."""
    x0 = basis[0].reshape(-1)
    d = (basis[1:].reshape(len(basis) - 1, -1) - x0).T
    w, *_ = np.linalg.lstsq(d, target.reshape(-1) - x0, rcond=None)
    return (x0 + d @ w).reshape(target.shape)


def score(model, fit: np.ndarray, truth: np.ndarray, cfg: EvaluateConfig) -> dict[str, float]:
    """Full / face Chamfer (mm) of ``fit`` against ``truth`` (both (V, 3) mm, model faces)."""
    rows = mesh_metrics(
        (truth, model.faces, None), (fit, model.faces, None), truth[LANDMARK_IDS], 1.0, cfg
    )
    return {r["region"]: r["chamfer_mm"] for r in rows}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DATA)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    model = load_model(a.data)
    cfg = IctSetConfig(**{**SIZES["demo"].__dict__, "seed": a.seed})
    verts, split = heads(model, cfg)
    train = np.stack([v for s, v in verts.items() if split[s] == "train"])
    ecfg = EvaluateConfig()
    expr = [head_vertices(model, np.zeros(cfg.id_modes), e) for e in cfg.train_expressions]
    modes = model.id_modes[: cfg.id_modes] * 10.0  # cm -> mm, as head_vertices
    rich = np.concatenate([np.stack(expr), expr[0][None] + modes * 3.0])
    test_expr = [head_vertices(model, np.zeros(cfg.id_modes), e) for e in cfg.test_expressions]
    more_expr = np.concatenate([train, np.stack(test_expr)])
    out = {"training heads": [], "all identity modes": [], "training heads + test expressions": []}
    for s, v in verts.items():
        if split[s] == "test":
            out["training heads"].append(score(model, affine_fit(train, v), v, ecfg))
            out["all identity modes"].append(score(model, affine_fit(rich, v), v, ecfg))
            out["training heads + test expressions"].append(
                score(model, affine_fit(more_expr, v), v, ecfg)
            )
    print("| affine span of | full Chamfer (mm) | face Chamfer (mm) |\n|---|---|---|")
    for name, rows in out.items():
        full = np.mean([r["full"] for r in rows])
        face = np.mean([r["face"] for r in rows])
        print(f"| {name} ({len(rows)} test heads) | {full:.2f} | {face:.2f} |")
    return out


if __name__ == "__main__":
    main()

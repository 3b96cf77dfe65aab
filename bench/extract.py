"""Coarse-to-fine vs dense marching-cubes grid: time, SDF evaluations, mesh difference.

    .venv/bin/python bench/extract.py [--resolution 256] [--coarse 32]
        [--model results/model/model.pt [--device cuda]]

Without ``--model`` the SDF is an analytic head-like shape (an ellipsoid skull smoothly
joined to a nose and two ear discs), clipped at +-``--clamp`` as a network trained on clamped
SDFs sees it; with ``--model``, the trained model at its mean training codes.
Prints one line per method and the Chamfer distance between the two meshes in voxels
(target: < 0.1 voxel and >= 5x fewer evaluations / less time at 256^3).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from i3dmm.geometry.nearest import nearest
from i3dmm.inference.extract import ExtractConfig, extract_mesh


def _ellipsoid(p, c, r):
    q = (p - c) / r
    k0 = np.linalg.norm(q, axis=1)
    k1 = np.linalg.norm(q / r, axis=1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)


def _smooth_min(a, b, k):
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def head_sdf(p: np.ndarray) -> np.ndarray:
    """Analytic head-like SDF (model-frame size: fits [-1, 1]^3), (M, 3) -> (M,)."""
    d = _ellipsoid(p, np.array([0.0, 0.05, 0.0]), np.array([0.55, 0.7, 0.62]))
    d = _smooth_min(
        d, _ellipsoid(p, np.array([0.0, -0.05, 0.62]), np.array([0.08, 0.15, 0.1])), 0.05
    )
    for side in (-1.0, 1.0):
        ear = _ellipsoid(p, np.array([0.55 * side, 0.0, 0.0]), np.array([0.04, 0.15, 0.09]))
        d = _smooth_min(d, ear, 0.04)
    return d.astype(np.float32)


def model_sdf(path: str, device: str):
    from i3dmm.inference.extract import model_fns
    from i3dmm.model.checkpoint import load_checkpoint

    ckpt = load_checkpoint(path, device)
    z_geo, z_col = ckpt.mean_codes()
    sdf_fn, _ = model_fns(ckpt.model, z_geo, z_col, device=device)
    return sdf_fn


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--coarse", type=int, default=32)
    parser.add_argument("--band", type=float, default=1.5)
    parser.add_argument(
        "--clamp",
        type=float,
        default=0.1,
        help="SDF clamp: the analytic SDF is clipped to +-clamp like a trained network (0: exact)",
    )
    parser.add_argument("--batch", type=int, default=262144)
    parser.add_argument("--model", help="model.pt: use the trained model at the mean codes")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    if args.model:
        sdf = model_sdf(args.model, args.device)
    elif args.clamp > 0:

        def sdf(p):
            return np.clip(head_sdf(p), -args.clamp, args.clamp)

    else:
        sdf = head_sdf
    cfg = ExtractConfig(
        resolution=args.resolution,
        coarse_resolution=args.coarse,
        band=args.band,
        sdf_clamp=args.clamp,
        batch_points=args.batch,
    )
    out = {}
    for dense in (False, True):
        t0 = time.perf_counter()
        verts, faces, stats = extract_mesh(sdf, cfg, dense=dense)
        sec = time.perf_counter() - t0
        name = "dense" if dense else "coarse-to-fine"
        out[name] = (verts, sec, stats)
        print(
            f"{name:15s} R={args.resolution} time {sec:8.2f} s"
            f"  evaluations {stats.evaluations:>10d}  calls {stats.calls:>5d}"
            f"  vertices {len(verts)}  faces {len(faces)}"
        )
    (vs, ts, ss), (vd, td, sd) = out["coarse-to-fine"], out["dense"]
    voxel = 2.0 * cfg.bound / cfg.resolution
    d1, _ = nearest(vd, vs)
    d2, _ = nearest(vs, vd)
    print(
        f"speed-up {td / ts:.1f}x time, {sd.evaluations / ss.evaluations:.1f}x evaluations; "
        f"Chamfer(dense, coarse-to-fine) = {0.5 * (d1.mean() + d2.mean()) / voxel:.2e} voxel, "
        f"max {max(d1.max(), d2.max()) / voxel:.2e} voxel"
    )


if __name__ == "__main__":
    main()

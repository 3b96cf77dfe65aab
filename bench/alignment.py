"""Alignment accuracy of a finished demo run against the generator's truth, and the alignment's
time and accuracy on large generated training sets.

Usage: .venv/bin/python bench/alignment.py [--results results] [--config config/config.yaml]
       [--recompute 0 8]
Reads results/{landmarks,cropped,align} and results/synth/truth; prints the lifting error, the
same-head relative pose errors (neutral training pairs), and the different-head errors against
the same method run on the true landmarks (same crops) and against the generator's frame; with
--recompute also those of the training scans' alignment recomputed from the run's lifted
landmarks and crops (library call, as the workflow's align step makes it) with each
``refine_neighbours`` value.

       .venv/bin/python bench/alignment.py --generated 50 200 1000 [--neighbours 0 8]
       [--dense-max 200] [--cache /tmp/alignment-bench]
Generator scans (the demo's settings, more subjects; each scan's noisy bust surface in a random
pose, its true landmarks plus 0.4 mm Gaussian noise per coordinate, about the demo's lifting
error): times ``align_scans`` (landmark synchronisation, ICP over the pair graph of each
``refine_neighbours`` value, re-synchronisation; 0 = every pair, only up to --dense-max scans;
wall and CPU seconds, the latter less sensitive to a shared machine's load) and prints the
same-head and different-head errors against the generator's frame. The generated inputs
(landmarks and face patches, ~0.6 s per scan to make) are cached.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import time
from pathlib import Path

import numpy as np

from i3dmm import io
from i3dmm.config import load_yaml
from i3dmm.contract import UNITS_TO_MM
from i3dmm.preprocess.align import AlignConfig, align_scans, relative_error
from i3dmm.preprocess.icp import rigid_face_patch
from i3dmm.preprocess.steps import read_lifted
from i3dmm.settings import stage_configs


def truth(root: Path, scan: str):
    """(16, 3) true landmarks (raw mm, NaN rows), (4, 4) raw mm -> canonical mm, mm per unit."""
    t = io.read_json(root / "synth/truth" / f"{scan}.json")
    unit = UNITS_TO_MM[t["units"]]
    lm = (
        np.array(
            [[np.nan] * 3 if r is None or r[0] is None else r for r in t["landmarks_3d"]], float
        )
        * unit
    )
    pose = np.diag([unit] * 3 + [1.0]) @ np.array(t["pose"], dtype=float)
    return lm, np.linalg.inv(pose), unit


def report(name: str, errors: list, deg: float, mm: float) -> None:
    e = np.array(errors)
    ok = 100 * np.mean((e[:, 0] < deg) & (e[:, 1] < mm))
    print(
        f"{name} ({len(e)} pairs): median {np.median(e[:, 0]):.2f} deg / "
        f"{np.median(e[:, 1]):.2f} mm, max {e[:, 0].max():.2f} deg / {e[:, 1].max():.2f} mm; "
        f"{ok:.1f}% within {deg} deg and {mm} mm"
    )


def generated_set(n: int, cfg: AlignConfig, cache: Path) -> dict:
    """n generated training scans (subjects of 6-7 scans, in order): raw-frame landmarks
    (n, 16, 3) with noise, face patches, true raw -> canonical transforms (n, 4, 4),
    subjects and expressions (cached npz)."""
    from i3dmm.preprocess.icp import FacePatch
    from i3dmm.synthetic.dataset_spec import dataset_specs
    from i3dmm.synthetic.defects import vertex_normals
    from i3dmm.synthetic.scan import random_pose, scan_surface
    from i3dmm.synthetic.settings import SynthConfig
    from i3dmm.synthetic.surface import surface_points
    from i3dmm.synthetic.template import build_template

    path = cache / f"generated-{n}.npz"
    larger = sorted(cache.glob("generated-*.npz"), key=lambda p: int(p.stem.split("-")[1]))
    larger = [p for p in larger if int(p.stem.split("-")[1]) >= n]
    if larger:  # the first n scans of a larger set are the same scans
        path = larger[0]
    else:
        scfg = SynthConfig(n_train_subjects=n // 6 + 1, n_test_subjects=0)
        specs = dataset_specs(scfg)[:n]
        tpl = build_template()
        lu, lv = tpl.landmark_uv[:, 0], tpl.landmark_uv[:, 1]
        rec = {k: [] for k in ("faces", "pose", "offsets", "points", "normals")}
        for index, spec in enumerate(specs):
            rng = np.random.default_rng([scfg.seed, 1, index])
            tilt = float(rng.uniform(*scfg.head_tilt_deg))
            mesh, clumps = scan_surface(scfg, tpl, spec, tilt, rng)
            sp, expr, hair = spec.subject_params, spec.expression, spec.hairstyle
            lm = surface_points(tpl, sp, expr, hair, lu, lv, None, clumps, tilt)
            if hair == "long":
                lm[8:] = np.nan
            _, _, R, t = random_pose(scfg, "mm", rng)
            lm_raw = lm @ R.T + t + rng.normal(0.0, 0.4, lm.shape)
            X = mesh.X @ R.T + t
            patch = rigid_face_patch(X, vertex_normals(X, mesh.faces), lm_raw[:8], cfg)
            rec["faces"].append(lm_raw)
            rec["pose"].append(np.linalg.inv(np.block([[R, t[:, None]], [np.zeros((1, 3)), 1]])))
            rec["offsets"].append(len(patch.points))
            rec["points"].append(patch.points)
            rec["normals"].append(patch.normals)
        cache.mkdir(parents=True, exist_ok=True)
        io.write_npz(
            path,
            faces=np.stack(rec["faces"]),
            pose=np.stack(rec["pose"]),
            offsets=np.concatenate([[0], np.cumsum(rec["offsets"])]),
            points=np.concatenate(rec["points"]),
            normals=np.concatenate(rec["normals"]),
            subject=np.array([s.subject for s in specs]),
            expression=np.array([s.expression for s in specs]),
        )
    d = first_scans(io.read_npz(path), n, patches=False)
    o = d["offsets"]
    d["patches"] = [
        FacePatch(d["points"][a:b], d["normals"][a:b]) for a, b in zip(o[:-1], o[1:], strict=True)
    ]
    return d


def first_scans(d: dict, n: int, patches: bool = True) -> dict:
    """The first n scans of a generated set (the same scans as a set of n made alone)."""
    if not patches:  # the arrays as stored: patches by offsets into points and normals
        end = d["offsets"][n]
        keep = {k: d[k][:n] for k in ("faces", "pose", "subject", "expression")}
        rows = {k: d[k][:end] for k in ("points", "normals")}
        return keep | rows | {"offsets": d["offsets"][: n + 1]}
    keep = ("faces", "pose", "subject", "expression", "patches")
    return {k: d[k][:n] for k in keep}


def bench_generated(args, cfg: AlignConfig) -> None:
    """Time and accuracy of ``align_scans`` on generated sets (see the module docstring)."""
    t0 = time.perf_counter()
    full = generated_set(max(args.generated), cfg, args.cache)
    print(f"inputs of {max(args.generated)} scans: {time.perf_counter() - t0:.1f} s")
    for n in args.generated:
        d = first_scans(full, n)
        print(f"{n} scans:")
        subject, expression = d["subject"], d["expression"]
        pairs = list(itertools.combinations(range(n), 2))
        same = [(a, b) for a, b in pairs if subject[a] == subject[b]]
        same = [(a, b) for a, b in same if expression[a] == expression[b] == "neutral"]
        rng = np.random.default_rng(0)
        other = [pairs[k] for k in rng.permutation(len(pairs))[:5000]]
        other = [(a, b) for a, b in other if subject[a] != subject[b]]
        for k in args.neighbours:
            if k == 0 and n > args.dense_max:
                continue
            kcfg = dataclasses.replace(cfg, refine_neighbours=k)
            t0, c0 = time.perf_counter(), time.process_time()
            A = align_scans(d["faces"], d["patches"], kcfg).transforms
            seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
            print(f"  refine_neighbours {k}: align_scans {seconds:.1f} s wall, {cpu:.1f} s CPU")
            report("    same head, two poses", _errors(A, d, same), 0.5, 1.0)
            report("    different heads vs the generator's frame", _errors(A, d, other), 1.0, 2.0)


def _errors(A: np.ndarray, d: dict, pairs: list) -> list:
    """Gauge-free errors of transforms A against the generated truth, at scan a's face."""
    B, faces = d["pose"], d["faces"]
    return [relative_error(A[a], A[b], B[a], B[b], at=faces[a][:8].mean(axis=0)) for a, b in pairs]


def bench_demo(args, cfg: AlignConfig) -> None:
    """Accuracy of a finished demo run (see the module docstring)."""
    root = args.results
    sheet = io.read_sheet(root / "synth/scans.tsv")
    true = {s: truth(root, s) for s in sheet.index}
    lifted = {s: read_lifted(s, root / f"landmarks/{s}.json")[0] for s in true}
    err = np.linalg.norm(np.concatenate([lifted[s][:8] - true[s][0][:8] for s in true]), axis=1)
    print(f"lifting: median {np.median(err):.2f} mm, p90 {np.percentile(err, 90):.2f} mm")
    train = [s for s in sheet.index if sheet.loc[s, "split"] == "train"]
    meshes = {s: io.load_mesh(root / f"cropped/{s}.ply") for s in train}

    def align(lm: dict, kcfg: AlignConfig) -> dict:  # raw mm -> canonical mm, training scans
        patches = None
        if kcfg.refine != "none":
            patches = [
                rigid_face_patch(m.vertices * true[s][2], m.vertex_normals, lm[s][:8], kcfg)
                for s, m in meshes.items()
            ]
        faces = np.stack([lm[s] for s in train])
        return dict(zip(train, align_scans(faces, patches, kcfg).transforms, strict=True))

    runs = [("the run's records", cfg, None)]
    runs += [(f"recomputed, refine_neighbours {k}", cfg, k) for k in args.recompute]
    for name, kcfg, k in runs:
        if k is None:  # the workflow's records: raw units -> canonical mm
            ours = {
                s: np.array(io.read_json(root / f"align/{s}.json")["matrix"])
                @ np.diag([1 / true[s][2]] * 3 + [1])
                for s in train
            }
        else:
            kcfg = dataclasses.replace(cfg, refine_neighbours=k)
            t0 = time.perf_counter()
            ours = align(lifted, kcfg)
            name += f" ({time.perf_counter() - t0:.1f} s)"
        print(f"{name}:")
        # the same method on the true landmarks (patches cut with them from the same crops)
        ideal = align({s: true[s][0] for s in train}, kcfg)
        _demo_report(sheet, train, true, ours, ideal)


def _demo_report(sheet, train: list, true: dict, ours: dict, ideal: dict) -> None:
    """Same-head (neutral pairs) and different-head errors of one alignment of the demo."""

    def error(a, b, A, B):  # gauge-free, translation measured at scan a's face
        return relative_error(A[a], A[b], B[a], B[b], at=true[a][0][:8].mean(axis=0))

    pairs = list(itertools.combinations(train, 2))
    subject, expression = sheet["subject"], sheet["expression"]
    neutral = [
        (a, b)
        for a, b in pairs
        if subject[a] == subject[b] and expression[a] == expression[b] == "neutral"
    ]
    canonical = {s: true[s][1] for s in true}
    report("  same head, two poses", [error(a, b, ours, canonical) for a, b in neutral], 0.5, 1.0)
    other = [(a, b) for a, b in pairs if subject[a] != subject[b]]
    report("  different heads vs the same method on true landmarks",
           [error(a, b, ours, ideal) for a, b in other], 1.0, 2.0)  # fmt: skip
    report("  different heads vs the generator's frame",
           [error(a, b, ours, canonical) for a, b in other], 1.0, 2.0)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--results", type=Path, default=Path("results"))
    parser.add_argument("--config", type=Path, default=Path("config/config.yaml"))
    parser.add_argument("--recompute", type=int, nargs="*", default=[])
    parser.add_argument("--generated", type=int, nargs="*", default=[])
    parser.add_argument("--neighbours", type=int, nargs="*", default=[0, 8])
    parser.add_argument("--dense-max", type=int, default=200)
    parser.add_argument("--cache", type=Path, default=Path("/tmp/alignment-bench"))
    args = parser.parse_args()
    cfg = stage_configs(load_yaml(args.config))["preprocess"].align
    if args.generated:
        bench_generated(args, cfg)
    else:
        bench_demo(args, cfg)


if __name__ == "__main__":
    main()

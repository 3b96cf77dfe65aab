"""Benchmark of SDF + colour sampling: samples/s, memory, agreement with other SDFs.

Usage: .venv/bin/python bench/sampling.py [--mesh head.ply --landmarks landmarks.json]
       [--samples 500000] [--repeats 5] [--subdivide 0] [--m2s-points 10000000] [--skip-m2s]

Without --mesh it builds a watertight head: the ICT-FaceKit neutral skin with its neck cut
capped (read from ../shared/data at run time, never copied), or, where that is absent, an
analytic head-like surface (ellipsoid with a nose). It is normalised into the unit cube and
given smooth synthetic vertex colours. Timings are the best of --repeats runs, because the
machine's two cores are shared.
"""

from __future__ import annotations

import argparse
import collections
import os
import resource
import time
import tracemalloc
from pathlib import Path

import numpy as np
import trimesh

from i3dmm.io import load_mesh, read_landmarks
from i3dmm.sampling import SamplingConfig, sample_scan
from i3dmm.synthetic.ict import FACE_LANDMARK_IDS, LEFT_EAR_IDS, RIGHT_EAR_IDS

ICT = Path(__file__).resolve().parents[2] / "shared" / "data" / "ict-facekit"


def _cap_boundary(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Close every boundary loop with a fan around its centroid."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    edges = mesh.edges_sorted
    boundary = edges[trimesh.grouping.group_rows(edges, require_count=1)]
    adj = collections.defaultdict(list)
    for a, b in boundary:
        adj[a].append(b)
        adj[b].append(a)
    seen: set[int] = set()
    verts, caps = [vertices], []
    n = len(vertices)
    for start in list(adj):
        if start in seen:
            continue
        loop, prev, cur = [start], -1, start
        while True:
            nxt = next(v for v in adj[cur] if v != prev)
            if nxt == start:
                break
            loop.append(nxt)
            prev, cur = cur, nxt
        seen.update(loop)
        verts.append(vertices[loop].mean(axis=0, keepdims=True))
        caps += [[loop[i], loop[(i + 1) % len(loop)], n] for i in range(len(loop))]
        n += 1
    return np.vstack(verts), np.vstack([faces, np.array(caps, dtype=np.int64).reshape(-1, 3)])


def ict_head() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ICT neutral skin (faces 0-14033 of the OBJ) with the neck capped; cm; landmarks (16, 3)."""
    verts, tris = [], []
    n_faces = 0
    for line in (ICT / "generic_neutral_mesh.obj").read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f ") and n_faces < 14034:
            n_faces += 1
            ids = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
            tris += [[ids[0], ids[k], ids[k + 1]] for k in range(1, len(ids) - 1)]
    v = np.array(verts)
    f = np.array(tris)
    used = np.unique(f)
    v, f = v[: used.max() + 1], f  # the skin uses the first vertices only
    landmarks = v[[*FACE_LANDMARK_IDS, *LEFT_EAR_IDS, *RIGHT_EAR_IDS]]
    v, f = _cap_boundary(v, f)
    return v, f, landmarks


def analytic_head() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ellipsoid with a nose bump (closed), arbitrary units; landmarks (16, 3)."""
    sphere = trimesh.creation.icosphere(subdivisions=6)
    v = sphere.vertices * [0.75, 1.0, 0.85]
    nose = np.exp(-(((v[:, 0]) ** 2 + (v[:, 1] + 0.05) ** 2) / 0.02)) * (v[:, 2] > 0)
    v = v + nose[:, None] * [0, 0, 0.15]

    def on(x, y):  # front surface point at (x, y)
        i = np.argmin((v[:, 0] - x) ** 2 + (v[:, 1] - y) ** 2 + 10 * (v[:, 2] < 0))
        return v[i]

    face = [
        on(-0.35, 0.2),
        on(-0.12, 0.2),
        on(0.12, 0.2),
        on(0.35, 0.2),
        on(0, -0.05),
        on(-0.2, -0.4),
        on(0.2, -0.4),
        on(0, -0.8),
    ]
    ears = [v[np.argmax(v[:, 0])]] * 4 + [v[np.argmin(v[:, 0])]] * 4
    return v, sphere.faces, np.array(face + ears)


def normalised_head(subdivide: int) -> tuple[trimesh.Trimesh, np.ndarray, str]:
    """A closed coloured head in the unit cube, its landmarks (16, 3), and its source name."""
    if (ICT / "generic_neutral_mesh.obj").exists():
        v, f, lm, name = *ict_head(), "ICT-FaceKit neutral (capped)"
    else:
        v, f, lm, name = *analytic_head(), "analytic ellipsoid head"
    centre = (v.max(axis=0) + v.min(axis=0)) / 2
    scale = 0.95 / np.abs(v - centre).max()
    v, lm = (v - centre) * scale, (lm - centre) * scale
    mesh = trimesh.Trimesh(v, f, process=False)
    trimesh.repair.fix_normals(mesh)
    for _ in range(subdivide):
        mesh = mesh.subdivide()
    rgb = 0.5 + 0.3 * np.sin(4.0 * mesh.vertices + [0.0, 1.0, 2.0])
    mesh.visual.vertex_colors = (rgb * 255).astype(np.uint8)
    return mesh, lm, name


CPU: dict[str, float] = {}  # label -> CPU seconds of the best run (filled by best_of)


def best_of(fn, repeats: int, label: str = "") -> tuple[float, object]:
    """Best wall time of ``repeats`` calls (the cores are shared) and the last result; the CPU
    time (all threads) of the best call goes to ``CPU[label]``."""
    best, out = float("inf"), None
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        wall = time.perf_counter() - t0
        if wall < best:
            best, CPU[label] = wall, time.process_time() - c0
    return best, out


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--mesh", help="a preprocessed head.ply (model frame)")
    ap.add_argument("--landmarks", help="its landmarks.json (model frame)")
    ap.add_argument("--samples", type=int, default=500_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--subdivide", type=int, default=0, help="subdivisions of the built head")
    ap.add_argument(
        "--m2s-points",
        type=int,
        default=10_000_000,
        help="mesh-to-sdf surface points (its default, which the official code uses: 10M)",
    )
    ap.add_argument("--m2s-queries", type=int, default=50_000)
    ap.add_argument("--trimesh-queries", type=int, default=2_000)
    ap.add_argument("--mm-per-unit", type=float, default=200.0, help="frame scale of the head")
    ap.add_argument("--skip-m2s", action="store_true", help="skip the (slow) mesh-to-sdf path")
    args = ap.parse_args()

    import open3d as o3d

    from i3dmm.geometry import surface

    if args.mesh:
        mesh = load_mesh(args.mesh)
        lm = read_landmarks(args.landmarks)
        name = args.mesh
    else:
        mesh, lm, name = normalised_head(args.subdivide)
    cfg = SamplingConfig(num_samples=args.samples)
    print(f"head: {name}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces")
    rows = []

    rss0 = rss_mb()
    tracemalloc.start()
    sample_scan(mesh, lm, cfg, "bench", args.mm_per_unit)
    _, traced = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss1 = rss_mb()
    label = "i3dmm.sampling: sample + SDF + colour"

    def run():
        return sample_scan(mesh, lm, cfg, "bench", args.mm_per_unit)

    t_ours, out = best_of(run, args.repeats, label)
    n = len(out["sdf"])
    rows.append((label, n, t_ours))
    counts = np.bincount(out["kind"], minlength=3)
    print(f"kinds uniform/landmark/cube: {counts.tolist()}, inside {np.mean(out['sdf'] < 0):.3f}")
    print(
        f"memory: peak RSS {rss0:.0f} MB before, {rss1:.0f} MB after one {n}-sample scan; "
        f"numpy peak (tracemalloc) {traced / 2**20:.0f} MB"
    )

    pts = out["points"]
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    scene = surface._scene(v, f)
    q = o3d.core.Tensor(pts)
    scene.compute_closest_points(q[:10])  # build the BVH outside the timing
    label = "open3d compute_signed_distance (raw)"
    t_raw, raw = best_of(lambda: scene.compute_signed_distance(q), args.repeats, label)
    rows.append((label, n, t_raw))
    label = "open3d compute_signed_distance nsamples=3"
    t_raw3, raw3 = best_of(
        lambda: scene.compute_signed_distance(q, nsamples=3), args.repeats, label
    )
    rows.append((label, n, t_raw3))
    raw3 = raw3.numpy()
    print(f"max |ours - open3d sdf| {np.abs(out['sdf'] - raw3).max():.2e}")

    rng = np.random.default_rng(0)
    sub = rng.choice(n, size=min(args.trimesh_queries, n), replace=False)
    label = "trimesh proximity.signed_distance"
    t_tm, tm_sdf = best_of(lambda: -trimesh.proximity.signed_distance(mesh, pts[sub]), 1, label)
    rows.append((label, len(sub), t_tm))
    print(
        f"vs trimesh ({len(sub)} points): max |diff| {np.abs(out['sdf'][sub] - tm_sdf).max():.2e},"
        f" sign agreement {np.mean(np.sign(out['sdf'][sub]) == np.sign(tm_sdf)):.4f}"
    )

    if not args.skip_m2s:
        from mesh_to_sdf.surface_point_cloud import sample_from_mesh

        m2s_mesh = trimesh.Trimesh(v, f, process=False)
        c0, t0 = time.process_time(), time.perf_counter()
        cloud = sample_from_mesh(m2s_mesh, sample_point_count=args.m2s_points)
        t_build, c_build = time.perf_counter() - t0, time.process_time() - c0
        sub = rng.choice(n, size=min(args.m2s_queries, n), replace=False)
        c0, t0 = time.process_time(), time.perf_counter()
        m2s_sdf = cloud.get_sdf(pts[sub].astype(np.float64))
        t_q, c_q = time.perf_counter() - t0, time.process_time() - c0
        t_est = t_build + t_q * n / len(sub)
        CPU["mesh-to-sdf sample_from_mesh+get_sdf (extrap.)"] = c_build + c_q * n / len(sub)
        print(
            f"mesh-to-sdf: build {t_build:.1f} s ({args.m2s_points} surface points + KD-tree), "
            f"query {len(sub) / t_q:.0f}/s; {n} samples extrapolated {t_est:.1f} s; "
            f"sign agreement {np.mean(np.sign(m2s_sdf) == np.sign(out['sdf'][sub])):.4f}, "
            f"mean |diff| {np.abs(m2s_sdf - out['sdf'][sub]).mean():.2e}; "
            f"peak RSS {rss_mb():.0f} MB"
        )
        rows.append(("mesh-to-sdf sample_from_mesh+get_sdf (extrap.)", n, t_est))

    print()
    print(f"1-minute load average at the end: {os.getloadavg()[0]:.2f} (2 cores)")
    print(
        f"| {'method':48s} | {'points':>8s} | {'wall s':>8s} | {'CPU s':>7s} | {'samples/s':>10s}"
        " | ours is |"
    )
    print(f"|{'-' * 50}|{'-' * 10}|{'-' * 10}|{'-' * 9}|{'-' * 12}|---------|")
    ours_rate = n / t_ours
    for label, count, secs in rows:
        rate = count / secs
        cpu = f"{CPU[label]:7.2f}" if label in CPU else f"{'':7s}"
        print(
            f"| {label:48s} | {count:8d} | {secs:8.3f} | {cpu} | {rate:10.0f} "
            f"| {ours_rate / rate:6.1f}x |"
        )


if __name__ == "__main__":
    main()

"""One prepared check of the CUDA path: training, fitting, extraction and DDP at paper size.

Usage: .venv/bin/python bench/gpu_check.py [--tiny] [--device cuda|cpu] [--steps 5]
       [--json OUT.json] [--paper config/paper.yaml]

On a CUDA machine (in well under 5 minutes on one H100-class GPU) it runs, with the paper's
model and batch sizes (``config/paper.yaml``; the batch is halved until it fits the GPU's
memory), bf16 autocast with fp32 master weights:
1. ``--steps`` timed training steps (:func:`i3dmm.train.loop.train_step`, all losses, Adam) on
   samples of an analytic sphere-like SDF: points/s, executed TFLOP/s (the per-point matmuls
   actually run) against the same-shape bf16 matmul ceiling measured on the same device
   (forward, weight gradient and input gradient of every layer as bare matmuls);
2. one fit (:func:`i3dmm.inference.fit.fit_latents`, the paper config's ``fit`` budget);
3. one 256^3 coarse-to-fine extraction (:func:`i3dmm.inference.extract.extract_mesh`);
4. one DistributedDataParallel step in a one-process group (NCCL on CUDA, gloo on CPU);
and prints one table. Without CUDA (or with ``--tiny``) everything runs at a tiny size in
seconds (tests/test_gpu_check.py), so the script cannot rot between GPU runs.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import time
from pathlib import Path

import torch

from i3dmm.config import from_mapping, load_yaml
from i3dmm.inference.extract import ExtractConfig, extract_mesh, model_fns, with_model_clamp
from i3dmm.inference.fit import FitConfig, fit_latents
from i3dmm.model.latents import LatentTables
from i3dmm.model.losses import LossWeights, sdf_loss
from i3dmm.model.networks import I3DMM, ModelConfig
from i3dmm.train.config import TrainConfig
from i3dmm.train.loop import TrainModule, make_optimizer, train_step

ROOT = Path(__file__).resolve().parents[1]
#: The tiny size (CPU, tests): networks, batch, fit and extraction budgets.
TINY = {
    "model": {"ref_hidden": [32, 32], "deform_hidden": [64, 64, 64], "deform_latent_in": [1],
              "color_hidden": [64, 64, 64], "color_latent_in": [1], "geo_id_dim": 8,
              "geo_ex_dim": 8, "geo_h_dim": 8, "col_id_dim": 8, "col_h_dim": 8},
    "train": {"scans_per_batch": 4, "samples_per_scan": 512, "pretrain_steps": 100,
              "pretrain_samples": 2048, "pretrain_lr": 0.002},
    "fit": {"iterations": 5, "samples_per_step": 512, "eval_samples": 512},
    "extract": {"resolution": 32, "coarse_resolution": 8},
}  # fmt: skip

#: SDF clamp of the RefNet pretraining here (model units; see pretraining).
PRETRAIN_CLAMP = 1.0


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, device: torch.device) -> tuple[object, float]:
    """(fn(), seconds) with the device synchronised on both ends."""
    sync(device)
    t0 = time.perf_counter()
    out = fn()
    sync(device)
    return out, time.perf_counter() - t0


def sphere_samples(n: int, gen: torch.Generator) -> tuple[torch.Tensor, ...]:
    """Samples of a head-sized analytic shape (an ellipsoid-like SDF, radius ~0.6): points
    (n, 3) half near the surface and half uniform in [-1, 1]^3, sdf (n,), rgb (n, 3)."""
    d = torch.randn(n, 3, generator=gen)
    surf = d / d.norm(dim=1, keepdim=True) * 0.6 + 0.01 * torch.randn(n, 3, generator=gen)
    x = torch.where(
        torch.rand(n, 1, generator=gen) < 0.5, surf, torch.rand(n, 3, generator=gen) * 2 - 1
    )
    scale = torch.tensor([0.8, 1.0, 0.9])
    sdf = (x / scale).norm(dim=1) * 0.9 - 0.6
    rgb = (0.5 + 0.4 * torch.sin(3 * x)).clamp(0, 1)
    return x, sdf, rgb


def make_batch(k: int, s: int, device: torch.device, seed: int = 0):
    """A training mini-batch of ``k`` scans x ``s`` samples and its latent ids, on ``device``."""
    gen = torch.Generator().manual_seed(seed)
    x, sdf, rgb = sphere_samples(k * s, gen)
    lms = torch.rand(k, 16, 3, generator=gen) - 0.5
    lms[0, 8:] = float("nan")  # one covered-ear scan: the learnable ear points are used
    batch = {"points": x.reshape(k, s, 3), "sdf": sdf.reshape(k, s), "rgb": rgb.reshape(k, s, 3),
             "landmarks": lms, "scan_rows": torch.arange(k)}  # fmt: skip
    r = torch.arange(k)
    ids = {"geo_id": r, "geo_ex": r % 4, "geo_h": r % 4, "col_id": r, "col_h": r % 3}
    to = {kk: v.to(device) for kk, v in batch.items()}
    return to, {kk: v.to(device) for kk, v in ids.items()}


def point_layers(model: I3DMM, k: int, s: int) -> list[tuple[int, int, int, bool]]:
    """(rows, in, out, input_needs_grad) of every per-point matmul of one training step (the
    per-scan latent part of a layer is applied once per scan, not per point)."""
    rows = {"deform_net": k * (s + 16), "ref_net": k * s, "color_net": k * s}
    out = []
    for name, m in rows.items():
        net = getattr(model, name)
        for i, layer in enumerate(net.hidden):
            n_in = layer.v.shape[1] - (net.latent_dim if (i == 0 or i in net.latent_in) else 0)
            out.append((m, n_in, layer.v.shape[0], i > 0))
        out.append((m, net.out.v.shape[1], net.out.v.shape[0], True))
    return out


def matmul_ceiling(layers, device: torch.device, repeat: int = 3) -> float:
    """FLOP/s of the same-shape bare bf16 matmuls (forward, weight grad, input grad) of
    ``layers``, best of ``repeat`` passes on ``device``; each distinct shape is allocated once
    and run as often as it occurs (paper size: 1M rows x 1024 would not fit 20 times)."""
    from collections import Counter

    gen = torch.Generator(device=device).manual_seed(0)

    def rand(*shape):
        return torch.randn(*shape, generator=gen, device=device, dtype=torch.bfloat16)

    ops = [
        (rand(m, k), rand(n, k), rand(m, n), g, c) for (m, k, n, g), c in Counter(layers).items()
    ]

    def run():
        for x, w, grad, in_grad, count in ops:
            for _ in range(count):
                x @ w.T
                grad.T @ x
                if in_grad:
                    grad @ w

    run()
    best = min(timed(run, device)[1] for _ in range(repeat))
    flops = sum(2 * m * k * n * (3 if g else 2) for m, k, n, g in layers)
    return flops / best


def build(cfg: dict, k: int, device: torch.device):
    """Model, latent tables for ``k`` scans, TrainModule and Adam on ``device``."""
    model_cfg = from_mapping(ModelConfig, cfg["model"], prefix="model.")
    train_cfg = from_mapping(TrainConfig, cfg["train"], prefix="train.")
    model = I3DMM(model_cfg, seed=0)
    latents = LatentTables(k, 4, 4, 3, model_cfg, seed=1)
    module = TrainModule(model, latents, torch.zeros(k, 2, 3)).to(device)
    return module, make_optimizer(module, train_cfg)


def pretrain(module: TrainModule, cfg: dict, device: torch.device) -> dict:
    """RefNet alone on the analytic shape (the paper's initialisation, ``pretrain_steps`` x
    ``pretrain_samples``), so that the model has a surface to fit and extract."""
    steps, n = cfg["train"]["pretrain_steps"], cfg["train"]["pretrain_samples"]
    ref = module.model
    opt = torch.optim.Adam(ref.ref_net.parameters(), lr=cfg["train"]["pretrain_lr"])
    gen = torch.Generator().manual_seed(3)
    data = [t.to(device) for t in sphere_samples(steps * n, gen)[:2]]

    def run():
        losses = []
        for i in range(steps):
            x, sdf = data[0][i * n : (i + 1) * n], data[1][i * n : (i + 1) * n]
            opt.zero_grad(set_to_none=True)
            with torch.autocast(device.type, dtype=torch.bfloat16):
                # clamp 1 (not the training's 0.1): an untrained RefNet may lie above 0.1
                # everywhere, where the clamped loss has no gradient
                loss = sdf_loss(ref.reference_sdf(x[None]), sdf[None], PRETRAIN_CLAMP)
            loss.backward()
            opt.step()
            losses.append(loss.detach())
        return [float(v) for v in losses]

    losses, t = timed(run, device)
    ref.trained_clamp = PRETRAIN_CLAMP  # what extraction may trust
    return {
        "steps": f"{steps} x {n}",
        "seconds": t,
        "loss_first": losses[0],
        "loss_last": losses[-1],
    }


def training(cfg: dict, device: torch.device, steps: int) -> tuple[dict, TrainModule, dict]:
    """RefNet pretraining, then timed paper-size training steps; the batch is halved until it
    fits the GPU."""
    k, s = cfg["train"]["scans_per_batch"], cfg["train"]["samples_per_scan"]
    weights = LossWeights()
    while True:
        try:
            module, opt = build(cfg, k, device)
            pre = pretrain(module, cfg, device)
            batch, ids = make_batch(k, s, device)
            first = train_step(module, opt, batch, ids, weights)  # warm-up (kernels, allocator)
            sync(device)
            break
        except torch.OutOfMemoryError:
            if k == 1:
                raise
            module = opt = batch = None
            torch.cuda.empty_cache()
            k //= 2
    terms, t = timed(
        lambda: [train_step(module, opt, batch, ids, weights) for _ in range(steps)], device
    )
    step_s = t / steps
    cuda = device.type == "cuda"
    batch = None  # free the activations' inputs before the ceiling's matrices
    layers = point_layers(module.model, k, s)
    executed = sum(2 * m * i * o * (3 if g else 2) for m, i, o, g in layers)
    ceiling = matmul_ceiling(layers, device)
    row = {
        "batch": f"{k} x {s}",
        "params": sum(p.numel() for p in module.model.parameters()),
        "step_s": step_s,
        "points_per_s": k * s / step_s,
        "executed_tflops": executed / step_s / 1e12,
        "ceiling_tflops": ceiling / 1e12,
        "vs_ceiling": executed / step_s / ceiling,
        "loss_first": float(first["total"]),
        "loss_last": float(terms[-1]["total"]),
        "peak_mem_gb": torch.cuda.max_memory_allocated(device) / 2**30 if cuda else float("nan"),
    }  # fmt: skip
    return row, module, pre


def fitting(cfg: dict, module: TrainModule, device: torch.device) -> dict:
    """One fit of the (briefly trained) model to fresh samples of the analytic shape."""
    fit_cfg = from_mapping(FitConfig, cfg.get("fit"), prefix="fit.")
    x, sdf, rgb = sphere_samples(
        max(4 * fit_cfg.samples_per_step, fit_cfg.eval_samples), torch.Generator().manual_seed(5)
    )
    model = module.model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    zg = torch.zeros(model.geo_dim)
    zc = torch.zeros(model.col_dim)
    res, t = timed(lambda: fit_latents(model, x.numpy(), sdf.numpy(), rgb.numpy(), zg, zc, fit_cfg,
                                       LossWeights(), device=str(device)), device)  # fmt: skip
    its = fit_cfg.iterations * fit_cfg.restarts
    h = res.history
    return {"iterations": f"{its} x {fit_cfg.samples_per_step}", "seconds": t, "it_per_s": its / t,
            "loss_first": h[0]["total"], "loss_last": h[-1]["total"]}  # fmt: skip


def extraction(cfg: dict, module: TrainModule, device: torch.device) -> dict:
    """One coarse-to-fine extraction at ``extract.resolution`` (256 at paper size)."""
    model = module.model
    ext = with_model_clamp(
        from_mapping(ExtractConfig, cfg.get("extract"), prefix="extract."), model
    )
    sdf_fn, _ = model_fns(model, torch.zeros(model.geo_dim), torch.zeros(model.col_dim),
                          device=str(device), autocast=ext.autocast)  # fmt: skip
    try:
        (verts, faces, stats), t = timed(lambda: extract_mesh(sdf_fn, ext), device)
    except ValueError as exc:  # e.g. no zero crossing: report it, run the other checks
        return {"resolution": ext.resolution, "seconds": float("nan"), "evaluations": 0,
                "points_per_s": float("nan"), "vertices": 0, "error": str(exc)}  # fmt: skip
    return {"resolution": ext.resolution, "seconds": t, "evaluations": stats.evaluations,
            "points_per_s": stats.evaluations / t, "vertices": len(verts)}  # fmt: skip


def ddp_step(cfg: dict, device: torch.device) -> dict:
    """One DDP training step in a one-process group (NCCL on CUDA, gloo on CPU)."""
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel

    backend = "nccl" if device.type == "cuda" else "gloo"
    with socket.socket() as sock:  # a free local port
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    dist.init_process_group(backend, init_method=f"tcp://127.0.0.1:{port}", rank=0, world_size=1)
    try:
        k = max(1, cfg["train"]["scans_per_batch"] // 8)
        module, opt = build(cfg, k, device)
        ddp = DistributedDataParallel(
            module, device_ids=[device] if device.type == "cuda" else None
        )
        batch, ids = make_batch(k, cfg["train"]["samples_per_scan"], device, seed=1)
        before = [p.detach().clone() for p in module.model.deform_net.parameters()]
        terms, t = timed(lambda: train_step(ddp, opt, batch, ids, LossWeights()), device)
        moved = any(
            not torch.equal(a, b)
            for a, b in zip(before, module.model.deform_net.parameters(), strict=True)
        )
    finally:
        dist.destroy_process_group()
    return {"backend": backend, "batch": f"{k} x {cfg['train']['samples_per_scan']}", "seconds": t,
            "loss": float(terms["total"]), "weights_updated": bool(moved)}  # fmt: skip


def sizes(paper: Path, tiny: bool) -> dict:
    """The sections used: paper.yaml's model/train/fit/extract (extract at 256^3), or TINY."""
    cfg = load_yaml(paper)
    out = {key: dict(cfg.get(key) or {}) for key in ("model", "train", "fit", "extract")}
    out["extract"].update(resolution=256, coarse_resolution=32)
    if tiny:
        for key, over in TINY.items():
            out[key].update(over)
    return out


def table(res: dict) -> str:
    """One Markdown table of the four checks."""
    tr, fi, ex, dd, pr = res["train"], res["fit"], res["extract"], res["ddp"], res["pretrain"]
    dev = f"device: {res['device']} ({'tiny' if res['tiny'] else 'paper'} size)"
    mem = f"peak {tr['peak_mem_gb']:.1f} GiB"
    return "\n".join([
        f"{dev}, torch {torch.__version__}",
        "| check | size | time | rate | notes |",
        "|---|---|---|---|---|",
        f"| RefNet pretraining | {pr['steps']} | {pr['seconds']:.1f} s | - | "
        f"loss {pr['loss_first']:.4f} -> {pr['loss_last']:.4f} |",
        f"| train step (bf16 autocast) | {tr['params'] / 1e6:.1f}M params, {tr['batch']} | "
        f"{tr['step_s']:.3f} s/step | {tr['points_per_s']:,.0f} points/s, "
        f"{tr['executed_tflops']:.3g} TFLOP/s = {100 * tr['vs_ceiling']:.0f}% of "
        f"{tr['ceiling_tflops']:.3g} (same-shape bf16 matmuls) | "
        f"loss {tr['loss_first']:.4f} -> {tr['loss_last']:.4f}, {mem} |",
        f"| fit | {fi['iterations']} | {fi['seconds']:.1f} s | {fi['it_per_s']:.1f} it/s | "
        f"loss {fi['loss_first']:.4f} -> {fi['loss_last']:.4f} |",
        f"| extract | {ex['resolution']}^3 coarse-to-fine | {ex['seconds']:.1f} s | "
        f"{ex['points_per_s']:,.0f} points/s | {ex['evaluations']:,} evaluations, "
        f"{ex['vertices']:,} vertices {ex.get('error', '')} |",
        f"| DDP step ({dd['backend']}, 1 process) | {dd['batch']} | {dd['seconds']:.3f} s | - | "
        f"loss {dd['loss']:.4f}, weights updated: {dd['weights_updated']} |",
        f"| total | | {res['total_s']:.0f} s | | |",
    ])  # fmt: skip


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tiny", action="store_true", help="tiny sizes (automatic without CUDA)")
    p.add_argument("--device", default=None, help="default: cuda when available, else cpu")
    p.add_argument("--steps", type=int, default=5, help="timed training steps")
    p.add_argument("--paper", type=Path, default=ROOT / "config" / "paper.yaml")
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    a = p.parse_args(argv)
    device = torch.device(a.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if device.type == "cuda" and device.index is None:  # DDP's device_ids need an index
        device = torch.device("cuda", torch.cuda.current_device())
    tiny = a.tiny or device.type != "cuda"
    if device.type == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = True
    t0 = time.perf_counter()
    cfg = sizes(a.paper, tiny)
    res = {
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "tiny": tiny,
    }
    res["train"], module, res["pretrain"] = training(cfg, device, a.steps)
    res["fit"] = fitting(cfg, module, device)
    res["extract"] = extraction(cfg, module, device)
    del module
    res["ddp"] = ddp_step(cfg, device)
    res["total_s"] = time.perf_counter() - t0
    print(table(res), flush=True)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    main()

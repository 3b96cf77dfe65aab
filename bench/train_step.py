"""Throughput of a full training step (all losses) against bare matmul ceilings.

For the demo and the paper model sizes this measures, in one run:
- points/s of :func:`i3dmm.train.module.train_step` (forward, backward, Adam) on random data;
- the achieved FLOP/s, both nominal (6 x parameter count per point, our speed yardstick) and
  executed (the per-point matmuls actually run: the per-scan latent part of a layer is
  computed once per scan, see i3dmm.model.networks);
- ceiling A: the same per-point layer shapes as bare bf16 matmuls (forward + both backward
  products, same row count; with the deformation-gradient term also DeformNet's layers on the
  term's rows, three products each: its input-gradient pass and that pass's backward, which
  "executed" counts too), ceiling B: one 4096 x 4096 x 4096 bf16 matmul.

The loss weights are the config's ``train.loss`` (``--loss KEY=VALUE`` overrides one).
Step and ceiling A are timed in turn ``--repeat`` times and the best of each is kept (the
machine is shared, so load changes hit both alike).

``--precision``: ``auto`` (the training's choice, :func:`i3dmm.model.precision.autocast_dtype`:
bf16 autocast where the CPU runs bf16 natively, else fp32; the ceilings use the same dtype),
``bf16`` or ``fp32``. ``--profile``: also the step's time by operator (torch.profiler, self CPU
time, grouped into matmuls, the other ops of the forward and backward passes, and the
optimiser), i.e. where the time that the matmuls do not use goes.

    .venv/bin/python bench/train_step.py [--threads 2] [--repeat 5] [--precision auto]
        [--only demo] [--profile] [--loss deform_grad_every=4]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import torch
import yaml

from i3dmm.config import from_mapping, load_yaml
from i3dmm.model.latents import LatentTables
from i3dmm.model.losses import LossWeights
from i3dmm.model.networks import I3DMM, LatentMLP, ModelConfig, parameter_counts
from i3dmm.model.precision import autocast_dtype
from i3dmm.train.config import TrainConfig
from i3dmm.train.loop import TrainModule, make_optimizer, train_step


def best_time(fn, repeat: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def point_layer_shapes(net: LatentMLP) -> list[tuple[int, int, bool]]:
    """(in, out, input_needs_grad) of the per-point matmuls of one network."""
    shapes = []
    for i, layer in enumerate(net.hidden):
        n_in = layer.v.shape[1] - (net.latent_dim if (i == 0 or i in net.latent_in) else 0)
        shapes.append((n_in, layer.v.shape[0], i > 0))
    shapes.append((net.out.v.shape[1], net.out.v.shape[0], True))
    return shapes


def matmul_ceiling(layers: list[tuple[int, int, int, bool]], dtype=torch.bfloat16):
    """Bare matmuls (``dtype``) of the given (rows, in, out, input_grad) layers, forward +
    backward.

    Returns (flops, run) with ``run()`` one pass over all layers."""
    ops = []
    for m, k, n, in_grad in layers:
        x = torch.randn(m, k, dtype=dtype)
        w = torch.randn(n, k, dtype=dtype)
        g = torch.randn(m, n, dtype=dtype)
        ops.append((x, w, g, in_grad))

    def run():
        for x, w, g, in_grad in ops:
            x @ w.T  # forward
            g.T @ x  # weight gradient
            if in_grad:
                g @ w  # input gradient

    flops = sum(2 * m * k * n * (3 if in_grad else 2) for m, k, n, in_grad in layers)
    return flops, run


def interleaved_best(fns: list, repeat: int) -> list[float]:
    """Best time of each function, timed in turn ``repeat`` times (load changes hit all)."""
    for fn in fns:
        fn()
    best = [float("inf")] * len(fns)
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best


def bench(
    name: str,
    model_cfg: ModelConfig,
    k: int,
    s: int,
    repeat: int,
    amp,
    profile: bool = False,
    weights: LossWeights | None = None,
) -> dict:
    model = I3DMM(model_cfg, seed=0)
    latents = LatentTables(k, 4, 4, 3, model_cfg, seed=1)
    module = TrainModule(model, latents, torch.zeros(k, 2, 3))
    opt = make_optimizer(module, TrainConfig())
    gen = torch.Generator().manual_seed(0)
    lms = torch.rand(k, 16, 3, generator=gen) - 0.5
    lms[0, 8:] = float("nan")  # one covered-ear scan: the learnable ear point is used
    batch = {
        "points": torch.rand(k, s, 3, generator=gen) * 2 - 1,
        "sdf": torch.rand(k, s, generator=gen) * 0.2 - 0.1,
        "rgb": torch.rand(k, s, 3, generator=gen),
        "landmarks": lms,
        "scan_rows": torch.arange(k),
    }
    ids = {
        "geo_id": torch.arange(k),
        "geo_ex": torch.arange(k) % 4,
        "geo_h": torch.arange(k) % 4,
        "col_id": torch.arange(k),
        "col_h": torch.arange(k) % 3,
    }
    weights = weights or LossWeights()
    counts = parameter_counts(model)
    n_pts = k * s
    rows = {"deform_net": k * (s + 16), "ref_net": k * (s + 16), "color_net": n_pts}
    layers = [
        (rows[net], i, o, g) for net in rows for i, o, g in point_layer_shapes(getattr(model, net))
    ]
    grad_rows = k * len(range(0, s, weights.deform_grad_every)) if weights.deform_grad > 0 else 0
    if grad_rows:  # the gradient term: DeformNet's input-gradient pass and its backward
        layers += [(grad_rows, i, o, True) for i, o, _ in point_layer_shapes(model.deform_net)]
    exec_flops = sum(2 * m * i * o * (3 if g else 2) for m, i, o, g in layers)
    ceil_flops, ceil_run = matmul_ceiling(layers, amp or torch.float32)
    step_s, ceil_s = interleaved_best(
        [lambda: train_step(module, opt, batch, ids, weights, 1.0, amp_dtype=amp), ceil_run],
        repeat,
    )
    fp32_s = best_time(
        lambda: train_step(module, opt, batch, ids, weights, 1.0, amp_dtype=None), 2, 1
    )
    if profile:
        print_profile(lambda: train_step(module, opt, batch, ids, weights, 1.0, amp_dtype=amp))
    nominal = 6 * counts["total"] * n_pts
    return {
        "config": name,
        "dtype": str(amp or torch.float32),
        "params": counts,
        "batch": f"{k} scans x {s} samples",
        "loss": dataclasses.asdict(weights),
        "deform_grad_rows": grad_rows,
        "step_s": step_s,
        "step_fp32_s": fp32_s,
        "points_per_s": n_pts / step_s,
        "nominal_tflops": nominal / step_s / 1e12,
        "executed_tflops": exec_flops / step_s / 1e12,
        "ceiling_same_shapes_tflops": ceil_flops / ceil_s / 1e12,
        "executed_vs_same_shapes": (exec_flops / step_s) / (ceil_flops / ceil_s),
        "nominal_vs_same_shapes": (nominal / step_s) / (ceil_flops / ceil_s),
        "speedup_vs_fp32": fp32_s / step_s,
    }


MATMULS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::matmul", "mkldnn::_linear_pointwise")


def print_profile(step, steps: int = 3) -> None:
    """Self CPU time of ``steps`` calls of ``step`` by operator: matmuls, the optimiser
    (ops under ``Optimizer.step``), everything else, and the heaviest operators."""
    from torch.profiler import ProfilerActivity, profile

    step()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            step()
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    mm = sum(e.self_cpu_time_total for e in events if e.key in MATMULS)
    optim = sum(e.cpu_time_total for e in events if e.key.startswith("Optimizer.step"))
    print(
        f"profile ({steps} steps): self CPU {total / 1e6 / steps:.3f} s per step; matmuls "
        f"{100 * mm / total:.0f}%, optimiser step {100 * optim / total:.0f}% (incl. its ops), "
        f"other ops {100 * (total - mm - optim) / total:.0f}%"
    )
    top = sorted(events, key=lambda e: -e.self_cpu_time_total)[:12]
    for e in top:
        print(f"  {e.key:40s} {100 * e.self_cpu_time_total / total:5.1f}%  calls {e.count}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--paper-scans", type=int, default=4, help="K for the paper size")
    ap.add_argument("--paper-samples", type=int, default=4096, help="S for the paper size")
    ap.add_argument("--only", choices=["demo", "paper"], help="run one configuration")
    ap.add_argument("--precision", choices=["auto", "bf16", "fp32"], default="auto")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument(
        "--loss",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override of the config's train.loss, e.g. deform_grad_every=4",
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    amp = autocast_dtype(args.precision, "cpu")
    results = []
    for name, path in (("demo", "config/config.yaml"), ("paper", "config/paper.yaml")):
        if args.only and args.only != name:
            continue
        cfg = load_yaml(path)
        model_cfg = from_mapping(ModelConfig, cfg.get("model"))
        train_cfg = from_mapping(TrainConfig, cfg.get("train"))
        if name == "demo":
            k, s = train_cfg.scans_per_batch, train_cfg.samples_per_scan
        else:
            k, s = args.paper_scans, args.paper_samples
        loss = {**(cfg.get("train") or {}).get("loss", {})}
        loss |= {key: yaml.safe_load(v) for key, v in (a.split("=", 1) for a in args.loss)}
        weights = from_mapping(LossWeights, loss, prefix="train.loss.")
        results.append(bench(name, model_cfg, k, s, args.repeat, amp, args.profile, weights))
        print(json.dumps(results[-1], indent=1), flush=True)
    a = torch.randn(4096, 4096, dtype=amp or torch.float32)
    big_s = best_time(lambda: a @ a, args.repeat)
    print(json.dumps({f"ceiling_4096_{a.dtype}_tflops": 2 * 4096**3 / big_s / 1e12}), flush=True)


if __name__ == "__main__":
    main()

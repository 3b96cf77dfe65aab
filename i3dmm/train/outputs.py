"""What a training run writes: model.pt, index.json, losses.csv and the loss plot."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from i3dmm import io

LOSS_TERMS = ("total", "sdf", "color", "deform", "latent", "landmark", "deform_grad")


# ---------------------------------------------------------------------------------------------
# Outputs


def losses_table(history: list[dict], pretrain: list[float]) -> pd.DataFrame:
    """losses.csv: one row per pretraining step (phase ``pretrain``, sdf only) and one per
    training epoch (phase ``joint``, or ``geometry``/``color`` for the sequential schedule: all
    terms, learning rate, seconds)."""
    rows = [{"phase": "pretrain", "epoch": i, "sdf": v, "total": v} for i, v in enumerate(pretrain)]
    rows += [{"phase": "joint", **h} for h in history]  # sequential rows carry their phase
    cols = ["phase", "epoch", *LOSS_TERMS, "lr_net", "seconds"]
    return pd.DataFrame(rows, columns=cols)


def plot_losses(history: list[dict], pretrain: list[float]):
    """Loss curves (log scale): RefNet pretraining and the joint terms per epoch."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4))
    ax0, ax1 = fig.subplots(1, 2)
    if pretrain:
        ax0.semilogy(pretrain)
    ax0.set(title="RefNet pretraining", xlabel="step", ylabel="SDF L1")
    if history:
        ep = [h["epoch"] for h in history]
        for term in LOSS_TERMS:
            vals = [h[term] for h in history]
            if any(v > 0 for v in vals):
                ax1.semilogy(ep, vals, label=term)
        ax1.legend()
    ax1.set(title="joint training (unweighted terms)", xlabel="epoch")
    return fig


def write_outputs(out_dir: Path, ckpt: dict) -> None:
    """model.pt, index.json, losses.csv, loss.png under ``out_dir`` (atomic writers)."""
    io.save_torch(out_dir / "model.pt", ckpt)
    io.write_json(out_dir / "index.json", ckpt["index"])
    io.write_table(out_dir / "losses.csv", losses_table(ckpt["history"], ckpt["pretrain"]))
    io.save_figure(out_dir / "loss.png", plot_losses(ckpt["history"], ckpt["pretrain"]))

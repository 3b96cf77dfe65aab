"""The supplementary's ablation study: config variants and the face-region table.

Each variant changes exactly one thing relative to the full model (``config.yaml`` section
``ablations``): ``uniform_sampling`` (sampling.landmark_ratio = 0), ``no_landmark_loss``
(train.loss.landmark = 0) and ``sequential`` (train.schedule = sequential: RefNet + DeformNet
first, then ColorNet alone with the geometry frozen).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

#: Column order of the supplementary's ablation table; "i3dmm" is the full model.
VARIANT_LABELS: dict[str, str] = {
    "uniform_sampling": "Uniform sampling",
    "no_landmark_loss": "No landmark supervision",
    "sequential": "Independently trained color and geometry",
    "i3dmm": "i3DMM",
}
#: Rows of the table: (column in the metric tables, label, lower is better).
ROWS: tuple[tuple[str, str, bool], ...] = (
    ("chamfer_mm", "Chamfer (mm)", True),
    ("fscore", "F-score", False),
    ("colour", "Color", True),
)


def merge_config(base: Mapping[str, Any], override: Mapping[str, Any] | None) -> dict:
    """Deep-merge ``override`` into a copy of ``base`` (nested dicts merge, values replace)."""
    out = dict(base or {})
    for key, value in (override or {}).items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge_config(out[key], value)
        else:
            out[key] = value
    return out


def variant_section(
    config: Mapping[str, Any], variants: Mapping[str, Mapping], variant: str, section: str
) -> dict:
    """One config section for one ablation variant (``"i3dmm"``: the section unchanged)."""
    if variant != "i3dmm" and variant not in variants:
        raise ValueError(f"variant must be one of {sorted(variants)} or 'i3dmm', got {variant!r}")
    override = {} if variant == "i3dmm" else (variants[variant] or {}).get(section)
    return merge_config(config.get(section) or {}, override)


def ablation_table(tables: Mapping[str, pd.DataFrame], region: str = "face") -> pd.DataFrame:
    """Per-variant means of one region over the test scans.

    tables: variant -> metric table (columns scan, method, region, chamfer_mm, fscore, ...).
    Returns a DataFrame with one row per variant (in VARIANT_LABELS order) and columns
    variant, scans, chamfer_mm, fscore, colour.
    """
    if not tables:
        raise ValueError("tables must hold at least one variant")
    unknown = sorted(set(tables) - set(VARIANT_LABELS))
    if unknown:
        raise ValueError(f"unknown variants {unknown}")
    rows = []
    for variant in VARIANT_LABELS:
        if variant not in tables:
            continue
        df = tables[variant]
        df = df[df["region"] == region]
        if df.empty:
            raise ValueError(f"variant {variant!r} has no rows for region {region!r}")
        means = {c: float(df[c].mean()) for c, _, _ in ROWS}
        rows.append({"variant": variant, "scans": int(df["scan"].nunique()), **means})
    return pd.DataFrame(rows)


def ablation_markdown(table: pd.DataFrame) -> str:
    """The supplementary's layout: metrics as rows, variants as columns, best in bold."""
    head = ["", *[VARIANT_LABELS[v] for v in table["variant"]]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for col, label, lower in ROWS:
        values = table[col].to_numpy()
        best = int(np.nanargmin(values) if lower else np.nanargmax(values))
        cells = [f"**{v:.4f}**" if i == best else f"{v:.4f}" for i, v in enumerate(values)]
        lines.append("| " + " | ".join([label + (" ↓" if lower else " ↑"), *cells]) + " |")
    n = int(table["scans"].max())
    lines += ["", f"Face region, mean over {n} test scans (F-score at 0.01 model units)."]
    return "\n".join(lines) + "\n"

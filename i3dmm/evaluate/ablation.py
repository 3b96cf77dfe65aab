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
#: Rows added where the generator's truth gives correspondences (not in the supplementary,
#: which shows these qualitatively): median dense correspondence error between the test fits,
#: and median error of the landmarks transferred from one fit to the others (face, ears).
TRUTH_ROWS: tuple[tuple[str, str, bool], ...] = (
    ("correspondence_mm", "Correspondence (mm)", True),
    ("face_transfer_mm", "Face landmark transfer (mm)", True),
    ("ear_transfer_mm", "Ear landmark transfer (mm)", True),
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


def transfer_medians(table: pd.DataFrame) -> dict[str, float]:
    """Median landmark transfer error (mm) of face and ear landmarks over the other scans.

    table: columns source, scan, landmark, error_mm and method (``landmark_transfer.csv``;
    only its ``i3dmm`` rows are used); the source's own row (identity transfer) and landmarks
    without truth (NaN) are left out.
    """
    t = table[(table["source"] != table["scan"]) & np.isfinite(table["error_mm"])]
    if "method" in t:
        t = t[t["method"] == "i3dmm"]
    ear = t["landmark"].str.contains("_ear_")
    med = {"face_transfer_mm": t.loc[~ear, "error_mm"], "ear_transfer_mm": t.loc[ear, "error_mm"]}
    return {k: float(v.median()) if len(v) else float("nan") for k, v in med.items()}


def ablation_table(
    tables: Mapping[str, pd.DataFrame],
    region: str = "face",
    correspondence: Mapping[str, Mapping] | None = None,
    transfer: Mapping[str, pd.DataFrame] | None = None,
) -> pd.DataFrame:
    """Per-variant means of one region over the test scans.

    tables: variant -> metric table (columns scan, method, region, chamfer_mm, fscore, ...).
    correspondence: variant -> correspondence summary (``cross.median``, mm); transfer:
    variant -> landmark transfer table (see :func:`transfer_medians`); both optional (the
    generator's truth). Returns a DataFrame with one row per variant (in VARIANT_LABELS order)
    and columns variant, scans, chamfer_mm, fscore, colour (+ the TRUTH_ROWS columns given).
    """
    if not tables:
        raise ValueError("tables must hold at least one variant")
    for name, extra in (("correspondence", correspondence), ("transfer", transfer)):
        if extra is not None and set(extra) != set(tables):
            raise ValueError(
                f"{name} must cover the variants {sorted(tables)}, got {sorted(extra)}"
            )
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
        row = {"variant": variant, "scans": int(df["scan"].nunique())}
        row |= {c: float(df[c].mean()) for c, _, _ in ROWS}
        if correspondence is not None:
            row["correspondence_mm"] = float(correspondence[variant]["cross"]["median"])
        if transfer is not None:
            row |= transfer_medians(transfer[variant])
        rows.append(row)
    return pd.DataFrame(rows)


def ablation_markdown(table: pd.DataFrame, fscore_mm: float = 2.7) -> str:
    """The supplementary's layout: metrics as rows, variants as columns, best in bold;
    ``fscore_mm`` the F-score threshold (mm) for the note."""
    head = ["", *[VARIANT_LABELS[v] for v in table["variant"]]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for col, label, lower in ROWS + TRUTH_ROWS:
        if col not in table or table[col].isna().all():
            continue
        values = table[col].to_numpy()
        best = int(np.nanargmin(values) if lower else np.nanargmax(values))
        cells = [f"**{v:.4f}**" if i == best else f"{v:.4f}" for i, v in enumerate(values)]
        lines.append("| " + " | ".join([label + (" ↓" if lower else " ↑"), *cells]) + " |")
    n = int(table["scans"].max())
    lines += [
        "",
        f"Face region, mean over {n} test scans (F-score at {float(fscore_mm):g} mm, the "
        "paper's 0.01 units at the official frame's scale).",
    ]
    if any(c in table for c, _, _ in TRUTH_ROWS):
        lines += [
            "Correspondence: median error (mm) of the dense correspondences between the test",
            "fits (face region) against the generator's truth; landmark transfer: median error",
            "(mm) of the landmarks carried from one fit to the other test scans.",
        ]
    return "\n".join(lines) + "\n"


def run_ablation_table(
    variants: list[str],
    scans: list[str],
    metric_paths: list,
    heads: list,
    meshes: list,
    correspondence_paths: list,
    transfer_paths: list,
    out_csv,
    out_md,
    out_png,
    size: int,
    fscore_mm: float = 2.7,
) -> pd.DataFrame:
    """What the ``ablation_table`` rule does: read the per-variant metric tables (variant-major,
    ``len(variants) * len(scans)``), the optional truth summaries (one per variant, or none),
    write the table (CSV, markdown) and the side-by-side figure of the test scans' fits."""
    from i3dmm import io
    from i3dmm.evaluate.tables import comparison_image

    paths = np.array(metric_paths, dtype=object).reshape(len(variants), len(scans))
    tables = {
        v: pd.concat([io.read_table(f) for f in row])
        for v, row in zip(variants, paths, strict=True)
    }
    extra = {}
    if correspondence_paths:
        extra["correspondence"] = dict(
            zip(variants, map(io.read_json, correspondence_paths), strict=True)
        )
        extra["transfer"] = dict(zip(variants, map(io.read_table, transfer_paths), strict=True))
    table = ablation_table(tables, **extra)
    io.write_table(out_csv, table)
    io.write_text(out_md, ablation_markdown(table, fscore_mm))
    fits = np.array(meshes, dtype=object).reshape(len(variants), len(scans))
    rows = []
    for j, (scan, head) in enumerate(zip(scans, heads, strict=True)):
        tiles = [(f"scan {scan}", io.load_mesh(head))]
        tiles += [(VARIANT_LABELS[v], io.load_mesh(fits[i, j])) for i, v in enumerate(variants)]
        rows.append(comparison_image(tiles, size))
    io.write_image(out_png, np.concatenate(rows, axis=0))
    return table

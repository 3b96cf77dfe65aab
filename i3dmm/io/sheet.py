"""The scan sheet and the raw landmarks files: read and checked in one place."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

from i3dmm.contract import HAIRSTYLES, SCAN_ID, RawLandmarks, ScanError, parse_landmarks
from i3dmm.io.files import read_json, write_table

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "SHEET_COLUMNS",
    "SPLITS",
    "MESH_SUFFIXES",
    "read_sheet",
    "write_sheet",
    "read_raw_landmarks",
]

SHEET_COLUMNS = ("scan", "subject", "expression", "hairstyle", "split", "mesh", "landmarks")
SPLITS = ("train", "test")
MESH_SUFFIXES = (".obj", ".ply", ".glb")


def read_sheet(path: str | os.PathLike) -> pd.DataFrame:
    """Read a scan sheet (TSV); resolve ``mesh`` and ``landmarks`` relative to the sheet.

    Returns a DataFrame indexed by ``scan`` with the columns of the contract (paths joined to
    the sheet's folder) and ``missing``: for each scan, what of its files does not exist
    ("" when all do), so that a missing file is that scan's error and not the sheet's.
    Raises ``ValueError`` naming the sheet, column or scan that is wrong.
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"scan sheet {str(path)!r} does not exist")
    import pandas as pd

    df = pd.read_csv(path, sep="\t", dtype=str, keep_default_na=False, comment="#")
    missing = [c for c in SHEET_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"scan sheet {str(path)!r} lacks columns {missing}")
    bad = [s for s in df["scan"] if not SCAN_ID.match(s)]
    if bad:
        raise ValueError(f"scan sheet {str(path)!r}: scan ids must match [A-Za-z0-9_-]+: {bad}")
    dup = df["scan"][df["scan"].duplicated()].tolist()
    if dup:
        raise ValueError(f"scan sheet {str(path)!r}: duplicate scan ids {dup}")
    for row in df.itertuples():
        _check_sheet_row(path, row)
    # Relative to the sheet as given (a relative sheet gives relative paths: the project can
    # be moved without changing any input path).
    for col in ("mesh", "landmarks"):
        df[col] = [os.path.normpath(os.path.join(path.parent, p)) for p in df[col]]
    df["missing"] = [
        "; ".join(
            f"{col} file {getattr(row, col)!r} (scan sheet {str(path)!r}) does not exist"
            for col in ("mesh", "landmarks")
            if not os.path.exists(getattr(row, col))
        )
        for row in df.itertuples()
    ]
    return df.set_index("scan", drop=False)


def _check_sheet_row(path: Path, row) -> None:
    """One sheet row's values, with an error naming the sheet and the scan."""
    where = f"scan sheet {str(path)!r}, scan {row.scan!r}"
    for col in ("subject", "expression"):
        if not getattr(row, col):
            raise ValueError(f"{where}: empty {col}")
    if row.hairstyle not in HAIRSTYLES:
        raise ValueError(f"{where}: hairstyle {row.hairstyle!r} is not one of {list(HAIRSTYLES)}")
    if row.split not in SPLITS:
        raise ValueError(f"{where}: split {row.split!r} is not one of {list(SPLITS)}")
    if Path(row.mesh).suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"{where}: mesh {row.mesh!r} is not one of {list(MESH_SUFFIXES)}")
    if Path(row.landmarks).suffix.lower() != ".json":
        raise ValueError(f"{where}: landmarks {row.landmarks!r} is not a .json file")


def write_sheet(path: str | os.PathLike, df: pd.DataFrame) -> None:
    """Write a scan sheet with the contract's columns first (paths as given)."""
    cols = list(SHEET_COLUMNS) + [c for c in df.columns if c not in SHEET_COLUMNS]
    write_table(path, df[cols])


def read_raw_landmarks(scan: str, path: str | os.PathLike) -> RawLandmarks:
    """Read and check a scan's landmarks JSON; ``image`` is resolved relative to the JSON."""
    path = Path(path)
    try:
        data = read_json(path)
    except FileNotFoundError as exc:
        raise ScanError(scan, f"landmarks file {str(path)!r} does not exist") from exc
    except json.JSONDecodeError as exc:
        raise ScanError(scan, f"landmarks file {str(path)!r} is not valid JSON: {exc}") from exc
    if isinstance(data, dict) and data.get("image"):
        data = dict(data, image=str((path.parent / data["image"]).resolve()))
    lm = parse_landmarks(scan, data)
    if lm.image is not None and not Path(lm.image).exists():
        raise ScanError(scan, f"front image {lm.image!r} does not exist")
    return lm

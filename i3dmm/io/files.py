"""Atomic writers and readers of JSON, text, tables, arrays, images, checkpoints and figures."""

from __future__ import annotations

import contextlib
import glob
import json
import math
import os
import re
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from i3dmm.contract import nan_points

if TYPE_CHECKING:  # pandas costs ~0.5 s to import: only the table functions load it
    import pandas as pd

__all__ = [
    "atomic_path",
    "write_json",
    "read_json",
    "read_landmarks",
    "HeadFrame",
    "read_head_frame",
    "read_failure",
    "write_text",
    "read_text",
    "read_bytes",
    "write_table",
    "read_table",
    "write_image",
    "read_image",
    "write_npz",
    "read_npz",
    "save_torch",
    "load_torch",
    "save_figure",
]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    ``suffix`` defaults to the target's suffix so writers that pick a format by extension work.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    prefix, suffix = f".{path.name}.", suffix or path.suffix
    _remove_stale_temporaries(path.parent, prefix, suffix)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=suffix)
    os.close(fd)
    tmp = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give outputs normal permissions
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _remove_stale_temporaries(folder: Path, prefix: str, suffix: str) -> None:
    """Delete temporaries that an earlier, killed write of the same output left behind
    (``mkstemp`` names: prefix, 8 random characters, suffix). One output has one writer at a
    time (Snakemake never runs two jobs with the same output), so they are all stale."""
    stale = re.compile(re.escape(prefix) + r"[a-z0-9_]{8}" + re.escape(suffix) + "$")
    for old in folder.glob(f"{glob.escape(prefix)}*"):
        if stale.match(old.name):
            with contextlib.suppress(FileNotFoundError):
                old.unlink()


def _jsonable(obj: Any) -> Any:
    """Numpy to lists, NaN to null (strict JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON (numpy allowed; NaN written as null), atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_jsonable(obj), indent=2) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    """A JSON file's content; undecodable or malformed JSON raises ``ValueError`` naming the
    file (a missing one ``FileNotFoundError``)."""
    text = Path(path).read_text(errors="replace")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{os.fspath(path)!r} is not valid JSON: {exc}") from exc


def read_landmarks(path: str | os.PathLike, key: str = "landmarks") -> np.ndarray:
    """The landmark list ``key`` of a JSON file the pipeline wrote -> (L, 3), NaN rows."""
    data = read_json(path)
    if not isinstance(data, dict) or key not in data:
        raise ValueError(f"{os.fspath(path)!r} has no {key!r} list")
    return nan_points(data[key])


@dataclass(frozen=True)
class HeadFrame:
    """Where a preprocessed head sits: its landmarks and its transform.

    ``landmarks`` (16, 3) in model units (NaN rows for covered ears); ``matrix`` (4, 4) maps
    the raw mesh's coordinates into the model frame; ``mm_per_unit`` is millimetres per
    model unit (the dataset's scale).
    """

    landmarks: np.ndarray
    matrix: np.ndarray
    mm_per_unit: float


def read_head_frame(
    landmarks_path: str | os.PathLike, transform_path: str | os.PathLike
) -> HeadFrame:
    """The ``landmarks.json`` and ``transform.json`` of ``results/preprocessed/{scan}/``."""
    transform = read_json(transform_path)
    if not isinstance(transform, dict) or not {"matrix", "mm_per_unit"} <= set(transform):
        raise ValueError(f"{os.fspath(transform_path)!r} has no 'matrix' and 'mm_per_unit'")
    return HeadFrame(
        read_landmarks(landmarks_path),
        np.asarray(transform["matrix"], dtype=np.float64),
        float(transform["mm_per_unit"]),
    )


def read_failure(path: str | os.PathLike) -> str | None:
    """The error a failed job's log records (the last ``ERROR failed: ...`` line that
    :func:`i3dmm.log.setup_logging` writes for an uncaught exception), or None."""
    if not os.path.exists(path):
        return None
    found = None
    for line in Path(path).read_text(errors="replace").splitlines():
        _, sep, message = line.partition(" ERROR failed: ")
        if sep:
            found = message.strip()
    return found


def write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def read_text(path: str | os.PathLike, errors: str = "replace") -> str:
    """A text file's content (undecodable bytes replaced by default)."""
    return Path(path).read_text(errors=errors)


def read_bytes(path: str | os.PathLike) -> bytes:
    return Path(path).read_bytes()


def write_table(path: str | os.PathLike, df: pd.DataFrame) -> None:
    """Write a DataFrame as TSV (``.tsv``) or CSV (anything else), atomically."""
    sep = "\t" if str(path).endswith(".tsv") else ","
    with atomic_path(path) as tmp:
        df.to_csv(tmp, sep=sep, index=False)


def read_table(path: str | os.PathLike, dtype=None) -> pd.DataFrame:
    """Read a table written by :func:`write_table` (TSV for ``.tsv``, else CSV)."""
    import pandas as pd

    sep = "\t" if str(path).endswith(".tsv") else ","
    return pd.read_csv(path, sep=sep, dtype=dtype)


def write_image(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write an (H, W, 3|4) uint8 or float [0, 1] image (PNG/JPEG by suffix), atomically."""
    from PIL import Image

    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    with atomic_path(path) as tmp:
        Image.fromarray(img).save(tmp)


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image as (H, W, 3) uint8 RGB (16-bit and greyscale images by their values:
    :func:`i3dmm.contract.meshfile.rgb8_image`)."""
    from PIL import Image

    from i3dmm.contract.meshfile import rgb8_image

    with Image.open(path) as im:
        return rgb8_image(im)


def write_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """Write arrays to an (uncompressed) ``.npz`` atomically."""
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` file; a truncated or corrupt file raises ``ValueError``
    naming it (a missing one ``FileNotFoundError``)."""
    import zipfile

    try:
        with np.load(path) as data:
            return {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        raise ValueError(
            f"{os.fspath(path)!r} cannot be read as an npz archive (truncated or corrupt): "
            f"{type(exc).__name__}: {exc}"
        ) from exc


def _torch_plain(obj: Any) -> Any:
    """Numpy arrays to tensors (numeric) or lists, numpy scalars to Python numbers, inside
    dicts, lists and tuples; containers without numpy come back as they are."""
    import torch

    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "biufc":
            return torch.from_numpy(np.array(obj))
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        new = {k: _torch_plain(v) for k, v in obj.items()}
        return obj if all(new[k] is obj[k] for k in obj) else new
    if isinstance(obj, list | tuple):
        new = [_torch_plain(v) for v in obj]
        return obj if all(a is b for a, b in zip(new, obj, strict=True)) else type(obj)(new)
    return obj


def save_torch(path: str | os.PathLike, obj: Any) -> None:
    """``torch.save`` atomically (checkpoints, latents). Numpy arrays and scalars are stored as
    tensors / Python numbers, so that :func:`load_torch` (``weights_only=True``) reads them."""
    import torch

    with atomic_path(path) as tmp:
        torch.save(_torch_plain(obj), tmp)


def load_torch(path: str | os.PathLike, map_location: str = "cpu") -> Any:
    """``torch.load`` with ``weights_only=True``: plain data only (tensors, dicts, lists,
    tuples, str, numbers, None), so a crafted file cannot run code while it is read.
    A file holding anything else, and a truncated, empty or corrupt file, raises
    ``ValueError`` naming it (a missing one ``FileNotFoundError``)."""
    import pickle

    import torch

    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except pickle.UnpicklingError as err:
        lines = [ln.strip() for ln in str(err).splitlines() if "global" in ln.lower()]
        why = lines[0] if lines else type(err).__name__
        raise ValueError(
            f"{str(path)!r} holds more than plain tensors, dicts, lists, str and numbers; "
            f"refusing to load it ({why})"
        ) from err
    except (OSError, EOFError, RuntimeError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise ValueError(
            f"{str(path)!r} cannot be read as a torch file (empty, truncated or corrupt): "
            f"{type(err).__name__}: {first}"
        ) from err


def save_figure(path: str | os.PathLike, fig) -> None:
    """Save a matplotlib figure atomically and close it."""
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)

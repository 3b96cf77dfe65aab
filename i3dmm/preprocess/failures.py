"""Failure records of per-scan steps: one scan's failure never blocks the others.

A per-scan step that fails on a scan's input (:class:`i3dmm.contract.ScanError`) writes a small
record (scan, step, error, the signature of the scan's raw files and the step's settings) before
it stops. The workflow reads the records when it builds its plan: a scan whose record is
current (same raw files, same settings) is left out of alignment, training and the tables and
listed as failed; once its files or the step's settings change, the record is stale and the scan
comes back by itself. Steps before alignment may also finish a failed training scan with empty
placeholder outputs (``placeholders``), so that the alignment of the others runs in the same
invocation; a zero-byte input tells a step that its scan failed upstream.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from i3dmm import io
from i3dmm.contract import ScanError

log = logging.getLogger(__name__)
PathLike = str | os.PathLike


def raw_scan_files(mesh: PathLike, landmarks: PathLike) -> list[str]:
    """A raw scan's files: the mesh, its OBJ material files and textures, the landmarks JSON
    and the photo it names (each as given, existing or not)."""
    files = [str(mesh), str(landmarks)]
    mesh = Path(mesh)
    if mesh.suffix.lower() == ".obj" and mesh.is_file():
        with open(mesh, errors="replace") as f:
            for line in f:
                if line.startswith("mtllib"):
                    mtl = mesh.parent / line.split(maxsplit=1)[1].strip()
                    files.append(str(mtl))
                    if mtl.is_file():
                        for m in mtl.read_text(errors="replace").splitlines():
                            if m.strip().startswith("map_Kd"):
                                files.append(str(mtl.parent / m.split(maxsplit=1)[1].strip()))
    with contextlib.suppress(OSError, ValueError, AttributeError):
        image = io.read_json(landmarks).get("image")
        if image:
            files.append(str(Path(landmarks).parent / image))
    return files


def signature(files: Sequence[PathLike]) -> list[list]:
    """(path, size, mtime in ns) of each file (size -1 where it does not exist)."""
    out = []
    for path in files:
        try:
            st = os.stat(path)
            out.append([str(path), st.st_size, st.st_mtime_ns])
        except OSError:
            out.append([str(path), -1, 0])
    return out


def write_failure(
    path: PathLike, scan: str, step: str, error: str, files: Sequence[PathLike], settings: Any
) -> None:
    """Write the failure record of ``scan`` at ``step`` (``settings``: the step's config and
    code version, plain data)."""
    record = {
        "scan": scan,
        "step": step,
        "error": error,
        "files": signature(files),
        "settings": settings,
    }
    io.write_json(path, record)


def current_failure(
    path: PathLike, files: Sequence[PathLike], settings_of: dict[str, Any]
) -> dict | None:
    """The failure record at ``path`` if it is current: it lists the scan's ``files`` (the
    sheet's mesh and landmarks), the files it lists are unchanged, and the failed step's
    settings (``settings_of[step]``) are as recorded; else None (no record, or a stale one)."""
    if not os.path.exists(path):
        return None
    try:
        record = io.read_json(path)
        step, recorded = record["step"], record["files"]
        paths = [r[0] for r in recorded]
    except (ValueError, KeyError, TypeError, IndexError):
        return None
    if not {str(f) for f in files} <= set(paths) or recorded != signature(paths):
        return None
    if step in settings_of and io_plain(settings_of[step]) != record.get("settings"):
        return None
    return record


def io_plain(value: Any) -> Any:
    """``value`` as it reads back from JSON (tuples as lists), for comparisons with a record."""
    import json

    return json.loads(json.dumps(value, default=str))


def clear_failure(path: PathLike, step: str) -> None:
    """Remove the failure record at ``path`` if it was written by ``step`` (it succeeded)."""
    with contextlib.suppress(FileNotFoundError, ValueError, KeyError, TypeError):
        if io.read_json(path)["step"] == step:
            os.remove(path)


def failed_upstream(inputs: Sequence[PathLike]) -> bool:
    """Whether any of ``inputs`` is a zero-byte placeholder of a failed scan."""
    return any(os.path.exists(p) and os.path.getsize(p) == 0 for p in inputs)


def write_placeholders(outputs: Sequence[PathLike]) -> None:
    """Empty (zero-byte) ``outputs``: the step finished a scan that failed."""
    for out in outputs:
        io.write_text(out, "")


@contextlib.contextmanager
def recording_failure(
    record: PathLike,
    scan: str,
    step: str,
    raw: Sequence[PathLike],
    settings: Any,
    placeholders: Sequence[PathLike] = (),
) -> Iterator[None]:
    """Run one step of one scan: a :class:`ScanError` writes the failure record ``record``
    (with the signature of the scan's ``raw`` mesh and landmarks and the files they name:
    :func:`raw_scan_files`); with ``placeholders`` the step then finishes with those as empty
    outputs, else the error goes on. Success removes a record this step wrote before."""
    try:
        yield
    except ScanError as exc:
        write_failure(record, scan, step, str(exc), raw_scan_files(*raw), settings)
        if not placeholders:
            raise
        log.error("failed: %s", exc)
        log.warning("%s: left out of alignment and training (failure record %s)", scan, record)
        write_placeholders(placeholders)
    else:
        clear_failure(record, step)

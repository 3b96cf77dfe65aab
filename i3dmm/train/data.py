"""Training data: every training scan's samples in memory, seeded epoch batches."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from i3dmm import io
from i3dmm.geometry.frame import common_scale
from i3dmm.model.checkpoint import LatentIndex

# ---------------------------------------------------------------------------------------------
# Data


@dataclass
class TrainData:
    """All training samples in memory; per scan ``points`` (N_k, 3), ``sdf`` (N_k,),
    ``rgb`` (N_k, 3), and ``landmarks`` (n, 16, 3) with NaN rows for covered ears.
    ``positive``/``negative`` hold each scan's sample indices with SDF > 0 / SDF <= 0."""

    scans: list[str]
    points: list[torch.Tensor]
    sdf: list[torch.Tensor]
    rgb: list[torch.Tensor]
    landmarks: torch.Tensor
    #: The frame's millimetres per unit recorded in the sample files (None: not recorded).
    mm_per_unit: float | None = None
    positive: list[torch.Tensor] = field(init=False)
    negative: list[torch.Tensor] = field(init=False)

    def __post_init__(self) -> None:
        self.positive = [torch.nonzero(s > 0)[:, 0] for s in self.sdf]
        self.negative = [torch.nonzero(s <= 0)[:, 0] for s in self.sdf]


def load_training_data(index: LatentIndex, sample_paths: Mapping[str, str | os.PathLike]):
    """Read ``results/samples/{scan}.npz`` of every training scan of ``index``."""
    missing = [s for s in index.scans if s not in sample_paths]
    if missing:
        raise ValueError(f"sample_paths lacks training scans {missing}")
    pts, sdf, rgb, lms, scales = [], [], [], [], []
    for scan in index.scans:
        d = io.read_npz(sample_paths[scan])
        for key in ("points", "sdf", "rgb", "landmarks"):
            if key not in d:
                raise ValueError(f"samples of scan {scan!r} lack key {key!r}")
        n = len(d["points"])
        if d["points"].shape != (n, 3) or d["sdf"].shape != (n,) or d["rgb"].shape != (n, 3):
            raise ValueError(f"samples of scan {scan!r}: points/sdf/rgb shapes disagree")
        if n == 0 or d["landmarks"].shape != (16, 3):
            raise ValueError(f"samples of scan {scan!r}: no points or landmarks not (16, 3)")
        pts.append(torch.from_numpy(np.asarray(d["points"], np.float32)))
        sdf.append(torch.from_numpy(np.asarray(d["sdf"], np.float32)))
        rgb.append(torch.from_numpy(np.asarray(d["rgb"], np.float32)))
        lms.append(np.asarray(d["landmarks"], np.float32))
        scales.append(float(d["mm_per_unit"]) if "mm_per_unit" in d else None)
    known = [s for s in scales if s is not None]
    if known and len(known) != len(scales):
        raise ValueError("some training sample files record mm_per_unit and others do not")
    scale = common_scale(known, "training samples") if known else None
    return TrainData(list(index.scans), pts, sdf, rgb, torch.from_numpy(np.stack(lms)), scale)


def _generator(*key: int) -> torch.Generator:
    state = np.random.SeedSequence([int(k) for k in key]).generate_state(2)
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))


def epoch_batches(n_scans: int, batch: int, seed: int, epoch: int) -> list[list[int]]:
    """One epoch's mini-batches of scan rows: a seeded permutation cut into ``batch``-sized
    pieces, the last one filled up from the start of the permutation (all equally big)."""
    perm = torch.randperm(n_scans, generator=_generator(seed, 1, epoch)).tolist()
    n_batches = math.ceil(n_scans / batch)
    padded = perm + perm[: n_batches * batch - n_scans]
    return [padded[i * batch : (i + 1) * batch] for i in range(n_batches)]


def balanced_indices(
    positive: torch.Tensor, negative: torch.Tensor, samples: int, generator: torch.Generator
) -> torch.Tensor:
    """``samples`` indices drawn with replacement, ``samples // 2`` from ``positive`` and the
    rest from ``negative`` (DeepSDF/official loader: half positive, half negative SDF); all
    from one side when the other is empty. (P,), (Q,) long -> (samples,) long."""
    if len(positive) + len(negative) == 0:
        raise ValueError("balanced_indices needs at least one sample")
    n_pos = samples // 2 if len(positive) and len(negative) else (samples if len(positive) else 0)
    pos = positive[torch.randint(max(len(positive), 1), (n_pos,), generator=generator)]
    neg = negative[torch.randint(max(len(negative), 1), (samples - n_pos,), generator=generator)]
    return torch.cat([pos, neg])


def gather_batch(
    data: TrainData,
    rows: list[int],
    slots: list[int],
    samples: int,
    key: tuple[int, ...],
    device: torch.device,
    landmark_rows: Sequence[int] = (),
) -> dict[str, torch.Tensor]:
    """``samples`` random samples (with replacement, half SDF > 0, half <= 0) of each scan in
    ``rows``.

    The scan in slot ``slots[i]`` of a global batch draws from a generator seeded by
    ``key + (slot,)``, so the draw does not depend on how the batch is split over processes.
    Returns points (B, S, 3), sdf (B, S), rgb (B, S, 3), landmarks (B + E, 16, 3), scan_rows
    (B + E,): the E ``landmark_rows`` (scans for the landmark term only) come after the B.
    """
    pts, sdf, rgb = [], [], []
    for r, slot in zip(rows, slots, strict=True):
        gen = _generator(*key, slot)
        idx = balanced_indices(data.positive[r], data.negative[r], samples, gen)
        pts.append(data.points[r][idx])
        sdf.append(data.sdf[r][idx])
        rgb.append(data.rgb[r][idx])
    return {
        "points": torch.stack(pts).to(device),
        "sdf": torch.stack(sdf).to(device),
        "rgb": torch.stack(rgb).to(device),
        "landmarks": data.landmarks[list(rows) + list(landmark_rows)].to(device),
        "scan_rows": torch.tensor(
            list(rows) + list(landmark_rows), dtype=torch.long, device=device
        ),  # fmt: skip
    }


def landmark_extra_rows(n_scans: int, batch: list[int], extra: int, key: tuple[int, ...]):
    """``extra`` scan rows not in ``batch`` (fewer if there are not that many), a seeded draw
    (generator ``key``) -> list of rows (the landmark-only scans of one step)."""
    others = torch.tensor(sorted(set(range(n_scans)) - set(batch)), dtype=torch.long)
    if extra <= 0 or len(others) == 0:
        return []
    pick = torch.randperm(len(others), generator=_generator(*key))[:extra]
    return others[pick].tolist()

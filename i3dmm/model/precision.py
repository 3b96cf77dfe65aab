"""Where bf16 autocast pays: one decision for training, fitting, extraction and rendering.

bf16 matmuls are fast only where the hardware has them: CUDA GPUs with bf16 support, and CPUs
with AMX or AVX512-BF16. Elsewhere PyTorch emulates them, and the MLPs run several times slower
than in fp32 (measured on a 2-core AVX512 Xeon without either: a 2048 x 512 x 512 matmul at
130 GFLOP/s in fp32 and 34 in bf16; one demo training step 4.0 s in fp32 and 10.1 s in bf16).
"""

from __future__ import annotations

from typing import Literal

import torch

Precision = Literal["auto", "bf16", "fp32"]


def native_bf16(device: torch.device | str) -> bool:
    """True where ``device`` runs bf16 matmuls natively (CUDA with bf16; CPU with AMX or
    AVX512-BF16)."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type != "cpu":
        return False
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in probes)


def autocast_dtype(precision: Precision, device: torch.device | str) -> torch.dtype | None:
    """The autocast dtype for ``precision`` on ``device``: bf16 for ``bf16``, None (fp32, no
    autocast) for ``fp32``, and for ``auto`` bf16 where :func:`native_bf16`, else None."""
    if precision not in ("auto", "bf16", "fp32"):
        raise ValueError(f"precision must be auto, bf16 or fp32, got {precision!r}")
    if precision == "auto":
        return torch.bfloat16 if native_bf16(device) else None
    return None if precision == "fp32" else torch.bfloat16


def autocast(device: torch.device | str, enabled: bool):
    """The context for a network pass: bf16 autocast if ``enabled`` and the device runs bf16
    natively, else plain fp32 (``enabled`` = a config's ``autocast: true``, i.e. "auto")."""
    device = torch.device(device)
    dtype = autocast_dtype("auto" if enabled else "fp32", device)
    return torch.autocast(device.type, dtype=dtype or torch.float32, enabled=dtype is not None)

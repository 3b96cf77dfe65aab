"""The i3DMM networks: positional encoding, RefNet, DeformNet and ColorNet.

The latent tables live in :mod:`i3dmm.model.latents`.

Shapes: ``B`` scans, ``N`` points per scan, ``P = 3 + 6 F`` encoded coordinates, ``Dg``/``Dc``
geometry/colour code sizes. All three networks are fully connected with ReLU after every hidden
layer (Yenamandra et al. 2021, "Network Architecture"); facts the paper leaves open follow the
official code (tarun738/i3DMM): NeRF encoding with frequencies ``2^0 .. 2^(F-1)`` and the raw
coordinates included, weight normalisation (official: on every hidden layer; here on the output
layer too), ``tanh`` on the RefNet output, and ``[code, encoding]`` re-injected (DeepSDF style)
into the input of the hidden layers listed in ``*_latent_in``.

Speed: the code part of every layer that takes ``[code, encoding]`` is computed once per scan,
``(B, Dz) @ W_z^T``, and enters the per-point matmul through B one-hot columns, so the
per-point matmuls only see the hidden activations, the encoding and B indicator columns. This
is exact (same weights as the concatenated layer) and lets one matmul serve all ``B x N``
points of a batch; on CPU bias and ReLU are fused into the oneDNN matmul.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from i3dmm.model.config import LATENT_TABLES, ModelConfig
from i3dmm.model.precision import native_bf16

__all__ = ["ModelConfig", "LATENT_TABLES", "I3DMM"]


def positional_encoding(x: torch.Tensor, n_frequencies: int) -> torch.Tensor:
    """NeRF encoding ``[x, sin(x), cos(x), sin(2x), cos(2x), ..., cos(2^(F-1) x)]``.

    ``x`` (..., 3) -> (..., 3 + 6 F), same dtype.
    """
    if x.shape[-1] != 3:
        raise ValueError(f"x must have shape (..., 3), got {tuple(x.shape)}")
    if n_frequencies < 0:
        raise ValueError(f"n_frequencies must be >= 0, got {n_frequencies}")
    parts = [x]
    for k in range(n_frequencies):
        xf = x * float(2**k)
        parts += [torch.sin(xf), torch.cos(xf)]
    return torch.cat(parts, dim=-1)


class WNLinear(nn.Module):
    """Linear layer with optional weight normalisation ``W = g v / ||v||`` (row-wise).

    Holds ``v`` (out, in), ``g`` (out,) and ``bias`` (out,); initialised like ``nn.Linear``
    with ``g = ||v||`` so that ``W = v`` at the start. :meth:`weight` is the effective matrix.
    """

    def __init__(self, in_dim: int, out_dim: int, weight_norm: bool, generator: torch.Generator):
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)
        v = (torch.rand(out_dim, in_dim, generator=generator) * 2 - 1) * bound
        b = (torch.rand(out_dim, generator=generator) * 2 - 1) * bound
        self.v = nn.Parameter(v)
        self.bias = nn.Parameter(b)
        self.weight_norm = weight_norm
        if weight_norm:
            self.g = nn.Parameter(v.norm(dim=1))

    def weight(self) -> torch.Tensor:
        """The effective (out, in) weight."""
        if not self.weight_norm:
            return self.v
        return self.v * (self.g / self.v.norm(dim=1)).unsqueeze(1)


class _LinearReLU(torch.autograd.Function):
    """relu(x @ w^T + b) on CPU with bias and ReLU fused into the oneDNN matmul.

    ``x`` (M, K), ``w`` (N, K), ``b`` (N,), all one dtype -> (M, N). The backward masks the
    incoming gradient with the saved output and runs the two matmuls of a linear layer.
    """

    @staticmethod
    def forward(ctx, x, w, b):
        y = torch.ops.mkldnn._linear_pointwise(x, w, b, "relu", [], "")
        ctx.save_for_backward(x, w, y)
        return y

    @staticmethod
    def backward(ctx, grad):
        x, w, y = ctx.saved_tensors
        g = torch.ops.aten.threshold_backward(grad, y, 0)
        grad_x = g @ w if ctx.needs_input_grad[0] else None
        return grad_x, g.t() @ x, g.sum(0)


def linear_relu(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """relu(x @ w^T + b) for x (..., K), w (N, K), b (N,), all one dtype -> (..., N).

    On CPU one fused oneDNN call (fp32; bf16 where the CPU runs it natively: oneDNN has no
    bf16 matmul on others); elsewhere ``F.relu(F.linear(...))``.
    """
    fused = x.device.type == "cpu" and torch.backends.mkldnn.is_available()
    if not fused or x.dtype not in (torch.float32, torch.bfloat16):
        return F.relu(F.linear(x, w, b))
    if x.dtype == torch.bfloat16 and not native_bf16("cpu"):
        return F.relu(F.linear(x, w, b))
    shape = x.shape
    with torch.autocast("cpu", enabled=False):
        y = _LinearReLU.apply(x.reshape(-1, shape[-1]), w, b)
    return y.reshape(*shape[:-1], w.shape[0])


def compute_dtype(x: torch.Tensor) -> torch.dtype:
    """The dtype matmuls run in: the autocast dtype when autocast is on, else ``x``'s."""
    if torch.is_autocast_enabled(x.device.type):
        return torch.get_autocast_dtype(x.device.type)
    return x.dtype


class LatentMLP(nn.Module):
    """ReLU MLP on an encoding ``e`` (B, N, P) conditioned on one code ``z`` (B, D) per scan.

    Layer 0 sees ``[z, e]``; hidden layer ``i`` in ``latent_in`` sees ``[h, z, e]``; the other
    hidden layers see ``h``; the output layer is linear (``out_dim``). ``latent_dim = 0`` gives
    an unconditioned MLP (RefNet).

    The code part ``W_z z`` of such a layer is one row per scan; it is applied as B extra input
    columns holding the one-hot scan indicator, whose weight columns are ``(W_z z)^T``
    (N, B), so each layer stays one fused matmul + bias + ReLU over all B x N points.
    """

    #: Above this many scans per call the per-scan part is broadcast-added (no one-hot columns).
    max_onehot_scans = 32

    def __init__(
        self,
        enc_dim: int,
        latent_dim: int,
        hidden: tuple[int, ...],
        latent_in: tuple[int, ...],
        out_dim: int,
        weight_norm: bool,
        generator: torch.Generator,
    ):
        super().__init__()
        self.enc_dim = enc_dim
        self.latent_dim = latent_dim
        self.latent_in = tuple(latent_in)
        layers = []
        prev = 0
        for i, width in enumerate(hidden):
            takes_input = i == 0 or i in self.latent_in
            in_dim = prev + (latent_dim + enc_dim if takes_input else 0)
            layers.append(WNLinear(in_dim, width, weight_norm, generator))
            prev = width
        self.hidden = nn.ModuleList(layers)
        self.out = WNLinear(prev, out_dim, weight_norm, generator)

    def forward(self, enc: torch.Tensor, z: torch.Tensor | None) -> torch.Tensor:
        """``enc`` (B, N, P), ``z`` (B, D) or None -> (B, N, out_dim) in the compute dtype."""
        dt = compute_dtype(enc)
        b, n = enc.shape[:2]
        enc = enc.to(dt)
        onehot = 0 < self.latent_dim and b <= self.max_onehot_scans
        if onehot:
            eye = torch.eye(b, dtype=dt, device=enc.device)[:, None, :].expand(b, n, b)
            enc = torch.cat([enc, eye], dim=-1)  # (B, N, P + B)
        h = None
        for i, layer in enumerate(self.hidden):
            w = layer.weight().to(dt)
            bias = layer.bias.to(dt)
            if i == 0 or i in self.latent_in:
                n_h = 0 if h is None else h.shape[-1]
                x_in = enc if h is None else torch.cat([h, enc], dim=-1)
                if not self.latent_dim:
                    h = linear_relu(x_in, w, bias)
                    continue
                w_z = w[:, n_h : n_h + self.latent_dim]
                w_pts = torch.cat([w[:, :n_h], w[:, n_h + self.latent_dim :]], dim=1)
                per_scan = z.to(dt) @ w_z.t()  # (B, width): the code's part, once per scan
                if onehot:
                    h = linear_relu(x_in, torch.cat([w_pts, per_scan.t()], dim=1), bias)
                else:  # many scans: broadcast the per-scan part instead
                    h = F.relu(F.linear(x_in, w_pts, bias) + per_scan[:, None, :])
            else:
                h = linear_relu(h, w, bias)
        return F.linear(h, self.out.weight().to(dt), self.out.bias.to(dt))


def _as_batched(x: torch.Tensor, z: torch.Tensor | None, dim: int | None, what: str):
    """Accept (B, N, 3) with (B, D) or (N, 3) with (D,); return batched views and a flag."""
    if x.ndim == 2 and x.shape[-1] == 3:
        if z is not None and z.ndim != 1:
            raise ValueError(f"{what}: with x of shape (N, 3) the code must be 1-D")
        x = x.unsqueeze(0)
        z = None if z is None else z.unsqueeze(0)
        single = True
    elif x.ndim == 3 and x.shape[-1] == 3:
        single = False
    else:
        raise ValueError(f"{what}: x must have shape (B, N, 3) or (N, 3), got {tuple(x.shape)}")
    if z is not None:
        if z.ndim != 2 or z.shape[0] != x.shape[0] or z.shape[1] != dim:
            raise ValueError(
                f"{what}: code must have shape ({x.shape[0]}, {dim}), got {tuple(z.shape)}"
            )
    return x, z, single


class I3DMM(nn.Module):
    """RefNet + DeformNet + ColorNet (no latents: those live in :class:`LatentTables`).

    ``s(x) = f_r(x + delta)``, ``delta = f_s(x, z_geo)``, ``rgb = f_c(x + delta, z_col)``.
    """

    def __init__(self, cfg: ModelConfig, seed: int = 0):
        super().__init__()
        cfg.check()
        self.cfg = cfg
        #: The SDF clamp (model units) the weights were trained with: set by the trainer and by
        #: ``load_checkpoint``; mesh extraction reads it (``extract.sdf_clamp: null``).
        self.trained_clamp: float | None = None
        self.geo_dim = cfg.geo_dim
        self.col_dim = cfg.col_dim
        self.enc_dim = 3 + 6 * cfg.n_frequencies
        gen = torch.Generator().manual_seed(seed)
        wn = cfg.weight_norm
        self.ref_net = LatentMLP(self.enc_dim, 0, cfg.ref_hidden, (), 1, wn, gen)
        self.deform_net = LatentMLP(
            self.enc_dim, self.geo_dim, cfg.deform_hidden, cfg.deform_latent_in, 3, wn, gen
        )
        self.color_net = LatentMLP(
            self.enc_dim, self.col_dim, cfg.color_hidden, cfg.color_latent_in, 3, wn, gen
        )

    def _enc(self, x: torch.Tensor) -> torch.Tensor:
        return positional_encoding(x, self.cfg.n_frequencies)

    def deform(self, x: torch.Tensor, z_geo: torch.Tensor) -> torch.Tensor:
        """Displacement to the reference: x (B, N, 3), z_geo (B, Dg) -> delta (B, N, 3) fp32.

        Also (N, 3) with (Dg,) -> (N, 3).
        """
        xb, zb, single = _as_batched(x, z_geo, self.geo_dim, "deform")
        delta = self.deform_net(self._enc(xb), zb).float()
        return delta[0] if single else delta

    def reference_sdf(self, x_ref: torch.Tensor) -> torch.Tensor:
        """SDF of the reference shape: x_ref (B, N, 3) -> (B, N) fp32; (N, 3) -> (N,)."""
        xb, _, single = _as_batched(x_ref, None, None, "reference_sdf")
        s = self.ref_net(self._enc(xb), None)[..., 0].float()
        if self.cfg.ref_tanh:
            s = torch.tanh(s)
        return s[0] if single else s

    def color(self, x_ref: torch.Tensor, z_col: torch.Tensor) -> torch.Tensor:
        """RGB (unbounded; targets in [0, 1]) at reference points: (B, N, 3), (B, Dc) -> (B, N, 3).

        Also (N, 3) with (Dc,) -> (N, 3).
        """
        xb, zb, single = _as_batched(x_ref, z_col, self.col_dim, "color")
        rgb = self.color_net(self._enc(xb), zb).float()
        return rgb[0] if single else rgb

    def forward(
        self, x: torch.Tensor, z_geo: torch.Tensor, z_col: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """x (B, N, 3), z_geo (B, Dg), z_col (B, Dc) -> {sdf (B, N), rgb (B, N, 3), delta}.

        Also (N, 3) with 1-D codes (outputs without the B axis).
        """
        delta = self.deform(x, z_geo)
        x_ref = x + delta
        return {
            "sdf": self.reference_sdf(x_ref),
            "rgb": self.color(x_ref, z_col),
            "delta": delta,
        }


def parameter_counts(model: I3DMM) -> dict[str, int]:
    """Number of trainable parameters per network (and ``total``)."""
    counts = {
        name: sum(p.numel() for p in getattr(model, name).parameters())
        for name in ("ref_net", "deform_net", "color_net")
    }
    counts["total"] = sum(counts.values())
    return counts

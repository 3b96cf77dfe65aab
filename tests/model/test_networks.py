"""Networks and latent tables (i3dmm.model.networks, i3dmm.model.latents)."""

import math

import pytest
import torch
import torch.nn.functional as F

from i3dmm.config import from_mapping
from i3dmm.model.latents import LATENT_TABLES, LatentTables
from i3dmm.model.networks import (
    I3DMM,
    ModelConfig,
    parameter_counts,
    positional_encoding,
)

SMALL = ModelConfig(
    ref_hidden=(32, 32),
    deform_hidden=(32, 32, 32),
    deform_latent_in=(2,),
    color_hidden=(32, 32, 32),
    color_latent_in=(1,),
    geo_id_dim=4,
    geo_ex_dim=3,
    geo_h_dim=2,
    col_id_dim=5,
    col_h_dim=1,
)


def test_positional_encoding_layout():
    x = torch.tensor([[0.5, -1.0, 2.0]])
    e = positional_encoding(x, 2)
    assert e.shape == (1, 15)
    assert torch.equal(e[:, :3], x)
    assert torch.allclose(e[:, 3:6], torch.sin(x)) and torch.allclose(e[:, 6:9], torch.cos(x))
    assert torch.allclose(e[:, 9:12], torch.sin(2 * x)) and torch.allclose(
        e[:, 12:], torch.cos(2 * x)
    )
    assert positional_encoding(torch.zeros(2, 5, 3), 6).shape == (2, 5, 39)
    with pytest.raises(ValueError, match="x"):
        positional_encoding(torch.zeros(4, 2), 6)


def test_config_from_mapping_and_checks():
    cfg = from_mapping(ModelConfig, {"deform_hidden": [8, 8], "deform_latent_in": [1]})
    assert cfg.deform_hidden == (8, 8) and cfg.geo_dim == 3 * 64
    with pytest.raises(ValueError, match="unknown"):
        from_mapping(ModelConfig, {"hidden": 3})
    with pytest.raises(ValueError, match="deform_latent_in"):
        from_mapping(ModelConfig, {"deform_hidden": [8, 8], "deform_latent_in": [2]})


def test_forward_shapes_and_unbatched_form():
    m = I3DMM(SMALL, seed=0)
    assert (m.geo_dim, m.col_dim) == (9, 6)
    x = torch.rand(2, 7, 3)
    zg, zc = torch.randn(2, 9), torch.randn(2, 6)
    out = m(x, zg, zc)
    assert out["sdf"].shape == (2, 7) and out["rgb"].shape == (2, 7, 3)
    assert out["delta"].shape == (2, 7, 3)
    single = m(x[1], zg[1], zc[1])
    for k in out:
        assert torch.allclose(single[k], out[k][1], atol=1e-6)
    assert torch.allclose(out["sdf"], m.reference_sdf(x + out["delta"]))
    with pytest.raises(ValueError, match="code"):
        m.deform(x, torch.randn(2, 8))
    with pytest.raises(ValueError, match="x"):
        m.color(torch.rand(2, 7, 2), zc)


def test_split_latent_layer_equals_concatenated_input():
    """The per-scan code part of a layer is exactly the DeepSDF concatenation [z, e]."""
    m = I3DMM(SMALL, seed=1)
    net = m.deform_net
    x = torch.rand(3, 5, 3)
    z = torch.randn(3, 9)
    e = positional_encoding(x, SMALL.n_frequencies)
    zb = z[:, None, :].expand(3, 5, 9)
    h = F.relu(F.linear(torch.cat([zb, e], -1), net.hidden[0].weight(), net.hidden[0].bias))
    h = F.relu(F.linear(h, net.hidden[1].weight(), net.hidden[1].bias))
    inp = torch.cat([h, zb, e], -1)
    h = F.relu(F.linear(inp, net.hidden[2].weight(), net.hidden[2].bias))
    ref = F.linear(h, net.out.weight(), net.out.bias)
    assert torch.allclose(m.deform(x, z), ref, atol=1e-5)


def test_weight_norm_starts_at_v_and_is_scale_invariant():
    m = I3DMM(SMALL, seed=0)
    layer = m.ref_net.hidden[0]
    assert torch.allclose(layer.weight(), layer.v, atol=1e-6)
    with torch.no_grad():
        layer.v.mul_(3.0)
    assert torch.allclose(layer.weight(), layer.v / 3.0, atol=1e-6)


def test_seeded_initialisation():
    a, b, c = I3DMM(SMALL, seed=3), I3DMM(SMALL, seed=3), I3DMM(SMALL, seed=4)
    pa, pb, pc = (torch.cat([p.flatten() for p in m.parameters()]) for m in (a, b, c))
    assert torch.equal(pa, pb) and not torch.equal(pa, pc)


def test_parameter_counts():
    cfg = ModelConfig(
        n_frequencies=0, ref_hidden=(4,), deform_hidden=(4,), color_hidden=(4,),
        deform_latent_in=(), color_latent_in=(), weight_norm=False,
        geo_id_dim=1, geo_ex_dim=1, geo_h_dim=1, col_id_dim=1, col_h_dim=1,
    )  # fmt: skip
    counts = parameter_counts(I3DMM(cfg))
    assert counts["ref_net"] == 3 * 4 + 4 + 4 * 1 + 1
    assert counts["deform_net"] == 6 * 4 + 4 + 4 * 3 + 3
    assert counts["color_net"] == 5 * 4 + 4 + 4 * 3 + 3
    assert counts["total"] == sum(counts[k] for k in ("ref_net", "deform_net", "color_net"))


def test_latent_tables_codes_and_split():
    t = LatentTables(3, 2, 4, 3, SMALL, seed=0)
    ids = {k: torch.tensor([0, 1]) for k in LATENT_TABLES}
    ids["geo_h"] = torch.tensor([3, 2])
    z_geo, z_col = t.codes(ids)
    assert z_geo.shape == (2, 9) and z_col.shape == (2, 6)
    parts = t.split_geo(z_geo)
    assert torch.equal(parts["geo_id"], t.geo_id.weight[:2])
    assert torch.equal(parts["geo_ex"], t.geo_ex.weight[:2])
    assert torch.equal(parts["geo_h"], t.geo_h.weight[[3, 2]])
    assert torch.equal(t.split_col(z_col)["col_h"], t.col_h.weight[:2])
    std = torch.cat([getattr(t, k).weight.flatten() for k in LATENT_TABLES]).std()
    assert math.isclose(float(std.detach()), SMALL.latent_init_std, rel_tol=0.5)
    with pytest.raises(ValueError, match="ids"):
        t.codes({"geo_id": ids["geo_id"]})
    with pytest.raises(ValueError, match="z_geo"):
        t.split_geo(z_col)


def test_renormalize_projects_long_rows_only():
    t = LatentTables(2, 1, 4, 3, SMALL, seed=0)
    with torch.no_grad():
        t.geo_id.weight.copy_(torch.tensor([[3.0, 4, 0, 0], [0.1, 0, 0, 0]]))
    t.renormalize_(1.0)
    assert torch.allclose(t.geo_id.weight.norm(dim=1), torch.tensor([1.0, 0.1]))


def test_gradients_reach_every_network_and_table():
    m = I3DMM(SMALL, seed=0)
    t = LatentTables(2, 2, 4, 3, SMALL, seed=0)
    ids = {k: torch.tensor([0, 1]) for k in LATENT_TABLES}
    z_geo, z_col = t.codes(ids)
    out = m(torch.rand(2, 50, 3) - 0.5, z_geo, z_col)
    (out["sdf"].sum() + out["rgb"].sum()).backward()
    for name in LATENT_TABLES:
        assert getattr(t, name).weight.grad.abs().sum() > 0, name
    for name, p in m.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_bf16_autocast_close_to_fp32():
    m = I3DMM(SMALL, seed=0)
    x, zg, zc = torch.rand(2, 64, 3), torch.randn(2, 9) * 0.1, torch.randn(2, 6) * 0.1
    ref = m(x, zg, zc)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        low = m(x, zg, zc)
    assert low["sdf"].dtype == torch.float32
    assert torch.allclose(low["sdf"], ref["sdf"], atol=0.02)


def test_fused_linear_relu_matches_autograd_reference():
    from i3dmm.model.networks import linear_relu

    gen = torch.Generator().manual_seed(0)
    x = torch.randn(2, 50, 7, generator=gen).requires_grad_(True)
    w = torch.randn(5, 7, generator=gen).requires_grad_(True)
    b = torch.randn(5, generator=gen).requires_grad_(True)
    y = linear_relu(x, w, b)
    g = torch.randn(2, 50, 5, generator=gen)
    grads = torch.autograd.grad(y, (x, w, b), g)
    x2, w2, b2 = (t.detach().clone().requires_grad_(True) for t in (x, w, b))
    y2 = F.relu(F.linear(x2, w2, b2))
    grads2 = torch.autograd.grad(y2, (x2, w2, b2), g)
    assert torch.allclose(y, y2, atol=1e-5)
    for a, r in zip(grads, grads2, strict=True):
        assert torch.allclose(a, r, atol=1e-4)


def test_many_scans_path_equals_one_hot_path():
    m = I3DMM(SMALL, seed=2)
    x, z = torch.rand(4, 9, 3), torch.randn(4, 9)
    onehot = m.deform(x, z)
    m.deform_net.max_onehot_scans = 2  # 4 scans > 2: broadcast path
    assert torch.allclose(m.deform(x, z), onehot, atol=1e-5)


def test_auto_precision_takes_bf16_only_where_the_device_runs_it_natively(monkeypatch):
    """``auto`` (and ``autocast: true`` of fit/extract) = bf16 on AMX / AVX512-BF16 CPUs,
    fp32 on CPUs that would emulate it; ``bf16`` / ``fp32`` are obeyed."""
    from i3dmm.model import precision

    for amx, avx in ((True, False), (False, True), (False, False)):
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda v=amx: v, raising=False)
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda v=avx: v, raising=False)
        native = amx or avx
        assert precision.native_bf16("cpu") is native
        assert precision.autocast_dtype("auto", "cpu") == (torch.bfloat16 if native else None)
        assert precision.autocast_dtype("bf16", "cpu") == torch.bfloat16
        assert precision.autocast_dtype("fp32", "cpu") is None
        with precision.autocast("cpu", True):
            y = torch.nn.Linear(4, 4)(torch.ones(2, 4))
        assert y.dtype == (torch.bfloat16 if native else torch.float32)
        with precision.autocast("cpu", False):
            assert torch.nn.Linear(4, 4)(torch.ones(2, 4)).dtype == torch.float32
    with pytest.raises(ValueError, match="precision"):
        precision.autocast_dtype("half", "cpu")

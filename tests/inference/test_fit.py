"""Latent fitting recovers the codes that generated the samples; the network stays frozen."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from i3dmm.config import from_mapping
from i3dmm.inference.fit import FitConfig, fit_latents
from i3dmm.model.losses import LossWeights
from i3dmm.model.networks import I3DMM, ModelConfig

TINY = ModelConfig(
    n_frequencies=2,
    ref_hidden=(32, 32),
    deform_hidden=(32, 32),
    deform_latent_in=(),
    color_hidden=(32, 32),
    color_latent_in=(),
    geo_id_dim=2,
    geo_ex_dim=2,
    geo_h_dim=2,
    col_id_dim=2,
    col_h_dim=2,
)


def samples_of(model, z_geo, z_col, n=2000, seed=0):
    x = torch.from_numpy(np.random.default_rng(seed).uniform(-1, 1, (n, 3)).astype(np.float32))
    with torch.no_grad():
        out = model(x, z_geo, z_col)
    return x.numpy(), out["sdf"].numpy(), out["rgb"].numpy()


def test_fit_recovers_generating_codes_and_freezes_the_network():
    model = I3DMM(TINY, seed=0)
    g = torch.Generator().manual_seed(1)
    z_geo, z_col = torch.randn(6, generator=g) * 0.5, torch.randn(4, generator=g) * 0.5
    x, s, c = samples_of(model, z_geo, z_col)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    weights = LossWeights(deform=0.0, latent=0.0)  # the generating codes have loss 0
    cfg = FitConfig(iterations=80, samples_per_step=256, lr=5e-2, autocast=False)
    res = fit_latents(model, x, s, c, torch.zeros(6), torch.zeros(4), cfg, weights)
    assert res.history[-1]["total"] < 0.2 * res.history[0]["total"]
    assert res.z_geo.shape == (6,) and res.z_col.shape == (4,)
    for k, v in model.state_dict().items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=0)
    # colour code error shrinks (the colour is linear enough in its code to identify it)
    assert (res.z_col - z_col).norm() < 0.5 * z_col.norm()


def test_fit_is_seeded_and_restarts_keep_the_best():
    model = I3DMM(TINY, seed=0)
    x, s, c = samples_of(model, torch.full((6,), 0.3), torch.full((4,), -0.3))
    cfg = FitConfig(iterations=5, samples_per_step=256, restarts=3, restart_std=0.1)
    a = fit_latents(model, x, s, c, torch.zeros(6), torch.zeros(4), cfg, LossWeights())
    b = fit_latents(model, x, s, c, torch.zeros(6), torch.zeros(4), cfg, LossWeights())
    torch.testing.assert_close(a.z_geo, b.z_geo)
    assert len(a.restart_losses) == 3 and len(a.history) == 5
    assert len(set(a.restart_losses)) == 3


def test_fit_checks_inputs():
    model = I3DMM(TINY, seed=0)
    x, s, c = samples_of(model, torch.zeros(6), torch.zeros(4), n=10)
    cfg = FitConfig(iterations=1)
    with pytest.raises(ValueError, match="z_geo_init"):
        fit_latents(model, x, s, c, torch.zeros(5), torch.zeros(4), cfg, LossWeights())
    with pytest.raises(ValueError, match="sdf"):
        fit_latents(model, x, s[:5], c, torch.zeros(6), torch.zeros(4), cfg, LossWeights())
    with pytest.raises(ValueError, match="fit.restarts"):
        from_mapping(FitConfig, {"restarts": 0})


def test_fit_checkpoint_starts_at_the_mean_codes_with_the_trained_weights():
    import pandas as pd

    from i3dmm.inference.fit import fit_checkpoint, latents_record
    from i3dmm.model.checkpoint import Checkpoint, LatentIndex
    from i3dmm.model.latents import LatentTables

    model = I3DMM(TINY, seed=0)
    x, s, c = samples_of(model, torch.full((6,), 0.2), torch.full((4,), 0.1), n=500)
    sheet = pd.DataFrame(
        {
            "scan": ["a"],
            "subject": ["s1"],
            "expression": ["neutral"],
            "hairstyle": ["short"],
            "split": ["train"],
        }
    )
    latents = LatentTables(1, 1, 4, 3, TINY, seed=0)
    with torch.no_grad():
        for p in latents.parameters():
            p.zero_()
    config = {"train": {"loss": {"color": 0.5}}}
    ckpt = Checkpoint(
        model, latents, LatentIndex.from_sheet(sheet), config, torch.zeros(1, 2, 3), [], 0
    )
    cfg = FitConfig(iterations=3, samples_per_step=100, autocast=False, init="mean")
    res = fit_checkpoint(ckpt, {"points": x, "sdf": s, "rgb": c}, cfg)
    assert len(res.history) == 3
    # the colour weight of the checkpoint is used: total = sdf + 0.5 colour + small terms
    h = res.history[0]
    assert h["total"] == pytest.approx(h["sdf"] + 0.5 * h["color"], rel=1e-2)
    assert cfg.prior > 0 and "prior" not in h  # one training scan: no spread, no prior term
    rec = latents_record("s1", res, cfg)
    assert rec["scan"] == "s1" and rec["z_geo"].shape == (6,) and rec["config"]["iterations"] == 3
    with pytest.raises(ValueError, match="rgb"):
        fit_checkpoint(ckpt, {"points": x, "sdf": s}, cfg)


def test_hairstyle_start_picks_the_trained_hairstyle_that_explains_the_scan():
    import pandas as pd

    from i3dmm.inference.fit import hairstyle_starts, start_losses
    from i3dmm.model.checkpoint import Checkpoint, LatentIndex
    from i3dmm.model.latents import LatentTables

    sheet = pd.DataFrame(
        {
            "scan": ["a", "b"],
            "subject": ["s1", "s2"],
            "expression": ["neutral", "neutral"],
            "hairstyle": ["short", "long"],
            "split": ["train", "train"],
        }
    )
    index = LatentIndex.from_sheet(sheet)
    latents = LatentTables(2, 1, 4, 3, TINY, seed=0)
    with torch.no_grad():
        latents.geo_h.weight.copy_(torch.tensor([[1.0, 0], [-1.0, 0], [0, 1.0], [0, -1.0]]))
    model = I3DMM(TINY, seed=0)
    ckpt = Checkpoint(model, latents, index, {}, torch.zeros(2, 2, 3), [], 0)
    z_geo, z_col = ckpt.mean_codes()
    starts = hairstyle_starts(ckpt, z_geo, z_col)  # trained hairstyles, sorted: long, short
    assert len(starts) == 2
    torch.testing.assert_close(starts[0][0][-2:], torch.tensor([-1.0, 0.0]))  # long's geo_h row
    torch.testing.assert_close(starts[0][0][:-2], z_geo[:-2])  # identity/expression untouched
    x, s, c = samples_of(model, starts[0][0], starts[0][1], n=400)  # a "long-haired" scan
    cfg = FitConfig(autocast=False, eval_samples=400)
    losses = start_losses(
        model,
        {"points": x, "sdf": s, "rgb": c},
        [(z_geo, z_col)] + starts,
        cfg,
        LossWeights(deform=0.0, latent=0.0),
        "cpu",
    )
    assert int(np.argmin(losses)) == 1 and losses[1] == pytest.approx(0.0, abs=1e-6)


def test_fit_latent_term_is_the_official_mean_square_of_the_codes():
    """Only w_r: the first iteration's total is w_r (mean(z_geo^2) + mean(z_col^2))."""
    model = I3DMM(TINY, seed=0)
    x, s, c = samples_of(model, torch.zeros(6), torch.zeros(4), n=300)
    zg = torch.tensor([0.3, -0.1, 0.2, 0.0, 0.5, -0.4])
    zc = torch.tensor([1.0, -1.0, 0.5, 0.0])
    w = LossWeights(sdf=0.0, color=0.0, deform=0.0, latent=1e-4)
    cfg = FitConfig(iterations=1, samples_per_step=64, autocast=False)
    res = fit_latents(model, x, s, c, zg, zc, cfg, w)
    expected = (zg**2).mean() + (zc**2).mean()
    assert res.history[0]["latent"] == pytest.approx(float(expected), rel=1e-6)
    assert res.history[0]["total"] == pytest.approx(1e-4 * float(expected), rel=1e-6)
    # the regulariser pulls the codes towards 0
    assert res.z_geo.norm() < zg.norm() and res.z_col.norm() < zc.norm()


def test_fit_start_normal_is_the_official_random_start_and_mean_the_training_mean():
    import pandas as pd

    from i3dmm.inference.fit import fit_start
    from i3dmm.model.checkpoint import Checkpoint, LatentIndex
    from i3dmm.model.latents import LatentTables

    big = ModelConfig(**{**TINY.__dict__, "geo_id_dim": 300, "col_id_dim": 300})
    sheet = pd.DataFrame({"scan": ["a", "b"], "subject": ["s1", "s2"],
                          "expression": ["neutral"] * 2, "hairstyle": ["short"] * 2,
                          "split": ["train"] * 2})  # fmt: skip
    latents = LatentTables(2, 1, 4, 3, big, seed=3)
    index = LatentIndex.from_sheet(sheet)
    ckpt = Checkpoint(I3DMM(big), latents, index, {}, torch.zeros(2, 2, 3), [], 0)
    zg, zc = fit_start(ckpt, {}, FitConfig(init="normal", init_std=0.01), LossWeights())
    assert zg.shape == (304,) and zc.shape == (302,)
    assert float(torch.cat([zg, zc]).std()) == pytest.approx(0.01, rel=0.1)
    zg2, _ = fit_start(ckpt, {}, FitConfig(init="normal", init_std=0.01), LossWeights())
    torch.testing.assert_close(zg, zg2)  # seeded
    zg_mean, zc_mean = fit_start(ckpt, {}, FitConfig(init="mean"), LossWeights())
    torch.testing.assert_close(zg_mean, latents.codes(ckpt.index.ids(["a", "b"]))[0].mean(0))


def _two_scan_checkpoint(model, train_codes):
    """A checkpoint of 2 training subjects (neutral, short) whose geo_id/col_id rows are
    ``train_codes`` (2, 2) and the other rows 0; landmarks on a small grid."""
    import pandas as pd

    from i3dmm.model.checkpoint import Checkpoint, LatentIndex
    from i3dmm.model.latents import LatentTables

    sheet = pd.DataFrame({"scan": ["a", "b"], "subject": ["s1", "s2"],
                          "expression": ["neutral"] * 2, "hairstyle": ["short"] * 2,
                          "split": ["train"] * 2})  # fmt: skip
    latents = LatentTables(2, 1, 4, 3, TINY, seed=0)
    with torch.no_grad():
        for p in latents.parameters():
            p.zero_()
        latents.geo_id.weight.copy_(train_codes)
        latents.col_id.weight.copy_(train_codes)
    lms = torch.linspace(-0.4, 0.4, 48).reshape(1, 16, 3).repeat(2, 1, 1)
    index = LatentIndex.from_sheet(sheet)
    return Checkpoint(model, latents, index, {}, torch.zeros(2, 2, 3), [], 0, landmarks=lms)


def test_code_bound_holds_after_fitting_and_binds():
    model = I3DMM(TINY, seed=0)
    x, s, c = samples_of(model, torch.full((6,), 1.5), torch.full((4,), -1.5))
    w = LossWeights(deform=0.0, latent=0.0)
    free = FitConfig(iterations=60, samples_per_step=256, lr=5e-2, autocast=False)
    bounded = FitConfig(**{**free.__dict__, "code_bound": 0.5})
    z0 = torch.zeros(6), torch.zeros(4)
    a = fit_latents(model, x, s, c, *z0, free, w)
    b = fit_latents(model, x, s, c, *z0, bounded, w)
    parts = lambda z: z.reshape(-1, 2).norm(dim=1)  # noqa: E731  (parts of 2 entries each)
    assert parts(a.z_geo).max() > 0.6  # unbounded, the fit goes beyond 0.5 ...
    assert parts(b.z_geo).max() <= 0.5 + 1e-6 and parts(b.z_col).max() <= 0.5 + 1e-6  # ... not


def test_prior_keeps_the_fit_near_the_training_codes():
    from i3dmm.inference.fit import fit_checkpoint
    from i3dmm.model.prior import span_share

    model = I3DMM(TINY, seed=0)
    train = torch.tensor([[0.3, 0.0], [-0.3, 0.0]])  # training codes vary along the 1st entry
    ckpt = _two_scan_checkpoint(model, train)
    target = torch.tensor([0.2, 0.8, 0.3, -0.2, 0.1, 0.4])
    x, s, c = samples_of(model, target, torch.zeros(4))
    data = {"points": x, "sdf": s, "rgb": c}
    base = FitConfig(
        iterations=60, samples_per_step=256, lr=2e-2, autocast=False, init="mean", prior=0.0
    )
    free = fit_checkpoint(ckpt, data, base)
    held = fit_checkpoint(ckpt, data, FitConfig(**{**base.__dict__, "prior": 0.01}))
    assert "prior" in held.history[0] and "prior" not in free.history[0]
    z_train = ckpt.codes(list(ckpt.index.scans))[0]
    fits = torch.stack([free.z_geo, held.z_geo])
    outside = span_share(fits, z_train).sqrt() * (fits - z_train.mean(0)).norm(dim=1)
    assert outside[0] > 0.5 and outside[1] < 0.1 * outside[0]  # length outside the span
    # the logged prior term is the known Mahalanobis value of the start (the mean: 0)
    assert held.history[0]["prior"] == pytest.approx(0.0, abs=1e-9)


def test_landmark_term_value_and_pull():
    from i3dmm.inference.fit import fit_checkpoint

    model = I3DMM(TINY, seed=0)
    ckpt = _two_scan_checkpoint(model, torch.tensor([[0.3, 0.0], [-0.3, 0.0]]))
    ref = ckpt.reference_landmarks()
    x, s, c = samples_of(model, torch.zeros(6), torch.zeros(4), n=500)
    lms = ckpt.landmarks[0].numpy() + 0.05  # the scan's landmarks, 0.05 off in x, y, z
    lms[8:12] = float("nan")  # a covered ear is left out
    data = {"points": x, "sdf": s, "rgb": c, "landmarks": lms}
    cfg = FitConfig(iterations=40, samples_per_step=128, lr=2e-2, autocast=False,
                    init="mean", landmark=2.0)  # fmt: skip
    res = fit_checkpoint(ckpt, data, cfg)
    zg0 = ckpt.mean_codes()[0]
    with torch.no_grad():
        lm = torch.as_tensor(lms)[~torch.isnan(torch.as_tensor(lms)).any(-1)]
        keep = ~torch.isnan(torch.as_tensor(lms)).any(-1)
        start = (lm + model.deform(lm, zg0) - ref[keep]).norm(dim=-1).mean()
    assert res.history[0]["landmark"] == pytest.approx(2.0 * float(start), rel=1e-5)
    assert res.history[-1]["landmark"] < res.history[0]["landmark"]
    with pytest.raises(ValueError, match="landmarks"):
        fit_checkpoint(ckpt, {"points": x, "sdf": s, "rgb": c}, cfg)
    ckpt.landmarks = None
    with pytest.raises(ValueError, match="stores no training landmarks"):
        fit_checkpoint(ckpt, data, cfg)


def test_fit_config_checks_the_new_switches():
    for bad in ({"code_bound": -1.0}, {"prior": -0.1}, {"landmark": -1.0}, {"prior_floor": 0.0}):
        with pytest.raises(ValueError, match="fit."):
            from_mapping(FitConfig, bad)

"""Loss terms with known values (i3dmm.model.losses)."""

import pytest
import torch

from i3dmm.model.losses import (
    LossWeights,
    color_loss,
    deformation_loss,
    fill_covered_ears,
    fit_latent_loss,
    landmark_loss,
    latent_loss,
    sdf_loss,
    total_loss,
)


def test_sdf_loss_zero_on_perfect_prediction():
    gt = torch.linspace(-0.5, 0.5, 101)
    assert sdf_loss(gt.clone(), gt, 0.1) == 0.0


def test_sdf_loss_clamps_beyond_t():
    # both beyond +t: clamped to the same value, no loss and no gradient
    pred = torch.tensor([0.5, -0.3], requires_grad=True)
    gt = torch.tensor([0.2, -0.9])
    loss = sdf_loss(pred, gt, 0.1)
    assert loss == 0.0
    loss.backward()
    assert torch.all(pred.grad == 0)
    # inside vs beyond: |0.05 - 0.1| and |-0.02 - (-0.1)|
    loss = sdf_loss(torch.tensor([0.05, -0.02]), torch.tensor([0.3, -0.4]), 0.1)
    assert loss.item() == pytest.approx((0.05 + 0.08) / 2)


def test_sdf_loss_rejects_bad_arguments():
    with pytest.raises(ValueError, match="shape"):
        sdf_loss(torch.zeros(3), torch.zeros(4), 0.1)
    with pytest.raises(ValueError, match="clamp"):
        sdf_loss(torch.zeros(3), torch.zeros(3), 0.0)


def test_color_loss_sums_channels_and_averages_points():
    pred = torch.tensor([[0.1, 0.2, 0.3], [1.0, 1.0, 1.0]])
    gt = torch.tensor([[0.1, 0.2, 0.3], [0.5, 0.0, 1.0]])
    assert color_loss(pred, gt).item() == pytest.approx((0.0 + 1.5) / 2)
    with pytest.raises(ValueError, match="pred"):
        color_loss(torch.zeros(2, 2), torch.zeros(2, 2))


def test_deformation_loss_is_mean_length():
    delta = torch.tensor([[3.0, 4.0, 0.0], [0.0, 0.0, 1.0]])
    assert deformation_loss(delta).item() == pytest.approx(3.0)


def test_latent_loss_is_mean_of_norms():
    z_geo = torch.tensor([[3.0, 4.0], [0.0, 0.0]])
    z_col = torch.tensor([[0.0, 1.0], [0.0, 2.0]])
    assert latent_loss(z_geo, z_col).item() == pytest.approx((5 + 1 + 0 + 2) / 2)
    with pytest.raises(ValueError, match="z_geo"):
        latent_loss(torch.zeros(2, 3), torch.zeros(3, 3))


def test_landmark_loss_zero_when_all_deform_to_same_point():
    same = torch.randn(1, 16, 3).expand(5, 16, 3)
    assert landmark_loss(same).item() == pytest.approx(0.0, abs=1e-5)
    p = torch.randn(1, 16, 3).expand(5, 16, 3).clone().requires_grad_(True)
    landmark_loss(p).backward()
    assert torch.isfinite(p.grad).all()


def test_landmark_loss_known_value():
    a = torch.zeros(1, 16, 3)
    b = a.clone()
    b[0, :, 0] = 2.0  # every landmark 2 apart
    assert landmark_loss(torch.cat([a, b])).item() == pytest.approx(2.0)
    c = a.clone()
    c[0, :, 1] = 2.0  # pairs: |ab|=2, |ac|=2, |bc|=2*sqrt(2)
    assert landmark_loss(torch.cat([a, b, c])).item() == pytest.approx((4 + 8**0.5) / 3)
    assert landmark_loss(a).item() == 0.0  # one scan: no pairs


def test_fill_covered_ears_uses_the_ear_points():
    lms = torch.arange(2 * 16 * 3, dtype=torch.float32).reshape(2, 16, 3)
    lms[1, 8:12] = float("nan")  # scan 1: left ear covered
    ears = torch.tensor([[[9.0, 9, 9], [8, 8, 8]], [[1.0, 2, 3], [4, 5, 6]]], requires_grad=True)
    out = fill_covered_ears(lms, ears)
    assert torch.equal(out[0], lms[0])
    assert torch.equal(out[1, :8], lms[1, :8]) and torch.equal(out[1, 12:], lms[1, 12:])
    assert torch.equal(out[1, 8:12], torch.tensor([1.0, 2, 3]).expand(4, 3))
    out.sum().backward()
    assert ears.grad[1, 0].tolist() == [4.0, 4.0, 4.0]  # 4 rows use the left ear point
    assert torch.all(ears.grad[0] == 0) and torch.all(ears.grad[1, 1] == 0)
    with pytest.raises(ValueError, match="ear_points"):
        fill_covered_ears(lms, ears[:1])


def test_total_loss_weights_terms_and_skips_landmarks_for_fitting():
    w = LossWeights(sdf=2.0, color=0.5, deform=0.1, latent=0.01, landmark=3.0, clamp=0.1)
    sdf_pred, sdf_gt = torch.tensor([[0.05]]), torch.tensor([[0.0]])
    rgb_pred, rgb_gt = torch.ones(1, 1, 3), torch.zeros(1, 1, 3)
    delta = torch.tensor([[[0.0, 0.0, 2.0]]])
    z_geo, z_col = torch.tensor([[3.0, 4.0]]), torch.tensor([[0.0, 1.0]])
    total, terms = total_loss(w, sdf_pred, sdf_gt, rgb_pred, rgb_gt, delta, z_geo, z_col)
    assert "landmark" not in terms
    assert total.item() == pytest.approx(2 * 0.05 + 0.5 * 3 + 0.1 * 2 + 0.01 * 6)
    lm = torch.zeros(2, 16, 3)
    lm[1, :, 0] = 1.0
    total2, terms2 = total_loss(
        w, sdf_pred, sdf_gt, rgb_pred, rgb_gt, delta, z_geo, z_col, lm, latent_ramp=0.5
    )
    assert terms2["landmark"].item() == pytest.approx(1.0)
    assert total2.item() == pytest.approx(total.item() - 0.03 + 3.0)
    assert terms2["total"].item() == pytest.approx(total2.item())


def test_fit_latent_loss_is_the_mean_square_of_each_code():
    z_geo = torch.tensor([[3.0, 4.0]])  # mean square 12.5
    z_col = torch.tensor([[0.0, 2.0, 1.0, 1.0]])  # mean square 1.5
    assert fit_latent_loss(z_geo, z_col).item() == pytest.approx(14.0)
    w = LossWeights(sdf=0.0, color=0.0, deform=0.0, latent=0.01)
    zeros = torch.zeros(1, 2), torch.zeros(1, 2), torch.zeros(1, 2, 3), torch.zeros(1, 2, 3)
    total, terms = total_loss(w, *zeros, torch.zeros(1, 2, 3), z_geo, z_col,
                              latent_ramp=0.5, latent_term=fit_latent_loss)  # fmt: skip
    assert terms["latent"].item() == pytest.approx(14.0)
    assert total.item() == pytest.approx(0.01 * 0.5 * 14.0)
    with pytest.raises(ValueError, match="z_geo"):
        fit_latent_loss(torch.zeros(3), torch.zeros(1, 3))


def test_deformation_gradient_loss_is_the_norm_of_the_summed_components_gradient():
    from i3dmm.model.losses import deformation_gradient_loss

    a = torch.tensor([[1.0, 2.0, 0.0], [0.0, -1.0, 3.0], [0.5, 0.0, 0.0]])
    x = torch.randn(5, 7, 3, generator=torch.Generator().manual_seed(0), requires_grad=True)
    delta = x @ a.T  # J = a everywhere: d(sum delta)/dx = a^T 1 = column sums (1.5, 1, 3)
    expected = torch.tensor([1.5, 1.0, 3.0]).norm()
    assert float(deformation_gradient_loss(x, delta)) == pytest.approx(float(expected), rel=1e-6)
    x0 = torch.zeros(4, 3, requires_grad=True)
    assert float(deformation_gradient_loss(x0, x0 * 0.0 + 1.0)) == pytest.approx(0.0, abs=1e-5)
    with pytest.raises(ValueError, match="require grad"):
        deformation_gradient_loss(x.detach(), delta.detach())


def test_deformation_gradient_loss_trains_deformnet():
    """Its gradient reaches DeformNet's weights (the official code's, computed without a graph,
    does not) and matches a finite difference."""
    from i3dmm.model.losses import deformation_gradient_loss
    from i3dmm.model.networks import I3DMM
    from tests.support.tiny_models import tiny_config

    model = I3DMM(tiny_config(), seed=0).double()
    gen = torch.Generator().manual_seed(1)
    x0 = torch.rand(2, 50, 3, generator=gen, dtype=torch.float64) - 0.5
    z = torch.randn(2, model.geo_dim, generator=gen, dtype=torch.float64) * 0.1

    def term():
        x = x0.clone().requires_grad_(True)
        return deformation_gradient_loss(x, model.deform(x, z).double())

    w = model.deform_net.hidden[0].v
    model.zero_grad()
    term().backward()
    g = w.grad[0, 0].item()
    assert abs(g) > 0
    eps = 1e-6
    with torch.no_grad():
        w[0, 0] += eps
    up = term().item()
    with torch.no_grad():
        w[0, 0] -= 2 * eps
    down = term().item()
    with torch.no_grad():
        w[0, 0] += eps
    assert g == pytest.approx((up - down) / (2 * eps), rel=1e-3)
    # fp32 runs the fused CPU layers (their own backward): the same gradient
    model32 = I3DMM(tiny_config(), seed=0)
    x = x0.float().clone().requires_grad_(True)
    deformation_gradient_loss(x, model32.deform(x, z.float())).backward()
    model.zero_grad()
    term().backward()
    torch.testing.assert_close(model32.deform_net.hidden[0].v.grad, w.grad.float(), rtol=1e-3,
                               atol=1e-5)  # fmt: skip

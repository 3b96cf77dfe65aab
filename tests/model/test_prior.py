"""The prior of the trained codes: known Gaussian values, the code bound, the span share, the
reference landmarks."""

from __future__ import annotations

import pandas as pd
import pytest
import torch

from i3dmm.model.checkpoint import LatentIndex
from i3dmm.model.latents import LatentTables
from i3dmm.model.networks import I3DMM
from i3dmm.model.prior import (
    CodePrior,
    bound_parts_,
    reference_landmarks,
    span_share,
    table_gaussian,
    trained_rows,
)
from tests.support.tiny_models import tiny_config


def test_table_gaussian_has_the_rows_mean_covariance_and_floor():
    rows = torch.tensor([[1.0, 0.0], [-1.0, 0.0], [0.0, 2.0], [0.0, -2.0]]) + 3.0
    prior = table_gaussian([rows], floor=0.1)
    # covariance diag(2/3, 8/3) (N - 1 = 3), mean variance 5/3, floor 0.1 x 5/3 on the diagonal
    var = torch.tensor([2 / 3, 8 / 3]) + 0.1 * 5 / 3
    torch.testing.assert_close(prior.mean, torch.tensor([3.0, 3.0]))
    torch.testing.assert_close(prior.precision, torch.diag(1 / var))
    z = torch.tensor([4.0, 5.0])  # offsets 1 and 2
    expected = (1 / var[0] + 4 / var[1]) / 2
    assert float(prior.loss(z)) == pytest.approx(float(expected), rel=1e-6)
    assert float(prior.loss(prior.mean)) == 0.0


def test_prior_scores_one_on_average_on_its_own_gaussian():
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(3, 3, generator=gen)
    cov = a @ a.T + 0.5 * torch.eye(3)
    prior = CodePrior(torch.tensor([1.0, -2.0, 0.5]), torch.linalg.inv(cov))
    z = prior.mean + torch.randn(200_000, 3, generator=gen) @ torch.linalg.cholesky(cov).T
    assert float(prior.loss(z)) == pytest.approx(1.0, abs=0.01)


def test_leaving_the_span_of_the_rows_costs_one_over_floor_more():
    rows = torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])  # spans x only; var 2 along x
    floor = 0.01
    prior = table_gaussian([rows, torch.tensor([[0.0], [2.0]])], floor)  # 2nd table: var 2
    mean_var = (2.0 + 0 + 0 + 2.0) / 4
    along = float(prior.loss(prior.mean + torch.tensor([1.0, 0, 0, 0])))
    across = float(prior.loss(prior.mean + torch.tensor([0, 1.0, 0, 0])))
    assert across / along == pytest.approx((2.0 + floor * mean_var) / (floor * mean_var))


def test_table_gaussian_refuses_rows_without_spread():
    with pytest.raises(ValueError, match="spread"):
        table_gaussian([torch.ones(1, 3)], 0.01)
    with pytest.raises(ValueError, match="floor"):
        table_gaussian([torch.eye(2)], 0.0)


def test_bound_parts_projects_each_part_onto_the_ball():
    z = torch.tensor([3.0, 4.0, 0.1, 0.0, 0.0, -2.0])
    bound_parts_(z, [2, 2, 2], 1.0)
    torch.testing.assert_close(z[:2], torch.tensor([0.6, 0.8]))  # scaled to norm 1
    torch.testing.assert_close(z[2:4], torch.tensor([0.1, 0.0]))  # inside: untouched
    torch.testing.assert_close(z[4:], torch.tensor([0.0, -1.0]))
    with pytest.raises(ValueError, match="add up"):
        bound_parts_(z, [2, 2], 1.0)


def test_span_share_is_zero_inside_one_across_and_half_at_45_degrees():
    train = torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    mean = train.mean(0)
    codes = mean + torch.tensor([[2.0, 0, 0], [0, 1.0, 0], [1.0, 1.0, 0]])
    torch.testing.assert_close(span_share(codes, train), torch.tensor([0.0, 1.0, 0.5]))


def _index(n_subjects=2):
    sheet = pd.DataFrame(
        {
            "scan": [f"s{i}_a" for i in range(n_subjects)],
            "subject": [f"s{i}" for i in range(n_subjects)],
            "expression": ["neutral"] * n_subjects,
            "hairstyle": ["short"] * n_subjects,
            "split": ["train"] * n_subjects,
        }
    )
    return LatentIndex.from_sheet(sheet)


def test_trained_rows_leave_out_rows_no_scan_uses():
    cfg = tiny_config()
    latents = LatentTables(2, 1, 4, 3, cfg)
    rows = trained_rows(latents, _index())
    assert rows["geo_id"].shape == (2, 4) and rows["geo_h"].shape == (1, 4)  # short only
    assert rows["col_h"].shape == (1, 4)  # nocap only
    torch.testing.assert_close(rows["geo_h"][0], latents.geo_h.weight[0].detach())


def test_reference_landmarks_are_the_mean_mapped_landmarks_with_ear_stand_ins():
    model = I3DMM(tiny_config(), seed=0)
    gen = torch.Generator().manual_seed(0)
    z = torch.randn(2, model.geo_dim, generator=gen) * 0.1
    lms = torch.randn(2, 16, 3, generator=gen) * 0.3
    lms[1, 8:12] = float("nan")  # scan 1: left ear covered
    ears = torch.randn(2, 2, 3, generator=gen) * 0.3
    ref = reference_landmarks(model, z, lms, ears)
    filled = lms.clone()
    filled[1, 8:12] = ears[1, 0]
    with torch.no_grad():
        expected = (filled + model.deform(filled, z)).mean(0)
    torch.testing.assert_close(ref, expected)
    assert torch.isfinite(ref).all()

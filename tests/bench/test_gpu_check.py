"""bench/gpu_check.py at its tiny CPU size: every check runs and does what it reports."""

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import gpu_check  # noqa: E402

from i3dmm.model.networks import I3DMM, ModelConfig  # noqa: E402


def test_point_layers_count_the_per_point_matmuls():
    dims = dict(geo_id_dim=2, geo_ex_dim=2, geo_h_dim=2, col_id_dim=2, col_h_dim=2)
    cfg = ModelConfig(ref_hidden=(8,), deform_hidden=(16, 16), deform_latent_in=(1,),
                      color_hidden=(4,), color_latent_in=(), n_frequencies=2, **dims)  # fmt: skip
    layers = gpu_check.point_layers(I3DMM(cfg, seed=0), k=2, s=10)
    enc = 3 + 6 * 2  # x and sin/cos of 2 frequencies: the latent part is applied per scan
    deform = [(2 * 26, enc, 16, False), (2 * 26, 16 + enc, 16, True), (2 * 26, 16, 3, True)]
    ref = [(20, enc, 8, False), (20, 8, 1, True)]
    color = [(20, enc, 4, False), (20, 4, 3, True)]
    assert layers == deform + ref + color


def test_matmul_ceiling_is_positive_and_runs_repeated_shapes():
    rate = gpu_check.matmul_ceiling(
        [(64, 32, 16, True)] * 3 + [(64, 16, 8, False)], torch.device("cpu")
    )
    assert rate > 0


@pytest.mark.slow
def test_tiny_gpu_check_runs_every_check_on_cpu(tmp_path, capsys):
    res = gpu_check.main(
        ["--tiny", "--device", "cpu", "--steps", "2", "--json", str(tmp_path / "r.json")]
    )
    assert res["tiny"] and (tmp_path / "r.json").stat().st_size > 0
    pre, tr, fi, ex, dd = (res[k] for k in ("pretrain", "train", "fit", "extract", "ddp"))
    assert pre["loss_last"] < 0.5 * pre["loss_first"]  # RefNet learns the analytic shape
    assert tr["points_per_s"] > 0 and 0 < tr["vs_ceiling"]
    assert torch.isfinite(torch.tensor([tr["loss_first"], tr["loss_last"], fi["loss_last"]])).all()
    assert ex["vertices"] > 0 and "error" not in ex  # the pretrained RefNet has a surface
    assert dd["backend"] == "gloo" and dd["weights_updated"]
    out = capsys.readouterr().out
    for name in ("train step", "fit", "extract", "DDP step", "total"):
        assert f"| {name}" in out

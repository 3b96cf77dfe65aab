"""Training on analytic data: spheres of different radii as subjects (i3dmm.train.loop)."""

import dataclasses
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
import yaml

from i3dmm import io
from i3dmm.config import to_mapping
from i3dmm.model.checkpoint import LatentIndex, load_checkpoint
from i3dmm.model.losses import LossWeights, deformation_gradient_loss, fill_covered_ears
from i3dmm.model.networks import ModelConfig
from i3dmm.train.config import TrainConfig
from i3dmm.train.data import TrainData
from i3dmm.train.launch import torchrun_argv
from i3dmm.train.loop import (
    TrainModule,
    epoch_batches,
    gather_batch,
    initial_ear_points,
    learning_rates,
    load_training_data,
    make_optimizer,
    run_training,
    train_step,
)
from i3dmm.train.module import gradient_first

TINY = ModelConfig(
    n_frequencies=2,
    ref_hidden=(32, 32),
    deform_hidden=(32, 32, 32),
    deform_latent_in=(2,),
    color_hidden=(32, 32),
    color_latent_in=(1,),
    geo_id_dim=4,
    geo_ex_dim=4,
    geo_h_dim=4,
    col_id_dim=4,
    col_h_dim=4,
)
DIRS = np.random.default_rng(123).normal(size=(16, 3))
DIRS /= np.linalg.norm(DIRS, axis=1, keepdims=True)


def _sphere(path, radius, center, n, seed, covered):
    """Samples of a sphere: exact SDF, colour from the normal, 16 landmarks on the surface."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = np.concatenate([center + radius * d + rng.normal(scale=0.02, size=(n, 3)),
                          rng.uniform(-1, 1, size=(n // 4, 3))])  # fmt: skip
    rel = pts - center
    dist = np.linalg.norm(rel, axis=1, keepdims=True)
    lm = center + radius * DIRS
    if covered:
        lm[8:] = np.nan
    io.write_npz(
        path,
        points=pts.astype(np.float32),
        sdf=(dist[:, 0] - radius).astype(np.float32),
        rgb=(0.5 + 0.5 * rel / np.maximum(dist, 1e-6)).astype(np.float32),
        landmarks=lm.astype(np.float32),
        kind=np.zeros(len(pts), np.uint8),
    )


@pytest.fixture
def spheres(tmp_path):
    """3 subjects x 2 expressions; subject 2's neutral scan has long hair (ears covered)."""
    rows, paths = [], {}
    for s, radius in enumerate([0.5, 0.6, 0.7]):
        for e, (ex, dy) in enumerate([("neutral", 0.0), ("mouth_open", 0.1)]):
            scan = f"s{s}_{ex}"
            hair = "long" if (s, e) == (2, 0) else "short"
            paths[scan] = tmp_path / "samples" / f"{scan}.npz"
            _sphere(paths[scan], radius, np.array([0, dy, 0]), 2000, 10 * s + e, hair == "long")
            rows.append(dict(scan=scan, subject=f"s{s}", expression=ex, hairstyle=hair,
                             split="train", mesh="m.obj", landmarks="l.json"))  # fmt: skip
    rows.append(dict(rows[0], scan="test0", split="test"))
    return pd.DataFrame(rows).set_index("scan", drop=False), paths, tmp_path


def _cfg(**kw):
    base = dict(epochs=4, scans_per_batch=4, samples_per_scan=256, pretrain_steps=5,
                pretrain_samples=512, checkpoint_every=2, threads=1, precision="fp32",
                clamp_mm=None)  # fmt: skip  # the spheres' samples carry no mm_per_unit
    return TrainConfig(**(base | kw))


def test_latent_index_rows_and_json(spheres):
    sheet, _, _ = spheres
    index = LatentIndex.from_sheet(sheet)
    assert "test0" not in index.scans and len(index.scans) == 6
    assert index.subjects == ("s0", "s1", "s2") and index.expressions == ("mouth_open", "neutral")
    assert index.rows("s2_neutral") == {"geo_id": 2, "geo_ex": 1, "geo_h": 1, "col_id": 2,
                                        "col_h": 0}  # fmt: skip
    back = LatentIndex.from_json(index.to_json())
    assert back == index
    assert index.ids(["s1_mouth_open"])["geo_id"].tolist() == [1]
    with pytest.raises(ValueError, match="expression"):
        index.rows_for("s0", "smile", "short")
    with pytest.raises(ValueError, match="training scan"):
        index.rows("test0")


def test_epoch_batches_cover_every_scan_with_equal_batches():
    batches = epoch_batches(7, 3, seed=0, epoch=5)
    assert [len(b) for b in batches] == [3, 3, 3]
    assert set(sum(batches, [])) == set(range(7))
    assert batches == epoch_batches(7, 3, seed=0, epoch=5)
    assert batches != epoch_batches(7, 3, seed=0, epoch=6)


def test_gather_batch_is_independent_of_the_split(spheres):
    sheet, paths, _ = spheres
    data = load_training_data(LatentIndex.from_sheet(sheet), paths)
    whole = gather_batch(data, [3, 1, 4, 0], [0, 1, 2, 3], 16, (0, 3, 1, 0), torch.device("cpu"))
    half = gather_batch(data, [4, 0], [2, 3], 16, (0, 3, 1, 0), torch.device("cpu"))
    assert torch.equal(whole["points"][2:], half["points"])
    assert whole["points"].shape == (4, 16, 3) and whole["landmarks"].shape == (4, 16, 3)


def _module(sheet, paths):
    from i3dmm.model.latents import LatentTables
    from i3dmm.model.networks import I3DMM

    index = LatentIndex.from_sheet(sheet)
    data = load_training_data(index, paths)
    latents = LatentTables(3, 2, 4, 3, TINY, seed=1)
    module = TrainModule(I3DMM(TINY, seed=0), latents, initial_ear_points(data.landmarks))
    return index, data, module


def test_gradients_reach_every_latent_table_and_the_ear_point(spheres):
    sheet, paths, _ = spheres
    index, data, module = _module(sheet, paths)
    rows = list(range(6))
    batch = gather_batch(data, rows, rows, 64, (0,), torch.device("cpu"))
    total, terms = module(batch, index.ids(list(index.scans)), LossWeights(), 1.0)
    total.backward()
    for name in ("geo_id", "geo_ex", "geo_h", "col_id", "col_h"):
        grad = getattr(module.latents, name).weight.grad
        assert grad is not None and grad.abs().sum() > 0, name
    covered = index.scans.index("s2_neutral")
    g = module.ear_points.grad
    assert g[covered].abs().sum() > 0  # the covered scan's learnable ear points are used
    others = [i for i in range(6) if i != covered]
    assert torch.all(g[others] == 0)  # visible ears use their annotations
    assert set(terms) == {"sdf", "color", "deform", "latent", "landmark", "deform_grad", "total"}


def test_covered_ear_landmarks_follow_the_learnable_point(spheres):
    sheet, paths, _ = spheres
    index, data, module = _module(sheet, paths)
    rows = list(range(6))
    batch = gather_batch(data, rows, rows, 8, (0,), torch.device("cpu"))
    ids = index.ids(list(index.scans))
    covered = index.scans.index("s2_neutral")
    _, t0 = module(batch, ids, LossWeights(), 1.0)
    with torch.no_grad():
        module.ear_points[covered] += 5.0  # far away: the landmark loss must grow
    _, t1 = module(batch, ids, LossWeights(), 1.0)
    assert t1["landmark"] > t0["landmark"] + 0.5
    with torch.no_grad():
        module.ear_points[0] += 5.0  # a scan with visible ears: no effect
    _, t2 = module(batch, ids, LossWeights(), 1.0)
    assert torch.allclose(t2["landmark"], t1["landmark"])


def test_train_step_lowers_the_loss_on_a_fixed_batch(spheres):
    sheet, paths, _ = spheres
    index, data, module = _module(sheet, paths)
    opt = make_optimizer(module, _cfg())
    rows = list(range(6))
    batch = gather_batch(data, rows, rows, 128, (0,), torch.device("cpu"))
    ids = index.ids(list(index.scans))
    first = train_step(module, opt, batch, ids, LossWeights(), amp_dtype=torch.bfloat16)
    for _ in range(15):
        last = train_step(module, opt, batch, ids, LossWeights(), amp_dtype=torch.bfloat16)
    assert last["total"] < 0.9 * first["total"]


def test_the_deformation_gradient_term_enters_the_step_and_lowers_itself(spheres):
    sheet, paths, _ = spheres
    index, data, module = _module(sheet, paths)
    opt = make_optimizer(module, _cfg())
    rows = list(range(6))
    batch = gather_batch(data, rows, rows, 64, (0,), torch.device("cpu"))
    ids = index.ids(list(index.scans))
    off = train_step(module, opt, batch, ids, LossWeights(deform_grad=0.0), amp_dtype=None)
    assert "deform_grad" not in off
    w = LossWeights(sdf=0.0, color=0.0, landmark=0.0, deform=0.0, latent=0.0, deform_grad=1.0)
    first = train_step(module, opt, batch, ids, w, amp_dtype=None)
    assert first["total"] == pytest.approx(float(first["deform_grad"]), rel=1e-6)
    for _ in range(10):
        last = train_step(module, opt, batch, ids, w, amp_dtype=None)
    assert last["deform_grad"] < 0.8 * first["deform_grad"]


def test_gradient_first_puts_every_kth_sample_first():
    assert gradient_first(10, 4).tolist() == [0, 4, 8, 1, 2, 3, 5, 6, 7, 9]
    assert gradient_first(5, 1).tolist() == [0, 1, 2, 3, 4]


def test_the_deformation_gradient_term_on_every_kth_sample(spheres):
    """deform_grad_every 4: the term is that of the samples 0, 4, 8, ... alone, every other
    term is the one of all samples (means do not depend on the order), and its gradient
    reaches DeformNet."""
    sheet, paths, _ = spheres
    index, data, module = _module(sheet, paths)
    rows = list(range(6))
    batch = gather_batch(data, rows, rows, 64, (0,), torch.device("cpu"))
    ids = index.ids(list(index.scans))
    _, full = module(batch, ids, LossWeights(deform_grad_every=1), 1.0)
    _, sub = module(batch, ids, LossWeights(deform_grad_every=4), 1.0)
    for term in ("sdf", "color", "deform", "landmark", "latent"):
        assert float(sub[term]) == pytest.approx(float(full[term]), rel=1e-5), term
    z_geo = module.latents.codes(dict(ids))[0][:6]
    x = batch["points"][:, ::4].clone().requires_grad_(True)
    expected = deformation_gradient_loss(x, module.model.deform(x, z_geo))
    assert float(sub["deform_grad"]) == pytest.approx(float(expected.detach()), rel=1e-5)
    assert float(sub["deform_grad"]) != pytest.approx(float(full["deform_grad"]), rel=1e-3)
    w = LossWeights(sdf=0, color=0, landmark=0, deform=0, latent=0, deform_grad_every=4)
    total, _ = module(batch, ids, dataclasses.replace(w, deform_grad=1.0), 1.0)
    total.backward()
    grads = [p.grad for p in module.model.deform_net.parameters()]
    assert any(g is not None and g.abs().sum() > 0 for g in grads)
    with pytest.raises(ValueError, match="deform_grad_every"):
        TrainConfig(loss=LossWeights(deform_grad_every=0)).check()


def test_learning_rate_halves_every_interval():
    cfg = _cfg(lr_net=4e-4, lr_interval=10)
    assert learning_rates(cfg, 9)["net"] == pytest.approx(4e-4)
    assert learning_rates(cfg, 10)["net"] == pytest.approx(2e-4)
    assert learning_rates(cfg, 25)["ref"] == pytest.approx(cfg.lr_ref / 4)


def test_training_is_deterministic_and_writes_outputs(spheres):
    sheet, paths, tmp = spheres
    a = run_training(TINY, _cfg(), sheet, paths, tmp / "a", tmp / "a/resume.pt", "cpu", False)
    b = run_training(TINY, _cfg(), sheet, paths, tmp / "b", tmp / "b/resume.pt", "cpu", False)
    drop = ("seconds",)
    strip = [{k: v for k, v in h.items() if k not in drop} for h in a.history]
    assert strip == [{k: v for k, v in h.items() if k not in drop} for h in b.history]
    assert a.pretrain == b.pretrain and a.pretrain_scan == "s0_mouth_open"
    for f in ("model.pt", "index.json", "losses.csv", "loss.png"):
        assert (tmp / "a" / f).exists(), f
    assert not (tmp / "a/resume.pt").exists()
    table = pd.read_csv(tmp / "a/losses.csv")
    assert (table["phase"] == "joint").sum() == 4 and (table["phase"] == "pretrain").sum() == 5
    ck = load_checkpoint(tmp / "a/model.pt")
    assert ck.epoch == 4 and ck.index.scans == LatentIndex.from_sheet(sheet).scans
    assert ck.config["model"] == to_mapping(TINY)
    z_geo, z_col = ck.mean_codes()
    assert z_geo.shape == (12,) and z_col.shape == (8,)
    out = ck.model(torch.zeros(5, 3), z_geo, z_col)
    assert out["sdf"].shape == (5,)


def test_killed_training_resumes_to_the_same_losses(spheres):
    sheet, paths, tmp = spheres
    cfg = _cfg(epochs=6, precision="auto")
    full = run_training(TINY, cfg, sheet, paths, tmp / "full", tmp / "full/r.pt", "cpu", False)

    class Killed(Exception):
        pass

    def kill_at_3(epoch, row):
        if epoch == 2:  # third epoch done, its checkpoint not due (every 2)
            raise Killed

    with pytest.raises(Killed):
        run_training(TINY, cfg, sheet, paths, tmp / "x", tmp / "x/r.pt", "cpu", False, kill_at_3)
    assert (tmp / "x/r.pt").exists()
    resumed = run_training(TINY, cfg, sheet, paths, tmp / "x", tmp / "x/r.pt", "cpu", False)
    assert resumed.resumed_from == 2  # the checkpoint written after two epochs
    assert len(resumed.history) == 6
    for h_full, h_res in zip(full.history, resumed.history, strict=True):
        for term in ("total", "sdf", "color", "landmark"):
            assert h_res[term] == pytest.approx(h_full[term], rel=1e-5), (h_full["epoch"], term)
    wa = torch.load(tmp / "full/model.pt", weights_only=False)["model"]
    wb = torch.load(tmp / "x/model.pt", weights_only=False)["model"]
    assert all(torch.allclose(wa[k], wb[k], rtol=1e-5, atol=1e-7) for k in wa)


def test_changed_config_does_not_resume(spheres):
    sheet, paths, tmp = spheres
    cfg = _cfg(epochs=3)

    def stop(epoch, row):
        if epoch == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_training(TINY, cfg, sheet, paths, tmp / "m", tmp / "m/r.pt", "cpu", False, stop)
    other = _cfg(epochs=3, lr_net=1e-3)
    res = run_training(TINY, other, sheet, paths, tmp / "m", tmp / "m/r.pt", "cpu", False)
    assert res.resumed_from is None


def _cli_train(tmp, sheet, paths, out, nproc, cfg):
    (tmp / "samples").mkdir(exist_ok=True)
    io.write_sheet(tmp / "scans.tsv", sheet.reset_index(drop=True))
    conf = tmp / "train.yaml"
    conf.write_text(yaml.safe_dump({"model": to_mapping(TINY), "train": to_mapping(cfg)}))
    if nproc > 1:  # the library's torchrun command line, as the workflow runs it
        cmd = torchrun_argv(nproc, tmp / "scans.tsv", tmp / "samples", out, conf, device="cpu")
    else:
        cmd = [sys.executable, "-m", "i3dmm.cli", "train", "--sheet", str(tmp / "scans.tsv"),
               "--samples", str(tmp / "samples"), "--out", str(out), "--config",
               str(conf), "--device", "cpu"]  # fmt: skip
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return torch.load(out / "model.pt", weights_only=False)


def test_ddp_two_gloo_processes_match_one_process(spheres):
    """torchrun with 2 CPU processes: ranks hold identical weights, losses as 1 process."""
    sheet, paths, tmp = spheres
    cfg = _cfg(epochs=2, pretrain_steps=2, checkpoint_every=1)
    one = _cli_train(tmp, sheet, paths, tmp / "one", 1, cfg)
    two = _cli_train(tmp, sheet, paths, tmp / "two", 2, cfg)
    assert two["processes"] == 2 and two["ddp_max_weight_diff"] == 0.0
    for h1, h2 in zip(one["history"], two["history"], strict=True):
        for term in ("total", "sdf", "color", "deform", "latent", "landmark"):
            assert h2[term] == pytest.approx(h1[term], rel=1e-4), term
    for k, v in one["model"].items():
        assert torch.allclose(v, two["model"][k], rtol=1e-4, atol=1e-6), k


def test_training_rejects_bad_config():
    with pytest.raises(ValueError, match="samples_per_scan"):
        TrainConfig(samples_per_scan=0).check()
    with pytest.raises(ValueError, match="precision"):
        from i3dmm.config import from_mapping

        from_mapping(TrainConfig, {"precision": "fp16"})


def test_sheet_without_training_scans_is_rejected(spheres):
    sheet, _, _ = spheres
    with pytest.raises(ValueError, match="train"):
        LatentIndex.from_sheet(sheet.assign(split="test"))


_ = Path  # keep import for type hints in helpers


def test_sequential_schedule_trains_geometry_then_colour_alone(spheres):
    sheet, paths, tmp = spheres
    seen = {}

    def snapshot(epoch, row):
        if epoch == 1:  # end of the geometry phase (its checkpoint was just written)
            seen["mid"] = load_checkpoint(tmp / "s/resume.pt").model

    cfg = _cfg(epochs=2, checkpoint_every=2, schedule="sequential")
    result = run_training(TINY, cfg, sheet, paths, tmp / "s", tmp / "s/resume.pt", "cpu", False,
                          on_epoch_end=snapshot)  # fmt: skip
    assert [h["phase"] for h in result.history] == ["geometry"] * 2 + ["color"] * 2
    mid, end = seen["mid"], load_checkpoint(tmp / "s/model.pt").model
    for name in ("ref_net", "deform_net"):  # frozen in the colour phase
        pairs = zip(getattr(mid, name).parameters(), getattr(end, name).parameters(), strict=True)
        assert all(torch.equal(a, b) for a, b in pairs), name
    pairs = zip(mid.color_net.parameters(), end.color_net.parameters(), strict=True)
    assert not all(torch.equal(a, b) for a, b in pairs)  # ColorNet trains in the colour phase
    table = pd.read_csv(tmp / "s/losses.csv")
    assert set(table["phase"]) == {"pretrain", "geometry", "color"}


# ---------------------------------------------------------------------------------------------
# Loss details as the official code: latent term, landmarks in the SDF loss, balanced batches


def test_latent_term_is_w_r_times_the_mean_over_scans_of_the_code_norms(spheres):
    """train_step with only w_r: total = w_r ramp mean_b(|z_geo_b| + |z_col_b|), for any S."""
    from i3dmm.train.module import latent_ramp

    sheet, paths, _ = spheres
    index, data, module = _module(sheet, paths)
    rows = [0, 0, 3, 5]  # a repeated scan counts once per row, as in the official code
    ids = index.ids([index.scans[r] for r in rows])
    with torch.no_grad():
        z_geo, z_col = module.latents.codes(ids)
    expected_mean = (z_geo.norm(dim=1) + z_col.norm(dim=1)).mean().item()
    w = LossWeights(sdf=0.0, color=0.0, landmark=0.0, deform=0.0, latent=1e-4, deform_grad=0.0)
    cfg = _cfg(latent_ramp_epochs=10)
    ramp = latent_ramp(cfg, 4)
    assert ramp == pytest.approx(0.5)  # official min(1, epoch / 100) with epochs from 1
    assert latent_ramp(cfg, 9) == 1.0 and latent_ramp(cfg, 50) == 1.0
    assert latent_ramp(_cfg(latent_ramp_epochs=0), 0) == 1.0
    for s in (64, 256):  # no 1/S: the term does not depend on the samples per scan
        opt = torch.optim.SGD(module.parameters(), lr=0.0)
        batch = gather_batch(data, rows, [0, 1, 2, 3], s, (0, s), torch.device("cpu"))
        terms = train_step(module, opt, batch, ids, w, ramp, amp_dtype=None)
        assert terms["latent"].item() == pytest.approx(expected_mean, rel=1e-6)
        assert terms["total"].item() == pytest.approx(1e-4 * 0.5 * expected_mean, rel=1e-6)


def test_landmarks_enter_the_sdf_loss_with_target_zero(spheres):
    """With the samples' targets set to the prediction, the SDF term is what the 16 landmarks
    contribute against target 0: sum_l |cl(s(x_l))| / (S + 16)."""
    sheet, paths, _ = spheres
    index, data, module = _module(sheet, paths)
    rows = list(range(6))
    s = 32
    batch = gather_batch(data, rows, rows, s, (7,), torch.device("cpu"))
    ids = index.ids(list(index.scans))
    with torch.no_grad():
        z_geo, z_col = module.latents.codes(ids)
        batch["sdf"] = module.model(batch["points"], z_geo, z_col)["sdf"]
        lms = fill_covered_ears(batch["landmarks"], module.ear_points[batch["scan_rows"]])
        at_lms = module.model(lms, z_geo, z_col)["sdf"].clamp(-0.1, 0.1)  # (6, 16)
        w = LossWeights(color=0.0, landmark=0.0, deform=0.0, latent=0.0, deform_grad=0.0)
        total, terms = module(batch, ids, w, 1.0)
    expected = at_lms.abs().sum(1) / (s + 16)
    assert expected.mean() > 1e-3  # untrained: the landmarks are off the zero level
    assert terms["sdf"].item() == pytest.approx(expected.mean().item(), rel=1e-4)
    assert total.item() == pytest.approx(terms["sdf"].item())


def test_batches_hold_equal_positive_and_negative_counts(spheres):
    sheet, paths, _ = spheres
    data = load_training_data(LatentIndex.from_sheet(sheet), paths)
    for r in range(6):
        assert 0.1 < (data.sdf[r] > 0).float().mean() < 0.9  # the files are not balanced
    b = gather_batch(data, list(range(6)), list(range(6)), 256, (0, 3, 0, 0), torch.device("cpu"))
    assert torch.equal((b["sdf"] > 0).sum(1), torch.full((6,), 128))
    assert torch.equal((b["sdf"] <= 0).sum(1), torch.full((6,), 128))
    # a scan without negative samples: everything from the positive ones, no error
    pos_only = TrainData(["a"], [data.points[0][:50]], [torch.full((50,), 0.2)],
                         [data.rgb[0][:50]], data.landmarks[:1])  # fmt: skip
    one = gather_batch(pos_only, [0], [0], 9, (1,), torch.device("cpu"))
    assert one["sdf"].shape == (1, 9) and torch.all(one["sdf"] > 0)


def test_pretraining_follows_the_step_schedule_and_uses_the_visible_landmarks(spheres):
    from i3dmm.train.pretrain import pretrain_batch, pretrain_learning_rate

    cfg = _cfg(pretrain_lr=5e-4, pretrain_lr_interval=250, lr_factor=0.5, pretrain_samples=100)
    assert pretrain_learning_rate(cfg, 249) == pytest.approx(5e-4)
    assert pretrain_learning_rate(cfg, 250) == pytest.approx(2.5e-4)
    assert pretrain_learning_rate(cfg, 1000) == pytest.approx(5e-4 / 16)
    sheet, paths, _ = spheres
    index = LatentIndex.from_sheet(sheet)
    data = load_training_data(index, paths)
    covered = index.scans.index("s2_neutral")  # ears covered: 8 visible landmarks
    points, target = pretrain_batch(data, covered, cfg, 0, torch.device("cpu"))
    assert points.shape == (1, 108, 3) and target.shape == (1, 108)
    assert torch.equal(target[0, 100:], torch.zeros(8))
    assert torch.equal(points[0, 100:], data.landmarks[covered, :8])
    assert (target[0, :100] > 0).sum() == 50


# ---------------------------------------------------------------------------------------------
# Resume under every schedule


def test_sequential_training_killed_in_its_colour_phase_resumes_to_the_same_weights(spheres):
    sheet, paths, tmp = spheres
    cfg = _cfg(epochs=3, checkpoint_every=2, schedule="sequential")  # 3 geometry + 3 colour
    full = run_training(TINY, cfg, sheet, paths, tmp / "full", tmp / "full/r.pt", "cpu", False)

    class Killed(Exception):
        pass

    def kill(epoch, row):
        if epoch == 4:  # second colour epoch done; the last checkpoint is after 4 epochs
            raise Killed

    with pytest.raises(Killed):
        run_training(TINY, cfg, sheet, paths, tmp / "x", tmp / "x/r.pt", "cpu", False, kill)
    resumed = run_training(TINY, cfg, sheet, paths, tmp / "x", tmp / "x/r.pt", "cpu", False)
    assert resumed.resumed_from == 4
    assert [h["phase"] for h in resumed.history] == ["geometry"] * 3 + ["color"] * 3
    a = io.load_torch(tmp / "full/model.pt")
    b = io.load_torch(tmp / "x/model.pt")
    for part in ("model", "latents"):
        for k, v in a[part].items():
            assert (v - b[part][k]).abs().max() <= 1e-6, (part, k)
    assert (a["ear_points"] - b["ear_points"]).abs().max() <= 1e-6
    assert [h["total"] for h in resumed.history] == pytest.approx(
        [h["total"] for h in full.history], rel=1e-6
    )


def test_resumable_allows_more_epochs_only_for_the_joint_schedule(spheres):
    from i3dmm.train.resume import config_copy, resumable

    sheet, _, _ = spheres
    index = LatentIndex.from_sheet(sheet)
    for schedule, expected in (("joint", True), ("sequential", False)):
        saved = _cfg(epochs=3, schedule=schedule)
        ckpt = {"format": 1, "config": config_copy(TINY, saved), "index": index.to_json(),
                "epoch": 3}  # fmt: skip
        longer = _cfg(epochs=5, schedule=schedule)
        assert resumable(ckpt, config_copy(TINY, longer), index, longer) is expected, schedule
        assert resumable(ckpt, config_copy(TINY, saved), index, saved)
    seq = _cfg(epochs=3, schedule="sequential")
    late = {"format": 1, "config": config_copy(TINY, seq), "index": index.to_json(), "epoch": 5}
    assert resumable(late, config_copy(TINY, seq), index, seq)  # in the colour phase
    assert not resumable(dict(late, epoch=7), config_copy(TINY, seq), index, seq)


# ---------------------------------------------------------------------------------------------
# Launch and structure


def test_torchrun_argv_runs_the_train_entry_point_per_process(tmp_path):
    argv = torchrun_argv(4, tmp_path / "s.tsv", tmp_path / "samples", tmp_path / "out",
                         tmp_path / "c.json", resume=tmp_path / "r.pt", python="py")  # fmt: skip
    assert argv[:5] == ["py", "-m", "torch.distributed.run", "--standalone", "--nproc-per-node=4"]
    assert argv[5:8] == ["-m", "i3dmm.cli", "train"]
    opts = dict(zip(argv[8::2], argv[9::2], strict=True))
    assert opts == {"--sheet": str(tmp_path / "s.tsv"), "--samples": str(tmp_path / "samples"),
                    "--out": str(tmp_path / "out"), "--config": str(tmp_path / "c.json"),
                    "--resume": str(tmp_path / "r.pt")}  # fmt: skip
    from i3dmm.cli import build_parser

    args = build_parser().parse_args(argv[7:])  # the CLI accepts what torchrun passes on
    assert args.func.__name__ == "_train" and args.resume == str(tmp_path / "r.pt")
    with pytest.raises(ValueError, match="processes"):
        torchrun_argv(1, "s", "d", "o", "c")


def test_a_crafted_resume_file_is_not_unpickled_and_training_starts_afresh(spheres):
    sheet, paths, tmp = spheres
    marker = tmp / "marker"

    class WritesMarker:
        def __reduce__(self):
            return (os.mkdir, (str(marker),))

    (tmp / "c").mkdir()
    torch.save({"format": 1, "payload": WritesMarker()}, tmp / "c/r.pt")
    res = run_training(TINY, _cfg(epochs=1), sheet, paths, tmp / "c", tmp / "c/r.pt", "cpu", False)
    assert res.resumed_from is None and len(res.history) == 1
    assert not marker.exists() and (tmp / "c/model.pt").exists()


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 cut short"], ids=["empty", "truncated"])
def test_a_corrupt_resume_file_is_ignored_with_a_warning_naming_it(spheres, content, caplog):
    sheet, paths, tmp = spheres
    out = tmp / f"corrupt_{len(content)}"
    out.mkdir()
    (out / "r.pt").write_bytes(content)
    with caplog.at_level(logging.WARNING):
        res = run_training(TINY, _cfg(epochs=1), sheet, paths, out, out / "r.pt", "cpu", False)
    assert res.resumed_from is None and len(res.history) == 1
    assert any(str(out / "r.pt") in r.getMessage() for r in caplog.records)


def test_landmark_only_scans_join_the_pairwise_term(spheres):
    from i3dmm.model.losses import fill_covered_ears, landmark_loss
    from i3dmm.train.data import landmark_extra_rows

    sheet, paths, _ = spheres
    index, data, module = _module(sheet, paths)
    rows = [0, 1]
    extra = landmark_extra_rows(len(index.scans), rows, 3, (0, 5))
    assert len(extra) == 3 and not set(extra) & set(rows)
    assert extra == landmark_extra_rows(len(index.scans), rows, 3, (0, 5))  # seeded
    assert len(landmark_extra_rows(len(index.scans), rows, 99, (0, 5))) == len(index.scans) - 2
    batch = gather_batch(data, rows, rows, 16, (0,), torch.device("cpu"), extra)
    assert batch["points"].shape[0] == 2 and batch["landmarks"].shape[0] == 5
    ids = index.ids([index.scans[r] for r in rows + extra])
    _, terms = module(batch, ids, LossWeights(), 1.0)
    with torch.no_grad():  # the pairwise term over all 5 scans' mapped landmarks
        z_geo, _ = module.latents.codes(ids)
        lms = fill_covered_ears(batch["landmarks"], module.ear_points[batch["scan_rows"]])
        expected = landmark_loss(lms + module.model.deform(lms, z_geo))
    assert float(terms["landmark"]) == pytest.approx(float(expected), rel=1e-4)
    plain = gather_batch(data, rows, rows, 16, (0,), torch.device("cpu"))
    _, t2 = module(plain, index.ids([index.scans[r] for r in rows]), LossWeights(), 1.0)
    assert float(t2["landmark"]) != pytest.approx(float(expected), rel=1e-3)


def test_training_with_landmark_only_scans_stores_the_training_landmarks(spheres):
    sheet, paths, tmp = spheres
    cfg = _cfg(epochs=2, landmark_scans=2)
    a = run_training(TINY, cfg, sheet, paths, tmp / "e", tmp / "e/resume.pt", "cpu", False)
    b = run_training(TINY, _cfg(epochs=2), sheet, paths, tmp / "f", tmp / "f/r.pt", "cpu", False)
    assert a.history[0]["landmark"] != pytest.approx(b.history[0]["landmark"], rel=1e-3)
    ck = load_checkpoint(tmp / "e/model.pt")
    assert ck.landmarks.shape == (6, 16, 3)
    data = load_training_data(ck.index, paths)
    torch.testing.assert_close(ck.landmarks, data.landmarks, equal_nan=True)
    assert torch.isfinite(ck.reference_landmarks()).all()

"""Checkpoint and latents files load with weights_only=True (i3dmm.io.load_torch)."""

import os

import pandas as pd
import pytest
import torch

from i3dmm import io
from i3dmm.inference.fit import FitConfig, FitResult, latents_record
from i3dmm.model.checkpoint import LatentIndex, load_checkpoint
from i3dmm.model.latents import LatentTables
from i3dmm.model.losses import LossWeights
from i3dmm.model.networks import I3DMM
from i3dmm.train.config import TrainConfig
from i3dmm.train.module import TrainModule, make_optimizer, train_step
from i3dmm.train.resume import checkpoint_record, config_copy
from tests.support.tiny_models import tiny_config

TINY = tiny_config()


class _WritesMarker:
    """Unpickling this calls a function with a side effect (what a crafted file would do)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (os.mkdir, (self.path,))


def test_a_file_whose_unpickling_runs_code_is_refused(tmp_path):
    bad = tmp_path / "crafted.pt"
    marker = tmp_path / "marker"
    torch.save({"model": {}, "payload": _WritesMarker(marker)}, bad)
    with pytest.raises(ValueError, match="crafted.pt") as err:
        io.load_torch(bad)
    assert "refusing to load" in str(err.value) and "mkdir" in str(err.value)
    assert not marker.exists()
    with pytest.raises(ValueError, match="crafted.pt"):
        load_checkpoint(bad)
    assert not marker.exists()


def test_what_training_and_fitting_write_loads_back(tmp_path):
    sheet = pd.DataFrame({"scan": ["a", "b"], "subject": ["s1", "s2"],
                          "expression": ["neutral"] * 2, "hairstyle": ["short", "long"],
                          "split": ["train"] * 2})  # fmt: skip
    index = LatentIndex.from_sheet(sheet)
    model = I3DMM(TINY, seed=0)
    module = TrainModule(model, LatentTables(2, 1, 4, 3, TINY), torch.zeros(2, 2, 3))
    opt = make_optimizer(module, TrainConfig())
    batch = {"points": torch.rand(2, 8, 3), "sdf": torch.rand(2, 8) - 0.5,
             "rgb": torch.rand(2, 8, 3), "landmarks": torch.rand(2, 16, 3),
             "scan_rows": torch.arange(2)}  # fmt: skip
    train_step(module, opt, batch, index.ids(["a", "b"]), LossWeights(), amp_dtype=None)
    history = [{"epoch": 0, "total": 1.0, "phase": "joint"}]
    ck = checkpoint_record(module, opt, 1, config_copy(TINY, TrainConfig()), index, history,
                           [0.5], "a")  # fmt: skip
    io.save_torch(tmp_path / "model.pt", ck)
    back = load_checkpoint(tmp_path / "model.pt")
    assert back.epoch == 1 and back.index == index
    assert torch.equal(back.latents.geo_id.weight, module.latents.geo_id.weight)
    state = io.load_torch(tmp_path / "model.pt")["optimizer"]
    assert state["param_groups"][0]["name"] == "net" and len(state["state"]) > 0
    result = FitResult(torch.zeros(12), torch.zeros(8), [{"total": 1.0}], [1.0], 0.1)
    io.save_torch(tmp_path / "latents.pt", latents_record("t", result, FitConfig()))
    rec = io.load_torch(tmp_path / "latents.pt")
    assert rec["scan"] == "t" and rec["z_geo"].shape == (12,) and rec["config"]["init"]


def test_numpy_values_are_saved_as_plain_data(tmp_path):
    import numpy as np

    record = {"z_geo": np.ones(3, np.float32), "n": np.float32(2.5),
              "names": np.array(["a", "b"]), "t": (np.int64(1),)}  # fmt: skip
    io.save_torch(tmp_path / "fit.pt", record)
    back = io.load_torch(tmp_path / "fit.pt")
    assert torch.equal(back["z_geo"], torch.ones(3)) and back["n"] == 2.5
    assert back["names"] == ["a", "b"] and back["t"] == (1,)


def test_extraction_uses_the_clamp_the_model_was_trained_with(tmp_path):
    """``extract.sdf_clamp: null`` takes the checkpoint's training clamp (model units), so a
    model trained in another frame (another clamp in units) is extracted with its own."""
    import dataclasses

    import numpy as np

    from i3dmm.inference.extract import ExtractConfig, extract_mesh, with_model_clamp

    sheet = pd.DataFrame({"scan": ["a"], "subject": ["s1"], "expression": ["neutral"],
                          "hairstyle": ["short"], "split": ["train"]})  # fmt: skip
    index = LatentIndex.from_sheet(sheet)
    module = TrainModule(I3DMM(TINY, seed=0), LatentTables(1, 1, 4, 3, TINY), torch.zeros(1, 2, 3))
    train = TrainConfig(loss=dataclasses.replace(LossWeights(), clamp=0.0731))
    opt = make_optimizer(module, train)
    ck = checkpoint_record(module, opt, 1, config_copy(TINY, train), index, [], [0.5], "a")
    io.save_torch(tmp_path / "model.pt", ck)
    model = load_checkpoint(tmp_path / "model.pt").model
    assert model.trained_clamp == pytest.approx(0.0731)
    assert with_model_clamp(ExtractConfig(), model).sdf_clamp == pytest.approx(0.0731)
    assert with_model_clamp(ExtractConfig(sdf_clamp=0.0), model).sdf_clamp == 0.0
    assert with_model_clamp(ExtractConfig(), I3DMM(TINY)).sdf_clamp is None  # untrained
    ball = lambda p: np.linalg.norm(p, axis=1) - 0.5  # noqa: E731
    with pytest.raises(ValueError, match="sdf_clamp is None"):
        extract_mesh(ball, ExtractConfig(resolution=16, coarse_resolution=8))
    assert len(extract_mesh(ball, ExtractConfig(resolution=16, coarse_resolution=16))[0]) > 0

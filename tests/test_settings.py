"""One source of defaults: the stage dataclasses hold the demo's values, the shipped configs
only what they change, and ``i3dmm config`` prints every key from the dataclasses."""

import dataclasses

import pytest
import yaml

from i3dmm.config import load_yaml
from i3dmm.settings import defaults_yaml, restated_defaults, stage_classes, stage_configs
from i3dmm.train.config import TrainConfig
from tests.support import ROOT

#: Sections where config/paper.yaml pins the paper's values even where they equal the demo's.
PAPER_PINNED = {"model", "train", "fit", "sampling", "extract"}


def test_the_demo_config_is_the_dataclass_defaults():
    cfg = stage_configs(load_yaml(ROOT / "config" / "config.yaml"))
    for name, cls in stage_classes().items():
        assert cfg[name] == cls(), f"config.yaml's {name} section differs from the defaults"


@pytest.mark.parametrize("name", ["config.yaml", "cpu.yaml", "paper.yaml"])
def test_shipped_configs_restate_no_default(name):
    cfg = load_yaml(ROOT / "config" / name)
    pinned = PAPER_PINNED if name == "paper.yaml" else set()
    restated = [
        key
        for section, cls in stage_classes().items()
        if section not in pinned
        for key in restated_defaults(cfg.get(section) or {}, cls, f"{section}.")
    ]
    assert not restated, f"{name} restates defaults (a second copy of each): {restated}"


def test_a_restated_or_changed_default_is_caught():
    assert restated_defaults({"epochs": 200, "lr_net": 1e-3}, TrainConfig) == ["epochs"]
    assert restated_defaults({"loss": {"sdf": 1.0, "color": 0.5}}, TrainConfig) == ["loss.sdf"]
    # an overlay's value that a changed default now equals is caught the same way
    moved = dataclasses.make_dataclass(
        "Moved", [("epochs", int, dataclasses.field(default=800))], frozen=True
    )
    assert restated_defaults({"epochs": 800}, moved) == ["epochs"]


def test_i3dmm_config_prints_every_default_with_its_meaning():
    text = defaults_yaml()
    assert stage_configs(yaml.safe_load(text)) == {n: c() for n, c in stage_classes().items()}
    assert "# Joint-training epochs" in text and "epochs: 200" in text

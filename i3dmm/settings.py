"""The workflow config as typed stage configs: one frozen dataclass per config section.

The dataclass defaults are the one source of every default (they are the demo's values);
``config/config.yaml`` and the shipped overlays list only what they change.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any


def stage_classes() -> dict[str, type]:
    """{config section: its frozen dataclass}, imported on demand."""
    from i3dmm.apps.common import AppsConfig
    from i3dmm.evaluate.metrics import EvaluateConfig
    from i3dmm.inference.extract import ExtractConfig
    from i3dmm.inference.fit import FitConfig
    from i3dmm.model.networks import ModelConfig
    from i3dmm.preprocess.config import PreprocessConfig
    from i3dmm.preprocess.landmarks import LandmarkConfig
    from i3dmm.sampling import SamplingConfig
    from i3dmm.synthetic.generator import SynthConfig
    from i3dmm.train.config import TrainConfig

    return {
        "synth": SynthConfig,
        "landmarks": LandmarkConfig,
        "preprocess": PreprocessConfig,
        "sampling": SamplingConfig,
        "model": ModelConfig,
        "train": TrainConfig,
        "fit": FitConfig,
        "extract": ExtractConfig,
        "evaluate": EvaluateConfig,
        "apps": AppsConfig,
    }


def stage_configs(config: Mapping[str, Any]) -> dict[str, Any]:
    """Every stage section of ``config`` checked in depth (unknown keys, types, ranges) and
    built into its dataclass, missing keys taking their defaults.

    Raises ``ValueError`` naming the section and key.
    """
    from i3dmm.config import from_mapping

    return {
        name: from_mapping(cls, config.get(name) or {}, prefix=f"{name}.")
        for name, cls in stage_classes().items()
    }


def check_ablation_variants(config: Mapping[str, Any]) -> None:
    """Every ablation variant's sections (section ``ablations``: name -> overrides) merged
    into ``config`` and checked like the stage sections, so that a wrong key fails when the
    workflow is parsed, not only when the variant's jobs run. Raises ``ValueError``."""
    from i3dmm.config import from_mapping
    from i3dmm.evaluate.ablation import variant_section

    classes = stage_classes()
    variants = config.get("ablations") or {}
    for variant, override in variants.items():
        for section in override or {}:
            if section not in classes:
                raise ValueError(
                    f"ablations.{variant}: unknown config section {section!r}, "
                    f"expected one of {sorted(classes)}"
                )
            merged = variant_section(config, variants, variant, section)
            from_mapping(classes[section], merged, prefix=f"ablations.{variant}.{section}.")


def restated_defaults(section: Mapping[str, Any], cls: type, prefix: str = "") -> list[str]:
    """The keys of a config ``section`` (nested sections included) whose value equals the
    dataclass default: each is a second copy of a default, which a shipped config must not
    hold. Returns dotted key names."""
    from i3dmm.config import from_mapping

    out = []
    defaults = cls()
    for key, value in section.items():
        name = f"{prefix}{key}"
        default = getattr(defaults, key)
        if dataclasses.is_dataclass(default) and isinstance(value, Mapping):
            out += restated_defaults(value, type(default), f"{name}.")
        elif getattr(from_mapping(cls, {key: value}), key) == default:
            out.append(name)
    return out


def field_docs(cls: type) -> dict[str, str]:
    """{field: its documentation}: the ``#:`` comment lines above each field of ``cls``."""
    import inspect

    docs, pending = {}, []
    for line in inspect.getsource(cls).splitlines():
        text = line.strip()
        if text.startswith("#:"):
            pending.append(text[2:].strip())
        elif ":" in text and text.split(":")[0].isidentifier() and not text.startswith("def "):
            docs.setdefault(text.split(":")[0], " ".join(pending))
            pending = []
        elif not text.startswith("#"):
            pending = []
    return docs


def defaults_yaml(indent: int = 0, classes: Mapping[str, type] | None = None) -> str:
    """Every stage section with its defaults as commented YAML (what ``i3dmm config``
    prints): the one reference of the config keys, generated from the dataclasses."""
    import textwrap

    import yaml

    lines = []
    for name, cls in (stage_classes() if classes is None else classes).items():
        lines += _section_lines(name, cls(), indent, textwrap, yaml)
    return "\n".join(lines) + "\n"


def _section_lines(name: str, value: Any, indent: int, textwrap, yaml) -> list[str]:
    pad = " " * indent
    out = [f"{pad}{name}:"]
    docs = field_docs(type(value))
    for f in dataclasses.fields(value):
        doc = docs.get(f.name, "")
        for line in textwrap.wrap(doc, 96 - indent):
            out.append(f"{pad}  # {line}")
        item = getattr(value, f.name)
        if dataclasses.is_dataclass(item):
            out += _section_lines(f.name, item, indent + 2, textwrap, yaml)
            continue
        if isinstance(item, tuple):
            item = list(item)
        dumped = yaml.safe_dump({f.name: item}, default_flow_style=True, width=1000).strip()
        out.append(f"{pad}  {dumped.removeprefix('{').removesuffix('}')}")
    return out

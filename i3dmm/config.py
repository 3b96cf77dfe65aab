"""Typed, frozen stage configs built from the (schema-validated) workflow config.

Each stage module defines a frozen dataclass; :func:`from_mapping` builds it from the stage's
section of ``config.yaml`` and rejects unknown keys and wrong types with a ``ValueError``
naming the key.
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")
#: A decimal number as text: YAML 1.1 (PyYAML, Snakemake's config reader) reads ``1e-4``
#: (no dot in the mantissa) as a string, so such strings are taken as the numbers they spell.
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


def load_yaml(path: str | Path) -> dict:
    with open(path) as f:
        return yaml.safe_load(f) or {}


def _coerce(name: str, value: Any, tp: Any) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(name, value, arg)
            except ValueError as exc:
                errors.append(str(exc))
        raise ValueError("; ".join(errors))
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ValueError(f"config key {name!r} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(name, v, args[0]) for v in value)
        if len(args) != len(value):
            raise ValueError(f"config key {name!r} must have {len(args)} entries, got {value!r}")
        return tuple(_coerce(name, v, a) for v, a in zip(value, args, strict=True))
    if origin is typing.Literal:
        if value not in typing.get_args(tp):
            raise ValueError(f"config key {name!r} must be one of {typing.get_args(tp)}")
        return value
    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, prefix=f"{name}.")
    if tp is float:
        if isinstance(value, str) and _NUMBER.fullmatch(value.strip()):
            return float(value)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"config key {name!r} must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"config key {name!r} must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"config key {name!r} must be true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"config key {name!r} must be a string, got {value!r}")
        return value
    return value


def from_mapping(cls: type[T], mapping: Mapping[str, Any] | None, prefix: str = "") -> T:
    """Build the frozen dataclass ``cls`` from ``mapping`` (missing keys take defaults).

    Raises ``ValueError`` for unknown keys and wrongly typed values.
    """
    mapping = dict(mapping or {})
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        raise ValueError(f"unknown config keys for {cls.__name__}: {[prefix + k for k in unknown]}")
    kwargs = {k: _coerce(prefix + k, v, hints[k]) for k, v in mapping.items()}
    obj = cls(**kwargs)
    check = getattr(obj, "check", None)
    if callable(check):
        check()
    return obj


def to_mapping(obj: Any) -> dict:
    """A dataclass config back to plain dicts/lists (for copying next to outputs)."""
    return dataclasses.asdict(obj)

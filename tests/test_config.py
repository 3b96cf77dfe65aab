from dataclasses import dataclass

import pytest

from i3dmm.config import from_mapping


@dataclass(frozen=True)
class Inner:
    radius: float = 0.1


@dataclass(frozen=True)
class Cfg:
    n: int = 3
    name: str = "x"
    sizes: tuple[int, ...] = (1, 2)
    inner: Inner = Inner()
    opt: float | None = None

    def check(self):
        if self.n < 0:
            raise ValueError("n must be >= 0")


def test_defaults_and_coercion():
    cfg = from_mapping(Cfg, {"sizes": [4, 5], "inner": {"radius": 1}, "opt": 2})
    assert cfg == Cfg(sizes=(4, 5), inner=Inner(radius=1.0), opt=2.0)
    assert from_mapping(Cfg, None) == Cfg()


@pytest.mark.parametrize(
    ("mapping", "message"),
    [
        ({"m": 1}, "unknown config keys.*'m'"),
        ({"n": "3"}, "'n' must be an integer"),
        ({"n": True}, "'n' must be an integer"),
        ({"inner": {"r": 1}}, r"inner\.r"),
        ({"n": -1}, "n must be >= 0"),
    ],
)
def test_errors_name_the_key(mapping, message):
    with pytest.raises(ValueError, match=message):
        from_mapping(Cfg, mapping)


def test_numbers_yaml_reads_as_strings_are_numbers():
    import yaml

    doc = yaml.safe_load("radius: 1e-4\nopt: -2.5E+3\n")  # YAML 1.1: no dot, a string
    assert isinstance(doc["radius"], str)
    cfg = from_mapping(Cfg, {"inner": {"radius": doc["radius"]}, "opt": doc["opt"]})
    assert cfg.inner.radius == 1e-4 and cfg.opt == -2500.0
    with pytest.raises(ValueError, match="'inner.radius' must be a number"):
        from_mapping(Cfg, {"inner": {"radius": "1e-4 mm"}})

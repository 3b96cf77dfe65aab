"""open3d without its plotly viewer: ``import open3d`` also imports
``open3d.visualization.draw_plotly``, which imports dash and plotly (0.4-0.5 s of a job's start on
2 cores, a third of open3d's import). No step of ours draws with plotly, so :func:`open3d` puts a
stand-in for that one module in place before the import; the stand-in loads the real module the
first time one of its functions is called, so ``open3d.visualization.draw_plotly(...)`` still
works. Where open3d's layout is not the expected one, it is a plain ``import open3d``.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

_PLOTLY = "open3d.visualization.draw_plotly"
_PLOTLY_NAMES = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


def open3d() -> types.ModuleType:
    """The open3d module, imported (once per process) without dash and plotly."""
    if "open3d" not in sys.modules:
        stand_in = _plotly_stand_in()
        if stand_in is not None:
            sys.modules[_PLOTLY] = stand_in
    import open3d as o3d

    return o3d


def _plotly_stand_in() -> types.ModuleType | None:
    spec = importlib.util.find_spec("open3d")
    if spec is None or spec.origin is None:
        return None
    source = Path(spec.origin).parent / "visualization" / "draw_plotly.py"
    if not source.is_file():
        return None
    module = types.ModuleType(_PLOTLY, "open3d's plotly viewer, loaded on first use")

    def real() -> types.ModuleType:
        loaded = sys.modules.get(_PLOTLY)
        if loaded is not None and loaded is not module:
            return loaded
        real_spec = importlib.util.spec_from_file_location(_PLOTLY, source)
        assert real_spec is not None and real_spec.loader is not None
        loaded = importlib.util.module_from_spec(real_spec)
        sys.modules[_PLOTLY] = loaded
        try:
            real_spec.loader.exec_module(loaded)
        except BaseException:
            sys.modules[_PLOTLY] = module
            raise
        return loaded

    def forward(name: str):
        def call(*args, **kwargs):
            return getattr(real(), name)(*args, **kwargs)

        call.__name__ = call.__qualname__ = name
        return call

    for name in _PLOTLY_NAMES:
        setattr(module, name, forward(name))
    return module

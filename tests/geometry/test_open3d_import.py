"""open3d without its plotly viewer: a job that queries a surface loads neither dash nor plotly,
and open3d's plotly functions still work when someone calls them."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(code: str) -> str:
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_a_surface_query_loads_neither_dash_nor_plotly():
    out = _run(
        """
        import sys
        import numpy as np
        from i3dmm.geometry.surface import query_surface

        v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
        f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
        q = query_surface(v, f, np.array([[0.1, 0.1, 0.1], [2.0, 2.0, 2.0]]))
        print(np.sign(q.sdf).tolist(), "dash" in sys.modules, "plotly" in sys.modules)
        """
    )
    assert out == "[-1.0, 1.0] False False"


def test_open3d_plotly_functions_still_load_on_first_call():
    out = _run(
        """
        import sys
        import numpy as np
        from i3dmm.geometry.open3d_import import open3d

        o3d = open3d()
        before = "dash" in sys.modules
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.eye(3)))
        fig = o3d.visualization.get_plotly_fig([cloud])
        again = o3d.visualization.get_plotly_fig([cloud])
        print(before, type(fig).__name__, type(again).__name__, "dash" in sys.modules)
        """
    )
    assert out == "False Figure Figure True"


def test_open3d_already_imported_is_returned_as_it_is():
    out = _run(
        """
        import open3d
        from i3dmm.geometry.open3d_import import open3d as load

        print(load() is open3d)
        """
    )
    assert out == "True"

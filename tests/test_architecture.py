"""The library's shape: stage packages import only the layers below them, never a sibling
stage; no import circle inside a package (type-checking imports included); modules and
functions stay short enough to read at once."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "i3dmm"

# Layers, lowest first: a module may import its own package and the layers below its own;
# the base modules may import each other; stage packages never import a sibling stage.
BASE = {"config", "io", "contract", "log", "render", "geometry", "provenance"}
LAYERS = [BASE, {"model"}, {"inference"}]
STAGES = {"preprocess", "sampling", "train", "evaluate", "apps", "synthetic"}
TOP = {"cli", "viewer", "settings"}

MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 60


def _unit(path: Path) -> str:
    """Top-level package or module of ``i3dmm`` a file belongs to."""
    return path.relative_to(PACKAGE).parts[0].removesuffix(".py")


def _rank(unit: str) -> int:
    for i, layer in enumerate(LAYERS):
        if unit in layer:
            return i
    if unit in STAGES:
        return len(LAYERS)
    if unit in TOP:
        return len(LAYERS) + 1
    raise AssertionError(f"i3dmm.{unit} is in no layer of tests/test_architecture.py")


def _imports(path: Path) -> set[str]:
    """Top-level i3dmm units imported anywhere in ``path`` (function-level imports too)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "i3dmm" and len(parts) > 1:
                out.add(parts[1])
    return out


def _sources():
    return sorted(
        p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent != PACKAGE
    )


def test_arrows_point_down_never_sideways():
    wrong = []
    for path in _sources():
        unit = _unit(path)
        for other in _imports(path) - {unit}:
            if other not in {u for layer in LAYERS for u in layer} | STAGES | TOP:
                continue  # a name imported from the package root (e.g. `from i3dmm import io`)
            if _rank(other) > _rank(unit) or (_rank(other) == _rank(unit) and unit in STAGES):
                wrong.append(f"{path.relative_to(PACKAGE.parent)} imports i3dmm.{other}")
    assert not wrong, "\n".join(wrong)


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _module_graph() -> dict[str, set[str]]:
    """{module: the i3dmm modules it imports anywhere}, ``from a import b`` counted as an
    import of module ``a.b`` where that is a module and of ``a`` otherwise."""
    modules = {_module_name(p) for p in PACKAGE.rglob("*.py")}
    graph = {}
    for path in PACKAGE.rglob("*.py"):
        edges = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                edges |= {a.name for a in node.names if a.name in modules}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                subs = {f"{node.module}.{a.name}" for a in node.names} & modules
                edges |= subs or ({node.module} & modules)
        graph[_module_name(path)] = edges - {_module_name(path)}
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Import circles among modules of one package (Tarjan's strongly connected components
    of each package's subgraph; a package's __init__ counts as one of its modules)."""
    out = []
    for package in {m.rpartition(".")[0] for m in graph} | set(graph):
        members = {m for m in graph if m.rpartition(".")[0] == package or m == package}
        index, low, stack, on, count = {}, {}, [], set(), [0]

        def visit(v, members=members, index=index, low=low, stack=stack, on=on, count=count):
            index[v] = low[v] = count[0]
            count[0] += 1
            stack.append(v)
            on.add(v)
            for w in graph[v] & members:
                if w not in index:
                    visit(w)
                    low[v] = min(low[v], low[w])
                elif w in on:
                    low[v] = min(low[v], index[w])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))

        for v in sorted(members):
            if v not in index:
                visit(v)
    return sorted({tuple(c) for c in out})


def test_no_import_circle_inside_a_package():
    circles = _circles(_module_graph())
    assert not circles, "import circles: " + "; ".join(" <-> ".join(c) for c in circles)


def test_the_circle_check_catches_a_circle_behind_type_checking():
    graph = {"p.a": {"p.b"}, "p.b": {"p.a"}, "p.c": {"p.a"}, "q": {"p.c"}}
    assert _circles(graph) == [("p.a", "p.b")]
    graph = _module_graph()
    graph["i3dmm.model.config"] = graph["i3dmm.model.config"] | {"i3dmm.model.networks"}
    assert ("i3dmm.model.config", "i3dmm.model.networks") in _circles(graph)


def test_every_module_is_in_a_layer():
    for path in _sources():
        _rank(_unit(path))


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_modules_and_functions_are_short(path):
    text = path.read_text()
    assert len(text.splitlines()) <= MAX_MODULE_LINES, f"{path.name} is over {MAX_MODULE_LINES}"
    long = [
        f"{n.name} ({n.end_lineno - n.lineno + 1} lines)"
        for n in ast.walk(ast.parse(text))
        if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)
        and n.end_lineno - n.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, f"{path.name}: {long}"


def test_the_layer_check_catches_a_sideways_import(tmp_path):
    probe = PACKAGE / "apps" / "latent.py"
    assert "evaluate" not in _imports(probe)
    bad = tmp_path / "x.py"
    bad.write_text("def f():\n    from i3dmm.evaluate.metrics import face_mask\n")
    assert _imports(bad) == {"evaluate"}

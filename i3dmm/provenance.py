"""Which library code a workflow script runs, and a content hash of it.

Snakemake's code trigger sees a rule's script but not the library modules that script
imports. The workflow passes each rule :func:`code_version` of its script as a param: editing
a module re-runs exactly the rules whose scripts import it (directly or through other
modules), while moving the project to another folder changes nothing (the hash covers module
names and contents, never paths).
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
from pathlib import Path


def package_root(package: str = "i3dmm") -> Path:
    """The source folder of an importable ``package`` (without importing it)."""
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise ValueError(f"package: {package!r} is not an importable package")
    return Path(next(iter(spec.submodule_search_locations)))


def _module_file(root: Path, name: str) -> Path | None:
    """The source file of module ``name`` (dotted, package first) under ``root``."""
    path = root.joinpath(*name.split(".")[1:])
    for origin in (path / "__init__.py", path.with_suffix(".py")):
        if origin.is_file():
            return origin
    return None


def _imported_names(path: Path, package: str) -> set[str]:
    """Absolute module names (and ``module.attribute`` candidates) that ``path`` imports
    anywhere, function-level imports included; ``package`` resolves relative imports."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)
    return names


def _imports(path: Path, package: str, root: Path, top: str) -> set[tuple[str, Path]]:
    """(module name, file) of every ``top`` module that ``path`` imports, with the parent
    packages whose ``__init__`` the import runs."""
    found = set()
    for name in _imported_names(path, package):
        if name != top and not name.startswith(f"{top}."):
            continue
        parts = name.split(".")
        for k in range(1, len(parts) + 1):
            origin = _module_file(root, ".".join(parts[:k]))
            if origin is not None:
                found.add((".".join(parts[:k]), origin))
    return found


def library_modules(
    script: Path, package: str = "i3dmm", root: Path | None = None
) -> dict[str, Path]:
    """The modules of ``package`` that ``script`` runs: its imports and theirs, transitively.

    Args:
        script: a Python file (a workflow script).
        package: the top-level package whose modules are followed.
        root: its source folder (default: where ``package`` is importable from).
    Returns:
        {dotted module name: source file}.
    """
    script = Path(script)
    if not script.is_file():
        raise ValueError(f"script: {script} does not exist")
    root = package_root(package) if root is None else Path(root)
    todo = list(_imports(script, "", root, package))
    seen: dict[str, Path] = {}
    while todo:
        name, origin = todo.pop()
        if name in seen:
            continue
        seen[name] = origin
        parent = name if origin.name == "__init__.py" else name.rpartition(".")[0]
        todo.extend(_imports(origin, parent, root, package))
    return seen


def code_version(script: Path, package: str = "i3dmm", root: Path | None = None) -> str:
    """16 hex digits of a hash over the names and contents of :func:`library_modules`."""
    digest = hashlib.sha256()
    for name, origin in sorted(library_modules(script, package, root).items()):
        for part in (name.encode(), origin.read_bytes()):
            digest.update(hashlib.sha256(part).digest())
    return digest.hexdigest()[:16]

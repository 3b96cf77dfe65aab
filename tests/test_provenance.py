"""i3dmm.provenance: the library modules a script runs, found by following its imports."""

import pytest

from i3dmm.provenance import code_version, library_modules, package_root
from tests.support import ROOT


@pytest.fixture
def package(tmp_path):
    """pkg/{__init__, a, b, c, sub/{__init__, d}}: b imports a (inside a function), sub.d
    imports b relatively; c is imported by nothing."""
    root = tmp_path / "pkg"
    (root / "sub").mkdir(parents=True)
    (root / "__init__.py").write_text("")
    (root / "a.py").write_text("X = 1\n")
    (root / "b.py").write_text("def f():\n    from pkg.a import X\n    return X\n")
    (root / "c.py").write_text("Y = 2\n")
    (root / "sub" / "__init__.py").write_text("")
    (root / "sub" / "d.py").write_text("from .. import b\n")
    script = tmp_path / "script.py"
    script.write_text("import os\nfrom pkg.sub.d import b\n")
    return root, script


def test_imports_are_followed_through_functions_relative_imports_and_parents(package):
    root, script = package
    found = library_modules(script, "pkg", root)
    assert set(found) == {"pkg", "pkg.sub", "pkg.sub.d", "pkg.b", "pkg.a"}
    assert found["pkg.a"] == root / "a.py"


def test_the_hash_changes_with_an_imported_module_only(package):
    root, script = package
    before = code_version(script, "pkg", root)
    (root / "c.py").write_text("Y = 3\n")  # imported by nothing the script runs
    assert code_version(script, "pkg", root) == before
    (root / "a.py").write_text("X = 2\n")
    assert code_version(script, "pkg", root) != before


def test_the_hash_does_not_depend_on_where_the_project_is(package, tmp_path):
    import shutil

    root, script = package
    moved = tmp_path / "elsewhere"
    shutil.copytree(root.parent, moved, ignore=shutil.ignore_patterns("elsewhere"))
    assert code_version(moved / "script.py", "pkg", moved / "pkg") == code_version(
        script, "pkg", root
    )


def test_workflow_scripts_resolve_to_the_installed_library():
    found = library_modules(ROOT / "workflow" / "scripts" / "tables.py")
    assert "i3dmm.evaluate.tables" in found
    assert found["i3dmm.evaluate.tables"].parent.parent == package_root("i3dmm")
    with pytest.raises(ValueError, match="does not exist"):
        library_modules(ROOT / "workflow" / "scripts" / "no_such_script.py")

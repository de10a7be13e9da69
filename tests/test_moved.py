"""The import paths of the modules that moved into the stage packages still work, for one release, with a warning."""

import importlib
import sys
import warnings

import pytest

from benchmarks._moved import MOVED


def _fresh_import(name):
    sys.modules.pop(name, None)
    return importlib.import_module(name)


@pytest.mark.parametrize("old, new", sorted(MOVED.items()))
def test_an_old_path_warns_naming_the_new_one_and_gives_its_names(old, new):
    with pytest.warns(DeprecationWarning, match=f"{old} is deprecated .*: import {new}$"):
        shim = _fresh_import(old)
    target = importlib.import_module(new)
    public = [n for n in dir(target) if not n.startswith("__")]
    assert public and all(getattr(shim, n) is getattr(target, n) for n in public)
    with pytest.raises(AttributeError):
        shim.no_such_name_anywhere


def test_the_paths_users_scripts_use_keep_working():
    with pytest.warns(DeprecationWarning, match="import benchmarks.run.suite"):
        from_old = _fresh_import("benchmarks.suite").run
    import benchmarks.run

    assert from_old is benchmarks.run.run
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the report's and the registry's paths did not move: no warning
        from benchmarks.registry import get  # noqa: F401
        from benchmarks.report import write_report  # noqa: F401


def test_nothing_in_the_project_imports_an_old_path():
    import ast
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    bad = []
    for path in sorted(p for pkg in ("benchmarks", "davincinet", "dvbase", "tests", "examples")
                       for p in (repo / pkg).rglob("*.py")):
        if path.name == "test_moved.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module] if isinstance(node, ast.ImportFrom) and node.module and not node.level else []
            bad += [f"{path.relative_to(repo)}: {n}" for n in names if n in MOVED]
    assert not bad, "old import paths: " + ", ".join(bad)

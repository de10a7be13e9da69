"""The import graph, read from the source with ``ast``: layers, no cycle, the diagram of docs/architecture.md.

Every ``import`` and ``from ... import`` statement counts, at module level or inside a
function, and so does ``importlib.import_module("a.literal.name")``. An edge goes from a
module to the project module it names (``from .results import job_paths`` names
``benchmarks.results``; ``from . import registry`` names ``benchmarks.registry``;
``from dvbase.data import make_windows`` names the package ``dvbase.data``). Importing
a module also runs its packages' ``__init__``; those implicit edges are left out.

To redraw the page's diagrams after an import changed: ``python tests/test_architecture.py``.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "architecture.md"
PACKAGES = ("dvbase", "davincinet", "benchmarks")
MAY_IMPORT = {"dvbase": set(), "davincinet": {"dvbase"}, "benchmarks": {"dvbase", "davincinet"}}
"""The layers: what each package may import besides itself."""


def project_modules() -> dict[str, Path]:
    """Dotted name -> source file of every module of the three packages (a package: its ``__init__.py``)."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = project_modules()


def _resolve(dotted: str) -> str | None:
    """The project module an import of ``dotted`` runs last: its longest prefix that is one."""
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        name = ".".join(parts[:k])
        if name in MODULES:
            return name
    return None


def imports_of(module: str) -> set[str]:
    """The project modules ``module`` imports, anywhere in its source."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    named = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            named += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package.split(".")[:len(package.split(".")) - node.level + 1])
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module
            # "from a import b" imports the module a.b when there is one, else a name of a
            named += [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "import_module" and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            named.append(node.args[0].value)
    return {m for m in map(_resolve, named) if m is not None and m != module}


GRAPH = {m: imports_of(m) for m in MODULES}


def package_of(module: str) -> str:
    """The package a module belongs to: itself for a package's ``__init__``, else its parent."""
    return module if MODULES[module].name == "__init__.py" else module.rpartition(".")[0]


def _is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def private_imports(module: str, source: str | None = None) -> list[str]:
    """What ``module`` imports that is private to another package: ``_name`` of a module, or a ``_module``.

    A name with one leading underscore, or a module whose own name has one, belongs to
    the package that holds it; a module of that package (or of a package inside it) may
    import it, no other may. ``source``: check this text as if it were the module's.
    """
    path = MODULES[module]
    tree = ast.parse(path.read_text() if source is None else source, filename=str(path))
    mine = package_of(module)

    def foreign(owner: str) -> bool:
        return owner != mine and not mine.startswith(owner + ".")

    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                parts = mine.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1])
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module
            for a in node.names:
                sub = f"{base}.{a.name}"
                if sub in MODULES:  # from package import _module
                    owner, private = base, _is_private(a.name)
                elif base in MODULES:  # from module import _name; or any name of a _module
                    owner = package_of(base)
                    private = _is_private(a.name) or _is_private(base.rpartition(".")[2])
                else:
                    continue
                if private and foreign(owner):
                    bad.append(f"{module} imports {a.name} from {base}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name in MODULES and _is_private(a.name.rpartition(".")[2]) and foreign(a.name.rpartition(".")[0]):
                    bad.append(f"{module} imports {a.name}")
    return bad


def _cycle_through(start: str, graph: dict) -> list[str] | None:
    """A path start -> ... -> start in ``graph``, or None."""
    stack, seen = [(start, [start])], set()
    while stack:
        node, path = stack.pop()
        for nxt in sorted(graph.get(node, ())):
            if nxt == start:
                return path + [start]
            if nxt not in seen:
                seen.add(nxt)
                stack.append((nxt, path + [nxt]))
    return None


def _layer(module: str) -> str:
    return module.split(".")[0]


# ------------------------------------------------------------------ diagrams
GROUPS = ("dvbase.data", "dvbase.kalman", "dvbase.markov", "davincinet.vision", "benchmarks.methods")


def group(module: str) -> str:
    """The diagram node of a module: its subpackage of :data:`GROUPS`, else its top package."""
    for g in GROUPS:
        if module == g or module.startswith(g + "."):
            return g
    return _layer(module)


def _node(name: str) -> str:
    return re.sub(r"\W", "_", name)


def package_diagram() -> str:
    """Mermaid graph of the subpackages (:data:`GROUPS`, the rest of each package as one node)."""
    edges = sorted({(group(a), group(b)) for a, bs in GRAPH.items() for b in bs if group(a) != group(b)})
    lines = ["flowchart TD"]
    for pkg in PACKAGES:
        lines.append(f"  subgraph {pkg}_layer [{pkg}]")
        for g in sorted({group(m) for m in MODULES if _layer(m) == pkg}):
            label = f"{pkg} (top-level modules)" if g == pkg else g
            lines.append(f'    {_node(g)}["{label}"]')
        lines.append("  end")
    lines += [f"  {_node(a)} --> {_node(b)}" for a, b in edges]
    return "\n".join(lines)


def benchmarks_diagram() -> str:
    """Mermaid graph of the modules of ``benchmarks`` (``benchmarks.methods`` as one node)."""
    def node(m):
        return "benchmarks.methods" if group(m) == "benchmarks.methods" else m

    nodes = sorted({node(m) for m in MODULES if _layer(m) == "benchmarks" and m != "benchmarks"})
    edges = sorted({(node(a), node(b)) for a, bs in GRAPH.items() for b in bs
                    if node(a) in nodes and node(b) in nodes and node(a) != node(b)})
    lines = ["flowchart LR"]
    lines += [f'  {_node(n)}["{n.removeprefix("benchmarks.")}"]' for n in nodes]
    lines += [f"  {_node(a)} --> {_node(b)}" for a, b in edges]
    return "\n".join(lines)


DIAGRAMS = {"packages": package_diagram, "benchmarks": benchmarks_diagram}
BLOCK = re.compile(r"(^<!-- diagram: (\w+) \(generated by tests/test_architecture\.py\) -->\n```mermaid\n)"
                   r"(.*?)(^```$)", re.S | re.M)


def page_diagrams(text: str) -> dict[str, str]:
    """The generated diagrams the page holds, by name."""
    return {m.group(2): m.group(3).rstrip("\n") for m in BLOCK.finditer(text)}


def redraw(text: str) -> str:
    """The page with every generated diagram drawn from the code as it is now."""
    return BLOCK.sub(lambda m: m.group(1) + DIAGRAMS[m.group(2)]() + "\n" + m.group(4), text)


# ------------------------------------------------------------------ tests
def test_the_graph_sees_imports_at_every_level():
    assert "benchmarks.results" in GRAPH["benchmarks.run.suite"]  # from .results import ... (module level)
    assert "benchmarks.registry" in GRAPH["benchmarks.cli"]  # from . import registry
    assert "benchmarks.run.suite" in GRAPH["benchmarks._commands"]  # inside cmd_run
    assert "dvbase.data.synthetic" in GRAPH["benchmarks.perf.online"]  # inside _fit_small
    assert "dvbase.data" in GRAPH["benchmarks.run.suite"]  # a package's names
    assert _cycle_through("a", {"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle_through("a", {"a": {"b"}, "b": {"c"}, "c": {"b"}}) is None


@pytest.mark.parametrize("module", sorted(m for m in MODULES if _layer(m) == "benchmarks"))
def test_no_module_of_benchmarks_imports_a_module_that_imports_it_back(module):
    cycle = _cycle_through(module, GRAPH)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


@pytest.mark.parametrize("pkg", PACKAGES)
def test_each_layer_imports_only_the_layers_below_it(pkg):
    bad = sorted((a, b) for a, bs in GRAPH.items() if _layer(a) == pkg for b in bs
                 if _layer(b) != pkg and _layer(b) not in MAY_IMPORT[pkg])
    assert not bad, f"{pkg} may import only {sorted(MAY_IMPORT[pkg]) or 'itself'}: " + ", ".join(
        f"{a} imports {b}" for a, b in bad)


def test_no_module_imports_a_private_name_of_another_package():
    bad = [b for m in sorted(MODULES) for b in private_imports(m)]
    assert not bad, "private to another package: " + "; ".join(bad)


def test_the_private_import_check_sees_names_and_modules():
    assert private_imports("benchmarks.run.suite", "from ._pooled import pooled_key\nfrom . import _provenance\n") == []
    assert private_imports("benchmarks.studies.users", "from ..run._pooled import pooled_key\n") == [
        "benchmarks.studies.users imports pooled_key from benchmarks.run._pooled"]
    assert private_imports("benchmarks.studies.users", "from ..run import _provenance\n") == [
        "benchmarks.studies.users imports _provenance from benchmarks.run"]
    assert private_imports("benchmarks.studies.users", "from ..run.suite import _manifest, plan_run\n") == [
        "benchmarks.studies.users imports _manifest from benchmarks.run.suite"]
    assert private_imports("benchmarks.run.multitask", "from .suite import _manifest\n") == []  # its own package


def test_importing_the_run_stage_imports_no_plotting():
    import subprocess

    code = "import sys, benchmarks.run; print(sorted(m for m in sys.modules if m.split('.')[0] == 'matplotlib'))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert r.stdout.strip() == "[]", f"import benchmarks.run imports matplotlib: {r.stdout.strip()[:200]}"


def test_the_page_draws_the_import_graph_of_the_code():
    text = PAGE.read_text()
    assert set(page_diagrams(text)) == set(DIAGRAMS), "docs/architecture.md lost a generated diagram"
    assert redraw(text) == text, ("docs/architecture.md draws another import graph than the code's; "
                                  "redraw it with `python tests/test_architecture.py`")


if __name__ == "__main__":  # redraw the page's diagrams
    new = redraw(PAGE.read_text())
    PAGE.write_text(new)
    print(f"redrew {', '.join(page_diagrams(new))} in {PAGE.relative_to(REPO)}", file=sys.stderr)

"""The pages in docs/ run as shown, so they cannot rot silently.

Each page of :data:`RUN_PAGES` is executed top to bottom in a fresh folder:

- a ```` ```console ```` block holds commands (``$ ...``, a trailing ``\\`` continues
  a line) each followed by its output. ``dvbench`` commands run in-process through
  :func:`benchmarks.cli.main`, anything else in a shell; each must exit with 0, and
  its standard output must match the lines shown: a line ``...`` stands for any
  number of lines, run times (``(12.3 s``) and the git commit are masked, and a
  number may differ by one unit in its last shown digit (another BLAS, another CPU).
- a ```` ```python ```` block is executed (one namespace per page); when a
  ```` ```text ```` block follows it, that is its printed output, compared the same way.
- an HTML comment on the line before a block steers it: ``<!-- docs-test: write
  NAME -->`` writes the block to the file NAME, ``<!-- docs-test: jigsaws -->`` runs it
  only in the JIGSAWS test (a real copy is linked as ``JIGSAWS/Suturing``), and
  ``<!-- docs-test: skip (why) -->`` leaves it out, saying why in the page's source.

Each Python block of the walkthrough must also stand alone, so a reader can paste any one
of them: it compiles, and every name it uses it imports, defines or assigns itself, before
the statement that uses it (or it is a builtin); what a block takes from an earlier one
it reads from a file (see :func:`undefined_names`).

The other pages (method notes written as fragments) are checked more lightly: their
Python blocks must compile and their imports resolve. Every relative link and image
in docs/ and the README must point to a file that exists.

To refresh a page's outputs after a change, ``python tests/test_docs.py docs/PAGE.md``
runs it and prints what each block printed.
"""

from __future__ import annotations

import ast
import builtins
import contextlib
import io
import os
import re
import shlex
import subprocess
import symtable
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
RUN_PAGES = ("walkthrough.md", "data.md", "extending.md", "methods.md", "reproduce.md")
"""Pages executed block by block (the ones written as runnable examples)."""


@dataclass
class Block:
    """One fenced code block of a page."""

    lang: str
    text: str
    line: int
    directive: str = ""
    output: "Block | None" = None
    commands: list = field(default_factory=list)


DIRECTIVE = re.compile(r"<!--\s*docs-test:\s*(.*?)\s*-->")


def parse_page(path: Path) -> list[Block]:
    """The page's fenced blocks in order, a ``text`` block right after a python block attached to it."""
    lines = path.read_text().splitlines()
    blocks, i, directive, prose_since_block = [], 0, "", True
    while i < len(lines):
        line = lines[i]
        m = DIRECTIVE.fullmatch(line.strip())
        if m:
            directive = m.group(1)
        elif line.startswith("```"):
            lang = line[3:].strip().split(" ")[0]
            start = i + 1
            i += 1
            while i < len(lines) and not lines[i].startswith("```"):
                i += 1
            block = Block(lang, "\n".join(lines[start:i]), start + 1, directive)
            prev = blocks[-1] if blocks else None
            if lang == "text" and not directive and not prose_since_block and prev is not None \
                    and prev.lang == "python" and prev.output is None:
                prev.output = block
            else:
                blocks.append(block)
            directive, prose_since_block = "", False
        elif line.strip():
            directive, prose_since_block = "", True
        i += 1
    for b in blocks:
        if b.lang == "console":
            b.commands = console_commands(b.text)
    return blocks


def console_commands(text: str) -> list[tuple[str, list[str]]]:
    """``(command, output lines)`` of a console block."""
    out = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        if not lines[i].startswith("$ "):
            raise ValueError(f"console block line {lines[i]!r} is not a '$ ' command")
        cmd = lines[i][2:]
        while cmd.endswith("\\"):
            i += 1
            cmd = cmd[:-1] + " " + lines[i].strip()
        i += 1
        output = []
        while i < len(lines) and not lines[i].startswith("$ "):
            output.append(lines[i])
            i += 1
        out.append((cmd, output))
    return out


# ------------------------------------------------------------------ output matching
_MASKS = [
    (re.compile(r"\((\d+(\.\d+)?) s\b"), "(<seconds> s"),  # run times
    (re.compile(r"git commit `[0-9a-f]+`( \(with uncommitted changes\))?"), "git commit <commit>"),
    (re.compile(r"executor local \(jobs=\d+\)"), "executor local (jobs=<cores>)"),  # --jobs defaults to the cores
]
_NUMBER = re.compile(r"(-?\d+(?:\.\d+)?)")


def _normalise(line: str) -> str:
    line = line.rstrip()
    for pattern, repl in _MASKS:
        line = pattern.sub(repl, line)
    return line


def same_line(expected: str, actual: str) -> bool:
    """Equal after masking, numbers allowed one unit of their last shown digit apart."""
    e, a = _NUMBER.split(_normalise(expected)), _NUMBER.split(_normalise(actual))
    if len(e) != len(a):
        return False
    for k, (x, y) in enumerate(zip(e, a)):
        if k % 2 == 0:
            if x != y:
                return False
            continue
        if x == y:
            continue
        decimals = len(x.split(".")[1]) if "." in x else 0
        if decimals == 0 or ("." in y and len(y.split(".")[1]) != decimals):
            return False
        if abs(float(x) - float(y)) > 1.01 * 10.0 ** -decimals:
            return False
    return True


def matches(expected: list[str], actual: list[str]) -> bool:
    """Whether ``actual`` lines fit ``expected``, where a line ``...`` matches any run of lines."""
    expected = [x for x in expected]
    actual = [x for x in actual]
    while expected and not expected[-1].strip():
        expected.pop()
    while actual and not actual[-1].strip():
        actual.pop()
    memo = {}

    def go(i, j):
        if (i, j) in memo:
            return memo[(i, j)]
        if i == len(expected):
            r = j == len(actual)
        elif expected[i].strip() == "...":
            r = any(go(i + 1, k) for k in range(j, len(actual) + 1))
        else:
            r = j < len(actual) and same_line(expected[i], actual[j]) and go(i + 1, j + 1)
        memo[(i, j)] = r
        return r

    return go(0, 0)


def first_difference(expected: list[str], actual: list[str]) -> str:
    """A readable pointer to where the output stops matching (for the failure message)."""
    j = 0
    for e in expected:
        if e.strip() == "...":
            return "(after a '...' line)\n--- actual output ---\n" + "\n".join(actual)
        if j >= len(actual) or not same_line(e, actual[j]):
            got = actual[j] if j < len(actual) else "<end of output>"
            return f"expected: {e!r}\n  actual: {got!r}\n--- actual output ---\n" + "\n".join(actual)
        j += 1
    return "--- actual output ---\n" + "\n".join(actual)


# ------------------------------------------------------------------ running
def run_command(cmd: str, cwd: Path) -> tuple[int, str]:
    """Run one shown command in ``cwd``: its exit code and standard output."""
    argv = shlex.split(cmd)
    if argv[0] == "dvbench":
        from benchmarks.cli import main

        buf = io.StringIO()
        old = os.getcwd()
        os.chdir(cwd)
        try:
            with contextlib.redirect_stdout(buf):
                rc = main(argv[1:])
        finally:
            os.chdir(old)
        return rc, buf.getvalue()
    proc = subprocess.run(cmd, shell=True, cwd=cwd, capture_output=True, text=True, timeout=600)
    return proc.returncode, proc.stdout


def run_python(code: str, namespace: dict, cwd: Path) -> str:
    """Execute a block in ``namespace`` with ``cwd`` as working folder; its standard output."""
    buf = io.StringIO()
    old = os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(buf):
            exec(compile(code, "<docs>", "exec"), namespace)
    finally:
        os.chdir(old)
    return buf.getvalue()


def selected(blocks: list[Block], jigsaws: bool) -> list[Block]:
    """The blocks one test runs: files to write, and the JIGSAWS commands or the others."""
    out = []
    for b in blocks:
        if b.directive.startswith("skip"):
            continue
        if b.directive.startswith("write"):
            out.append(b)
        elif b.lang in ("console", "python") and (b.directive == "jigsaws") == jigsaws:
            out.append(b)
    return out


def run_page(page: str, cwd: Path, jigsaws: bool = False, check: bool = True, echo=None) -> int:
    """Run a page's blocks in order in ``cwd``; returns how many blocks ran.

    With ``check`` a failing command or a mismatching output raises AssertionError;
    ``echo(block, command, output)`` is called with every real output.
    """
    from benchmarks import registry

    registry.names()  # the project's methods are registered before the page runs
    before = dict(registry._REGISTRY)
    try:
        return _run_blocks(page, cwd, jigsaws, check, echo)
    finally:
        # a page may register methods (extending.md does); later pages must not see them
        registry._REGISTRY.clear()
        registry._REGISTRY.update(before)


def _run_blocks(page, cwd, jigsaws, check, echo) -> int:
    path = DOCS / page
    namespace = {"__name__": "__docs__"}
    ran = 0
    for b in selected(parse_page(path), jigsaws):
        where = f"{page}:{b.line}"
        if b.directive.startswith("write"):
            name = b.directive.split(None, 1)[1]
            (cwd / name).parent.mkdir(parents=True, exist_ok=True)
            (cwd / name).write_text(b.text + "\n")
        elif b.lang == "console":
            for cmd, expected in b.commands:
                rc, out = run_command(cmd, cwd)
                if echo:
                    echo(b, cmd, out)
                if check:
                    assert rc == 0, f"{where}: `{cmd}` exited with {rc}\n{out}"
                    assert matches(expected, out.splitlines()), \
                        f"{where}: output of `{cmd}` differs from the page\n" + first_difference(expected, out.splitlines())
        elif b.lang == "python":
            out = run_python(b.text, namespace, cwd)
            if echo:
                echo(b, "python", out)
            if check and b.output is not None:
                expected = b.output.text.splitlines()
                assert matches(expected, out.splitlines()), \
                    f"{where}: the printed output differs from the page\n" + first_difference(expected, out.splitlines())
        ran += 1
    return ran


# ------------------------------------------------------------------ blocks that stand alone
_NEW_SCOPE = (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda, ast.ListComp, ast.SetComp,
              ast.DictComp, ast.GeneratorExp)


def _top_level_nodes(stmt: ast.AST):
    """The nodes of a top-level statement that run in the module's scope (not in a body of a
    def, class, lambda or comprehension; a def's or class's own name is still yielded)."""
    todo = [stmt]
    while todo:
        node = todo.pop()
        yield node
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            todo += node.decorator_list + getattr(node, "bases", []) + [k.value for k in getattr(node, "keywords", [])]
            if not isinstance(node, ast.ClassDef):
                todo += node.args.defaults + [d for d in node.args.kw_defaults if d is not None]
        elif not isinstance(node, _NEW_SCOPE):
            todo += list(ast.iter_child_nodes(node))


def _binds(stmt: ast.AST) -> set[str]:
    """Names a top-level statement binds in the module's scope."""
    out = set()
    for node in _top_level_nodes(stmt):
        if isinstance(node, ast.Name) and isinstance(node.ctx, (ast.Store, ast.Del)):
            out.add(node.id)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.add(node.name)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            out |= {a.asname or a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ExceptHandler) and node.name:
            out.add(node.name)
    return out


def undefined_names(code: str, filename: str = "<block>") -> set[str]:
    """Names a block uses without binding them itself: what it would need from another block.

    Every scope (module, functions, classes, comprehensions) is read with :mod:`symtable`:
    a global name it loads must be assigned, defined or imported somewhere in the block,
    or be a builtin. At the top level the order counts too: a name a statement loads is
    bound by that statement or an earlier one (a function body may use a name assigned
    after the ``def``: it runs later).

    Parameters
    ----------
    code : str
        The block's source; a ``SyntaxError`` propagates.
    filename : str
        For the error messages.

    Returns
    -------
    set of str
    """
    known = set(dir(builtins))
    top = symtable.symtable(code, filename, "exec")
    bound = {s.get_name() for s in top.get_symbols() if s.is_assigned() or s.is_imported()}
    missing, tables = set(), [top]
    while tables:
        t = tables.pop()
        for s in t.get_symbols():
            if s.is_declared_global() and s.is_assigned():
                bound.add(s.get_name())
        tables += t.get_children()
    tables = [top]
    while tables:
        t = tables.pop()
        missing |= {s.get_name() for s in t.get_symbols()
                    if s.is_referenced() and s.is_global() and s.get_name() not in bound | known}
        tables += t.get_children()
    seen = set(known)
    for stmt in ast.parse(code, filename).body:
        here = _binds(stmt)
        loads = {n.id for n in _top_level_nodes(stmt) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
        missing |= loads - seen - here
        seen |= here
    return missing


def _link_jigsaws(cwd: Path, root: Path) -> None:
    (cwd / "JIGSAWS").mkdir(exist_ok=True)
    os.symlink(root, cwd / "JIGSAWS" / "Suturing")


# ------------------------------------------------------------------ tests
def test_matching_rules():
    assert matches(["a 1.23 b", "...", "z"], ["a 1.24 b", "x", "y", "z"])
    assert not matches(["a 1.23 b"], ["a 1.25 b"])
    assert not matches(["count 11026"], ["count 11027"])
    assert matches(["results in r/ (11.9 s): done"], ["results in r/ (250.0 s): done"])
    assert matches(["- git commit `21ecdc8cdb` (with uncommitted changes)"], ["- git commit `0b7bd77aa1`"])
    assert not matches(["a", "b"], ["a"])
    assert matches(["a", "..."], ["a"])


def test_every_run_page_has_something_to_run():
    for page in RUN_PAGES:
        blocks = parse_page(DOCS / page)
        assert any(b.lang in ("console", "python") and not b.directive.startswith("skip") for b in blocks), \
            f"{page} has no runnable block"
        for b in blocks:
            if b.directive.startswith("skip"):
                assert re.fullmatch(r"skip \(.+\)", b.directive), f"{page}:{b.line}: say why a block is skipped"


@pytest.mark.parametrize("page", [p for p in RUN_PAGES if p != "walkthrough.md"])
def test_page_runs_as_shown(page, tmp_path):
    run_page(page, tmp_path)


def test_walkthrough_on_synthetic_data(tmp_path):
    ran = run_page("walkthrough.md", tmp_path)
    assert ran >= 6
    assert (tmp_path / "runs" / "first" / "metrics.csv").is_file()
    assert (tmp_path / "runs" / "mle" / "metrics.csv").is_file()


def test_standalone_rules():
    assert undefined_names("import csv\nrows = list(csv.DictReader(open('a.csv')))\nprint(len(rows))") == set()
    assert undefined_names("rows = list(csv.DictReader(open('a.csv')))") == {"csv"}
    assert undefined_names("def f(x):\n    return csv.reader(x) + [y for y in x if y > limit]") == {"csv", "limit"}
    assert undefined_names("def f():\n    return limit\nlimit = 3\nprint(f())") == set()
    assert undefined_names("print(later)\nlater = 1") == {"later"}
    assert undefined_names("for i in range(3):\n    total = i\nprint(total, [j * i for j in range(i)])") == set()
    assert undefined_names("class A:\n    x = 1\n    y = x + z") == {"z"}
    assert undefined_names("import os.path\nprint(os.sep)\ntry:\n    pass\nexcept OSError as e:\n    print(e)") == set()


def test_walkthrough_python_blocks_stand_alone():
    """Any one python block of the walkthrough can be pasted alone (after the commands before it)."""
    blocks = [b for b in parse_page(DOCS / "walkthrough.md") if b.lang == "python"]
    assert blocks
    for b in blocks:
        where = f"walkthrough.md:{b.line}"
        compile(b.text, where, "exec")
        missing = undefined_names(b.text, where)
        assert not missing, (f"{where}: the block uses {sorted(missing)} without importing or defining them; "
                             "each block carries its own imports and reads what an earlier block made from its file")


@pytest.mark.jigsaws
@pytest.mark.slow
@pytest.mark.parametrize("page", ["walkthrough.md", "data.md", "reproduce.md"])
def test_jigsaws_blocks_run_as_shown(page, jigsaws_path, tmp_path):
    _link_jigsaws(tmp_path, jigsaws_path)
    run_page(page, tmp_path, jigsaws=True)


def _fragment_pages():
    return sorted(p.name for p in DOCS.glob("*.md") if p.name not in RUN_PAGES)


@pytest.mark.parametrize("page", _fragment_pages())
def test_fragment_examples_compile_and_import(page):
    for b in parse_page(DOCS / page):
        if b.lang != "python":
            continue
        tree = ast.parse(b.text, filename=f"{page}:{b.line}")
        for node in tree.body:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                exec(compile(ast.Module([node], []), f"{page}:{b.line}", "exec"), {})


LINK = re.compile(r"\]\(([^)#\s]+)(#[^)]*)?\)")


@pytest.mark.parametrize("page", sorted(p.name for p in DOCS.glob("*.md")) + ["../README.md"])
def test_links_and_images_exist(page):
    path = (DOCS / page).resolve()
    prose = re.sub(r"^```.*?^```", "", path.read_text(), flags=re.S | re.M)  # links in output are not links
    for target, _ in LINK.findall(prose):
        if re.match(r"[a-z]+://", target) or target.startswith("mailto:"):
            continue
        assert (path.parent / target).exists(), f"{path.name} links to {target}, which does not exist"


ABSOLUTE = re.compile(r"(?<![\w.~-])/(?:work|tmp|home|root|Users|mnt|opt|var|srv)/[\w./-]*")


@pytest.mark.parametrize("page", sorted(p.name for p in DOCS.glob("*.md")) + ["../README.md"])
def test_commands_and_run_folders_are_written_as_a_user_types_them(page):
    # a path of the machine a measurement was made on means nothing on the reader's
    found = ABSOLUTE.findall((DOCS / page).resolve().read_text())
    assert not found, f"{page}: absolute paths {sorted(set(found))}; write them relative (JIGSAWS/Suturing, runs/...)"


if __name__ == "__main__":  # print what each block of a page prints now
    import tempfile

    page = Path(sys.argv[1]).name
    jig = "--jigsaws" in sys.argv
    with tempfile.TemporaryDirectory() as d:
        if jig:
            _link_jigsaws(Path(d), Path(os.environ.get("DVBENCH_JIGSAWS", REPO.parent / "shared/data/JIGSAWS/Suturing")))

        def echo(block, cmd, out):
            print(f"===== {page}:{block.line}: {cmd}\n{out}", flush=True)

        run_page(page, Path(d), jigsaws=jig, check="--check" in sys.argv, echo=echo)

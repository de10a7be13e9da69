"""The examples run as shipped: examples/first_benchmark.ipynb is executed cell by cell.

The notebook is run with nbclient in a fresh folder, on an IPython kernel of this
interpreter (``sys.executable``, the environment the tests run in: a kernel spec is
written for it, so no registered ``python3`` kernel is needed and none pointing at
another Python is picked up). ``MPLBACKEND=Agg`` keeps matplotlib off any display;
the notebook's ``%matplotlib inline`` still hands each figure back as a PNG output.
"""

from __future__ import annotations

import base64
import re
import sys
import time
from pathlib import Path

import nbclient  # nbclient, nbformat and ipykernel come with the `test` extra: a missing one fails, not skips
import nbformat
import pytest

REPO = Path(__file__).resolve().parents[1]
NOTEBOOK = REPO / "examples" / "first_benchmark.ipynb"
WALKTHROUGH = REPO / "docs" / "walkthrough.md"
METHODS = ("hold", "kf-singer", "gru")
CELL_TIMEOUT_S = 240  # the benchmark cell takes about 30 s on one core
PNG = b"\x89PNG\r\n\x1a\n"


def _kernel_manager(tmp_path: Path):
    """A kernel manager whose ``python3`` kernel is this interpreter's ipykernel."""
    from ipykernel.kernelspec import write_kernel_spec
    from jupyter_client import KernelManager
    from jupyter_client.kernelspec import KernelSpecManager

    kernels = tmp_path / "kernels"
    write_kernel_spec(kernels / "python3")  # argv: [sys.executable, -m, ipykernel_launcher, -f, ...]
    ksm = KernelSpecManager(kernel_dirs=[str(kernels)], ensure_native_kernel=False)
    assert ksm.get_kernel_spec("python3").argv[0] == sys.executable
    return KernelManager(kernel_name="python3", kernel_spec_manager=ksm)


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    """The notebook after running every cell in an empty folder, and the wall time."""
    tmp = tmp_path_factory.mktemp("notebook")
    work = tmp / "work"
    work.mkdir()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MPLBACKEND", "Agg")
        mp.setenv("JUPYTER_RUNTIME_DIR", str(tmp / "runtime"))
        mp.setenv("IPYTHONDIR", str(tmp / "ipython"))
        nb = nbformat.read(NOTEBOOK, as_version=4)
        client = nbclient.NotebookClient(nb, km=_kernel_manager(tmp), timeout=CELL_TIMEOUT_S,
                                         resources={"metadata": {"path": str(work)}})
        t0 = time.perf_counter()
        client.execute()  # raises CellExecutionError, with the cell and its traceback, if a cell fails
        wall = time.perf_counter() - t0
    return nb, work, wall


def _code_cells(nb):
    return [c for c in nb.cells if c.cell_type == "code"]


def _stdout(cell) -> str:
    return "".join(o.get("text", "") for o in cell.outputs if o.output_type == "stream" and o.name == "stdout")


def _printed(nb, marker: str) -> str:
    """The standard output of the one code cell whose output contains ``marker``."""
    hits = [_stdout(c) for c in _code_cells(nb) if marker in _stdout(c)]
    assert len(hits) == 1, f"expected one cell printing {marker!r}, found {len(hits)}"
    return hits[0]


def _rows(text: str, names) -> dict[str, list[float]]:
    """``name -> numbers`` of the printed table rows that start with a name."""
    out = {}
    for line in text.splitlines():
        parts = line.split()
        if parts and parts[0] in names:
            out.setdefault(parts[0], []).append([float(p) for p in parts[1:] if re.fullmatch(r"-?\d+(\.\d+)?", p)])
    return out


# ------------------------------------------------------------------ the stored notebook
def test_notebook_is_stored_clean():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    assert nb.metadata.kernelspec.name == "python3"
    assert nb.metadata.kernelspec.language == "python"
    for c in _code_cells(nb):
        assert c.outputs == [] and c.execution_count is None, "store the notebook with its outputs cleared"


def test_notebook_links_exist():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    text = "\n".join(c.source for c in nb.cells if c.cell_type == "markdown")
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    assert links, "the notebook points to no docs"
    for target in links:
        if not re.match(r"[a-z]+://", target):
            assert (NOTEBOOK.parent / target).exists(), f"the notebook links to {target}, which does not exist"


def test_notebook_ends_with_the_jigsaws_pointer():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    last = nb.cells[-1]
    assert last.cell_type == "markdown"
    for needle in ("dvbench run --dataset jigsaws:", "--preset paper", "docs/data.md", "docs/walkthrough.md"):
        assert needle in last.source, f"the last cell does not mention {needle!r}"


def test_notebook_uses_the_library_not_the_cli():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    code = "\n".join(c.source for c in _code_cells(nb))
    assert "benchmarks" not in code and "subprocess" not in code and "!dvbench" not in code
    for name in ("make_synthetic", "leave_one_user_out", "trajectory_scores", "state_scores"):
        assert name in code


# ------------------------------------------------------------------ the notebook, run
def test_notebook_runs(executed):
    nb, work, wall = executed
    for c in _code_cells(nb):
        assert not [o for o in c.outputs if o.output_type == "error"]
        assert not [o for o in c.outputs if o.output_type == "stream" and o.name == "stderr"
                    and "Traceback" in o.text]
    assert wall < 180, f"the notebook took {wall:.0f} s; keep it well under a minute on one core"
    assert not any(work.iterdir()), "the notebook should write nothing"


def test_mae_table_has_the_three_methods(executed):
    nb, _, _ = executed
    rows = _rows(_printed(nb, "MAE (mm)"), METHODS)
    assert set(rows) == set(METHODS)
    mae = {m: v[0][:4] for m, v in rows.items()}  # 0.1, 0.5, 1 and 2 s
    ratio = {m: v[0][4] for m, v in rows.items()}
    for m, v in mae.items():
        assert len(v) == 4 and all(0 < x < 50 for x in v), (m, v)
        assert v == sorted(v), f"{m}: the error should grow with the horizon, got {v}"
    assert ratio["hold"] == 1.0
    # the filter's velocity estimate helps most one step ahead, and it beats hold at 1 s
    assert mae["kf-singer"][0] < mae["hold"][0] and ratio["kf-singer"] < 1.0


def test_classical_rows_match_the_walkthrough(executed):
    """The notebook says its hold and kf-singer rows are the walkthrough's `dvbench run` numbers."""
    nb, _, _ = executed
    rows = _rows(_printed(nb, "MAE (mm)"), METHODS)
    page = WALKTHROUGH.read_text()
    m = re.search(r"^step\s+s\s+hold\s+kf-singer.*\n((?:\s+\d+\s+[\d.]+\s+[\d.]+\s+[\d.]+\s*\n)+)", page, re.M)
    assert m, "walkthrough.md section 4: the per-horizon table of hold and kf-singer is gone"
    page_rows = {int(p[0]): (float(p[2]), float(p[3])) for p in (line.split() for line in m.group(1).splitlines())}
    for k, step in enumerate((1, 5, 10, 20)):
        assert abs(rows["hold"][0][k] - page_rows[step][0]) <= 0.011, step
        assert abs(rows["kf-singer"][0][k] - page_rows[step][1]) <= 0.011, step


def test_state_table(executed):
    nb, _, _ = executed
    rows = _rows(_printed(nb, "state forecast"), ("gru", "hsmm"))
    assert set(rows) == {"gru", "hsmm"}
    for name, lines in rows.items():
        assert len(lines) == 3, name  # 0.5, 1 and 2 s
        for _, acc, f1, brier in lines:
            assert 0 < acc <= 100 and 0 < f1 <= 100 and 0 <= brier <= 2, (name, acc, f1, brier)


def test_last_code_cells_draw_the_figures(executed):
    """The forecast figure and the MAE-vs-horizon figure, each one PNG."""
    nb, _, _ = executed
    for cell in _code_cells(nb)[-2:]:
        images = [o for o in cell.outputs if o.output_type == "display_data" and "image/png" in o.data]
        assert len(images) == 1, f"expected one figure from:\n{cell.source[:200]}"
        png = base64.b64decode(images[0].data["image/png"])
        assert png.startswith(PNG) and len(png) > 10_000
    assert "fill_between" in _code_cells(nb)[-2].source  # the covariance band of the forecast
    assert "MAE against horizon" in _code_cells(nb)[-1].source

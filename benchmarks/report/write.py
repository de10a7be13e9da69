"""``dvbench report DIR``: the paper-shaped tables, the figures and ``summary.md`` of a run (:func:`write_report`).

Reads ``metrics.csv``, ``manifest.json`` and ``samples/`` of a results folder and
writes

- ``tables/table2.{md,tex,csv}``: trajectory RMSE, MAE and MAPE per axis and d at
  1 s, one block per method (the paper's Table II). Its MAPE row is ``mape_range``,
  "MAPE (% of range)" (100 × MAE over the range of the true values, see
  :mod:`dvbase.metrics`); the paper's ``mape`` (mean ``|e / y|``), "MAPE (|e/y|,
  paper)", only beside the quoted rows (:func:`benchmarks.report.tables.table2_rows`). A run written before
  ``mape_range`` existed has its ``mape`` as "MAPE (%)", as then;
- ``tables/table2b.{md,tex,csv}``: where a method has a spread, its proper scores at
  that horizon (:func:`benchmarks.report.tables.table2b`: CRPS, interval score IS95, energy score ES and the
  arms' 3-D 95 % coverage); only in a run whose metrics hold them;
- ``tables/table3.{md,tex,csv}``: state accuracy (0.5, 1, 2 s), macro-F1 and Brier
  at 1 s per method (Table III), and current-frame recognition of the estimators;
- ``tables/per_horizon.csv``: every cell at every horizon, every metric of the run
  (with the derived means of :func:`benchmarks.report.stats.derived_rows`);
- ``figures/``: see :mod:`benchmarks.report.figures`;
- ``summary.md``: what ran, the headline tables (MAE, RMSE, probabilistic scores,
  states), the figures and a glossary of every column.

Every cell is the mean over folds with the std and a bootstrap 95 % CI over users;
the best non-oracle method of each column is bold, and ``▲`` / ``▼`` mark a cell
significantly better / worse than it: a two-sided Wilcoxon signed-rank p < 0.05,
paired over folds (:mod:`benchmarks.report.stats`), in the direction the users' paired
differences lean (:func:`benchmarks.report.stats.mark_cells`). Oracles read the true labels: never bold, never marked. A
trajectory method whose per-fold MAE is ``hold``'s at every step (its tuning chose
the hold limit, :func:`benchmarks.report.notes.hold_limited`) gets a note under Table II. Every ``.tex``
table opens with a comment giving the preamble that compiles it. In a run with
``--seeds`` a method trained once per seed is labelled ``method (k seeds)``: its cell
is the mean over seeds of the fold-averaged value ± its std over seeds, and the CI
and the test use its per-fold means over seeds; the CSV tables gain ``n_seeds`` and
``std_seeds``.

When the run's protocol is the daVinciNet paper's (JIGSAWS Suturing, 10 Hz, T_obs =
20, the 1 s step; :func:`benchmarks.report.paper.protocol_mismatch`), Tables II and III also
carry the paper's rows as printed (:func:`benchmarks.report.paper.quoted_rows`) under a rule,
marked "quoted from Qin et al. 2020, not computed here" (in the CSV tables: a
``source`` column): never bold, in no test and no CI. The summary's headline table
gives every row's ratio to the run's ``hold`` (a quoted row's: a cross-copy ratio),
fig4 marks the paper's MAE at 1 s, and ``tables/paper_comparison.md``
(:func:`benchmarks.report.comparison.paper_comparison`) sets every cell of the paper's tables beside this run's.
``quoted=False`` (``--no-quoted``) leaves all of it out.
"""

from __future__ import annotations

from pathlib import Path

from . import paper
from ..results import atomic_write_text
from .cells import load_cells
from .comparison import PAPER_COMPARISON_CAVEATS, paper_comparison
from .figures import write_figures
from .formatting import csv_columns, csv_text
from .summary import summary_markdown
from .tables import table2, table2b, table3


def write_report(out, seed: int | None = None, quoted: bool = True, figure_methods=None,
                 leakage: str | None = None) -> list[Path]:
    """Write the tables, the figures and ``summary.md`` of a results folder.

    Parameters
    ----------
    out : str or Path
        A folder written by ``dvbench run``.
    seed : int, optional
        Bootstrap seed (the run's seed by default).
    quoted : bool, default True
        Quote the paper's rows when the run's protocol is the paper's
        (:func:`benchmarks.report.paper.quoted_for`): in Tables II and III, the
        summary's headline table, fig4 and ``tables/paper_comparison.md``.
        False (``--no-quoted``) leaves them out, and removes a
        ``paper_comparison.md`` an earlier report wrote.
    figure_methods : list of str, optional
        The methods the figures that ``--figure-methods`` chooses draw
        (:func:`benchmarks.report.figures.write_figures`); None: the default selection.
    leakage : str, optional
        The text of a ``dvbench score`` folder's ``leakage.md``, from the caller that
        has just written it: its section ends the summary of a submission's run.
        None: read from the folder's ``leakage.md`` when there is one (a later
        ``dvbench report`` on the folder).

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    ReportError
        The folder holds no run.
    """
    out = Path(out)
    run = load_cells(out, seed)
    cells, manifest, methods = run
    from_paper = paper.quoted_for(manifest) if quoted else []
    tables = out / "tables"
    written = []

    def put(name, text):
        atomic_write_text(tables / name, text)
        written.append(tables / name)

    put("per_horizon.csv", csv_text(cells, csv_columns(manifest)))
    t2 = table2(run, from_paper)
    t2b = table2b(run)
    t3 = table3(run, from_paper)
    for name, t in (("table2", t2), ("table2b", t2b), ("table3", t3)):
        if t:
            for ext in ("md", "tex", "csv"):
                put(f"{name}.{ext}", t[ext])
        elif name == "table2b":  # an earlier report's, of metrics this run does not hold
            for ext in ("md", "tex", "csv"):
                (tables / f"{name}.{ext}").unlink(missing_ok=True)
    comparison = paper_comparison(run, from_paper)
    if comparison:
        put("paper_comparison.md", f"# The daVinciNet paper beside this run\n\n{comparison}\n{PAPER_COMPARISON_CAVEATS}\n")
    else:
        (tables / "paper_comparison.md").unlink(missing_ok=True)
    figures = write_figures(out, run, quoted=from_paper, figure_methods=figure_methods)
    written += figures
    summary = summary_markdown(manifest, t2, t3, figures, out, t2b=t2b, cells=cells)
    atomic_write_text(out / "summary.md", summary.rstrip("\n") + "\n" + _submission_section(out, manifest, leakage))
    written.append(out / "summary.md")
    return written


def _submission_section(out: Path, manifest: dict, leakage: str | None = None) -> str:
    """The submission's section of a ``dvbench score`` folder (leakage.md after its title), else ''.

    ``leakage`` is leakage.md's text when the caller has it; without it the text is
    read back from the folder, so that ``dvbench report`` on it keeps the section. The
    section opens with the blank line that parts it from the summary.
    """
    if "submission" not in manifest:
        return ""
    if leakage is None:
        path = out / "leakage.md"
        if not path.is_file():
            return ""
        leakage = path.read_text()
    return "\n" + leakage.split("\n\n", 1)[-1].rstrip("\n") + "\n"

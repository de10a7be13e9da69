"""The report stage: tables, figures and ``summary.md`` of a results folder.

The modules, each with one job: :mod:`~benchmarks.report.cells` reads a run (its
cells, manifest and methods); :mod:`~benchmarks.report.stats` holds the statistics
(summaries over folds, derived means, significance marks);
:mod:`~benchmarks.report.formatting` writes a cell in Markdown, LaTeX and CSV;
:mod:`~benchmarks.report.notes` the legends and notes of a table;
:mod:`~benchmarks.report.quoted` sets the paper's quoted rows (:mod:`~benchmarks.report.paper`)
in the tables; :mod:`~benchmarks.report.tables` makes Tables II, IIb and III;
:mod:`~benchmarks.report.comparison` the paper beside the run;
:mod:`~benchmarks.report.summary` and :mod:`~benchmarks.report.glossary` make
``summary.md``; :mod:`~benchmarks.report.figures` the figures;
:mod:`~benchmarks.report.write` writes them all (:func:`~benchmarks.report.write.write_report`), and
:mod:`~benchmarks.report.crosstask` the report of a run of several tasks.
"""

from .cells import ReportError, RunCells, load_cells, load_run, method_order
from .write import write_report

__all__ = ["ReportError", "RunCells", "load_cells", "load_run", "method_order", "write_report"]

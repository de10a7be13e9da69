"""benchmarks: the suite and its command line ``dvbench``.

The stages of a run, one package each:

- :mod:`benchmarks.run`: plan the jobs, run them, write the results folder
- :mod:`benchmarks.report`: the tables, figures and ``summary.md`` of a results folder
- :mod:`benchmarks.external`: windows out, forecasts of models outside the registry in, scored
- :mod:`benchmarks.studies`: the learning curve and the transfer across tasks
- :mod:`benchmarks.perf`: the speed benchmarks

Beside them: :mod:`~benchmarks.cli` (``dvbench``), :mod:`~benchmarks.config` (a run's
options), :mod:`~benchmarks.registry` and :mod:`~benchmarks.methods` (the methods),
:mod:`~benchmarks.datasets` (``--dataset`` specs), :mod:`~benchmarks.pooling` (the
training tasks of a run of several tasks), :mod:`~benchmarks.results` (the results
folder's layout and its atomic writes) and :mod:`~benchmarks.errors`.
"""

from . import _moved

_moved.install()

__all__ = ["cli", "config", "datasets", "errors", "external", "methods", "perf", "pooling", "registry", "report",
           "results", "run", "studies"]

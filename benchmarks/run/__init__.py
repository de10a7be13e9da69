"""The run stage: plan a benchmark's jobs (method x held-out user x seed), run them in
this process, in joblib workers or on a Dask cluster, cache the fitted models and write
the results folder (``metrics.csv``, ``manifest.json``, ``jobs/``). The report is a
separate step (:mod:`benchmarks.report`).

- :mod:`~benchmarks.run.suite`: the plan and the driver (:func:`plan_run`, :func:`execute`, :func:`run`)
- :mod:`~benchmarks.run.multitask`: a run of several tasks, each its own benchmark
- :mod:`~benchmarks.run.jobs`: one job: fit (or load), forecast, score
- :mod:`~benchmarks.run.executors`: where the jobs run
- :mod:`~benchmarks.run.cache`: the trained-model cache
- :mod:`~benchmarks.run.progress`: the job report on stderr
"""

from .multitask import execute_tasks, plan_tasks
from .suite import RunPlan, execute, plan_run, run

__all__ = ["RunPlan", "execute", "execute_tasks", "plan_run", "plan_tasks", "run"]

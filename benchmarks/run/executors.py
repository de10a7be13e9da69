"""Where jobs run: in this process, in joblib workers (``--jobs N``) or on a Dask cluster.

Every executor runs the same :func:`~benchmarks.run.jobs.run_job` and hands each
:class:`~benchmarks.run.jobs.JobResult` to ``on_result`` in the driver as it arrives;
the driver alone writes the run folder, so workers need no shared file system (only
the model cache, when it should be shared, must be reachable from them).
"""

from __future__ import annotations

import traceback
from typing import Callable, Iterable

from ..config import ConfigError
from .jobs import FoldData, Job, JobResult, run_job


CONNECT_TIMEOUT_S = 20.0
"""How long to wait for a Dask scheduler before giving up."""


def dask_address(executor: str) -> str:
    """``dask://HOST:PORT`` as the scheduler address ``tcp://HOST:PORT``."""
    return "tcp://" + executor[len("dask://"):]


class Executor:
    """Runs jobs one after the other in this process."""

    parallel = False

    def map(self, jobs: list[Job], data: dict[str, FoldData], cache_dir, on_result: Callable,
            on_start: Callable | None = None) -> None:
        """Run every job and hand each result to ``on_result`` as it comes.

        Parameters
        ----------
        jobs : list of Job
        data : dict of str to FoldData
            The fold data of each held-out user.
        cache_dir : Path
            The model cache.
        on_result : callable
            ``on_result(JobResult)``, called in the driver process.
        on_start : callable, optional
            ``on_start(Job)`` just before a job runs, for the progress report; only
            executors that run one job at a time call it.
        """
        for job in jobs:
            if on_start is not None:
                on_start(job)
            on_result(run_job(job, data[job.fold], cache_dir))

    def close(self) -> None:
        """Release the workers (nothing to do in-process)."""
        pass


class JoblibExecutor(Executor):
    """``n_jobs`` joblib (loky) worker processes; results in completion order."""

    parallel = True

    def __init__(self, n_jobs: int):
        self.n_jobs = int(n_jobs)

    def map(self, jobs, data, cache_dir, on_result, on_start=None) -> None:
        from joblib import Parallel, delayed

        results: Iterable[JobResult] = Parallel(n_jobs=self.n_jobs, return_as="generator_unordered")(
            delayed(run_job)(job, data[job.fold], cache_dir) for job in jobs)
        for result in results:
            on_result(result)


class DaskExecutor(Executor):
    """Jobs as tasks on a Dask distributed cluster (one task per job).

    Each fold's data is scattered to the cluster once and shared by that fold's jobs.

    Parameters
    ----------
    executor : str
        ``dask://HOST:PORT``, the scheduler's address.
    timeout_s : float, optional
        How long to wait for the scheduler.
    """

    parallel = True

    def __init__(self, executor: str, timeout_s: float | None = None):
        try:
            from distributed import Client
        except ImportError:
            raise ConfigError("--executor dask:// needs the 'distributed' package: "
                              "pip install 'dvbench[distributed]'") from None
        self.address = dask_address(executor)
        try:
            self.client = Client(self.address, timeout=f"{timeout_s or CONNECT_TIMEOUT_S}s",
                                 set_as_default=False)
        except (OSError, TimeoutError) as e:
            raise ConfigError(f"cannot reach the Dask scheduler at {self.address}: {e}") from None

    def map(self, jobs, data, cache_dir, on_result, on_start=None) -> None:
        from distributed import as_completed

        scattered = {fold: self.client.scatter(d, hash=False) for fold, d in data.items()
                     if any(j.fold == fold for j in jobs)}
        futures = {}
        for job in jobs:
            fut = self.client.submit(run_job, job, scattered[job.fold], cache_dir, pure=False,
                                     key=f"dvbench-{job.method}-{job.fold}-{job.cache_key[:12]}")
            futures[fut] = job
        for fut in as_completed(list(futures), loop=self.client.loop):
            job = futures[fut]
            try:
                result = fut.result()
            except Exception:  # the worker died or the task could not run
                result = JobResult(job.method, job.fold, error=traceback.format_exc(),
                                   info={"executor": self.address}, seed=job.seed)
            on_result(result)

    def close(self) -> None:
        """Close the client (the cluster keeps running)."""
        self.client.close()


def make_executor(executor: str = "local", jobs: int = 1) -> Executor:
    """The executor a run's ``executor`` / ``jobs`` options name.

    Parameters
    ----------
    executor : str, default "local"
        ``local`` or ``dask://HOST:PORT``.
    jobs : int, default 1
        Local processes (joblib) when more than one.

    Raises
    ------
    ConfigError
        The Dask scheduler cannot be reached.
    """
    if executor.startswith("dask://"):
        return DaskExecutor(executor)
    if jobs > 1:
        return JoblibExecutor(jobs)
    return Executor()

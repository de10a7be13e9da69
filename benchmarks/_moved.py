"""The import paths of the modules that moved into the stage packages, kept for one release.

``import benchmarks.suite`` (and every other old path below) still works: it gives a
module that forwards each name to the new module and warns once with a
``DeprecationWarning`` naming the new path. Nothing inside the project imports an old path.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings

MOVED = {
    "benchmarks.suite": "benchmarks.run.suite",
    "benchmarks.jobs": "benchmarks.run.jobs",
    "benchmarks.executors": "benchmarks.run.executors",
    "benchmarks.cache": "benchmarks.run.cache",
    "benchmarks.multitask": "benchmarks.run.multitask",
    "benchmarks.stats": "benchmarks.report.stats",
    "benchmarks.paper": "benchmarks.report.paper",
    "benchmarks.crosstask": "benchmarks.report.crosstask",
    "benchmarks.figures": "benchmarks.report.figures",
    "benchmarks.figures_calibration": "benchmarks.report.figures.calibration",
    "benchmarks.plotting": "benchmarks.report.figures.plotting",
    "benchmarks.windows_export": "benchmarks.external.windows",
    "benchmarks.submission": "benchmarks.external.submission",
    "benchmarks.tabular": "benchmarks.external.tabular",
    "benchmarks.leakage": "benchmarks.external.leakage",
    "benchmarks.scoring": "benchmarks.external.scoring",
    "benchmarks.perf_kalman": "benchmarks.perf.kalman",
    "benchmarks.perf_online": "benchmarks.perf.online",
    "benchmarks.perf_suite": "benchmarks.perf.suite",
    "benchmarks.perf_vision": "benchmarks.perf.vision",
    "benchmarks.study_users": "benchmarks.studies.users",
    "benchmarks.study_tasks": "benchmarks.studies.tasks",
}
"""Old dotted path -> the module that holds its code now."""


class _MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds the old paths of :data:`MOVED`; loads each as a forwarding module."""

    def find_spec(self, name, path=None, target=None):
        return importlib.util.spec_from_loader(name, self) if name in MOVED else None

    def create_module(self, spec):
        new = MOVED[spec.name]
        warnings.warn(f"{spec.name} is deprecated and goes in the next release: import {new}",
                      DeprecationWarning, stacklevel=2)
        target = importlib.import_module(new)
        shim = types.ModuleType(spec.name, f"Deprecated alias of :mod:`{new}`.")
        shim.__getattr__ = lambda attr: getattr(target, attr)  # PEP 562: every name of the new module
        shim.__dir__ = lambda: dir(target)
        return shim

    def exec_module(self, module):
        pass


def install() -> None:
    """Put the finder on ``sys.meta_path`` once (idempotent)."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())

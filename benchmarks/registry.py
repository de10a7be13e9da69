"""The method registry: every predictor the suite can run, by name.

Each family registers its methods in a module of :mod:`benchmarks.methods`, listed
in :data:`METHOD_MODULES`. A method has a factory (usually the predictor class), a
one-line description that ``dvbench methods`` prints, what inputs it needs, and
hyperparameters per preset. The tasks it does and whether it is an oracle are the
predictor's own (its ``tasks`` and ``oracle``), not declared again here.

A wrapper around any registered method is named by its call: ``conformal(kf-singer)``
(split-conformal regions, :class:`dvbase.conformal.ConformalPredictor`) or
``temperature(hsmm)`` (temperature-scaled state forecasts,
:class:`dvbase.temperature.TemperatureScaledPredictor`). :func:`get` makes such a
spec on demand; :func:`names` lists the registered methods only, so a run of every
method does not grow by its wrappers.
"""

from __future__ import annotations

import importlib
import re
import sys
from dataclasses import dataclass, field, replace
from typing import Callable

from .errors import ConfigError
from .pooling import check_train_tasks, label

PRESETS = ("quick", "paper")

METHOD_MODULES = (
    "benchmarks.methods.reference",
    "benchmarks.methods.kalman",
    "benchmarks.methods.markov",
    "benchmarks.methods.davincinet",
    "benchmarks.methods.learned",
)
"""Modules whose import registers methods (a family adds its module here)."""


@dataclass(frozen=True)
class MethodSpec:
    """One registered method.

    Attributes
    ----------
    name : str
        What ``--methods`` takes.
    factory : callable
        ``factory(**params)`` returns an unfitted predictor.
    description : str
        One line.
    needs : tuple of str
        Inputs the dataset must have: ``"video"``, ``"events"``.
    presets : dict of str to dict
        Hyperparameters per preset (``quick``, ``paper``); missing presets use ``{}``.
    seeded : bool or None
        Whether ``--seeds`` runs the method once per seed (see :attr:`per_seed`);
        None (the default) decides from the predictor.
    inner : str or None
        For a wrapper (``conformal(NAME)``), the wrapped method's name: the factory
        then takes the wrapped predictor as ``estimator``.
    train_tasks : str or tuple or None
        The tasks it trains on, set by its name (``gru-kf@all``; see
        :mod:`benchmarks.pooling`); None: the run's (``--train-tasks``) or its
        ``method_params``.
    default : bool, default True
        Whether a run that names no ``--methods`` runs it; False for a method added
        after the default run's time was set (named in ``--methods`` to run it).
    """

    name: str
    factory: Callable
    description: str
    needs: tuple = ()
    presets: dict = field(default_factory=dict)
    seeded: bool | None = None
    inner: str | None = None
    train_tasks: object = None
    default: bool = True

    @property
    def per_seed(self) -> bool:
        """Whether ``--seeds`` runs the method once per seed, with ``random_state`` set to each.

        The spec's ``seeded`` when it is given, else the predictor's own ``seeded``
        (:class:`~dvbase.forecast.Predictor`): True for the learned predictors
        (daVinciNet, Fusion-KVE, gru), whose fits depend on their seed. The classical
        predictors run once: their fits are deterministic (the Markov and HMM ones
        use ``random_state`` only to draw a held-out user when ``fit`` is given no
        validation user, which the suite always gives, or to start an ``n_mix > 1``
        mixture).
        """
        if self.seeded is not None:
            return bool(self.seeded)
        try:
            return bool(self._predictor_attribute("seeded", bool, False))
        except Exception:  # a broken method: its jobs fail (and are recorded) once
            return False

    @property
    def tasks(self) -> tuple:
        """What the method does (``"trajectory"``, ``"state"``, ``"estimate"``): its predictor's ``tasks``."""
        return tuple(self._predictor_attribute("tasks", tuple, ()))

    @property
    def oracle(self) -> bool:
        """Whether it reads ground-truth labels of the observed window: its predictor's ``oracle``."""
        return bool(self._predictor_attribute("oracle", bool, False))

    def _predictor_attribute(self, name: str, kind: type, default):
        # a plain class attribute of the factory; else (a property that depends on the
        # hyperparameters, e.g. daVinciNet's variant, or a factory function) the
        # attribute of a predictor made with the quick preset's hyperparameters
        value = getattr(self.factory, name, None)
        if not isinstance(value, kind):
            value = getattr(self.make("quick"), name, default)
        return value

    def params(self, preset: str) -> dict:
        """The hyperparameters of ``preset`` (a copy; ``{}`` when the method has none for it)."""
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; allowed: {', '.join(PRESETS)}")
        return dict(self.presets.get(preset, {}))

    def make(self, preset: str = "quick", **overrides):
        """An unfitted predictor with the preset's hyperparameters and the overrides.

        Parameters
        ----------
        preset : str, default "quick"
        **overrides
            Hyperparameters that replace the preset's.
        """
        params = {**self.params(preset), **overrides}
        if self.inner is not None and "estimator" not in params:
            params["estimator"] = get(self.inner).make(preset)
        return self.factory(**params)


_REGISTRY: dict[str, MethodSpec] = {}
_WRAPPED: dict[str, MethodSpec] = {}  # wrapper specs made by get(), e.g. "conformal(kf-singer)"
_ORIGIN: dict[str, str] = {}  # method name -> the module that registered it
_loaded = False


def register(spec: MethodSpec) -> MethodSpec:
    """Add a method; a name can be registered once."""
    if spec.name in _REGISTRY and _REGISTRY[spec.name] is not spec:
        raise ValueError(f"method {spec.name!r} is already registered")
    _REGISTRY[spec.name] = spec
    _ORIGIN.setdefault(spec.name, sys._getframe(1).f_globals.get("__name__", ""))
    return spec


def _load():
    global _loaded
    if not _loaded:
        for mod in METHOD_MODULES:
            importlib.import_module(mod)
        # the order of METHOD_MODULES, even when a module was imported (and registered) earlier
        rank = {m: i for i, m in enumerate(METHOD_MODULES)}
        order = sorted(_REGISTRY, key=lambda n: rank.get(_ORIGIN.get(n), len(rank)))
        for name in order:
            _REGISTRY[name] = _REGISTRY.pop(name)
        _loaded = True


def names() -> list[str]:
    """Registered method names, in registration order."""
    _load()
    return list(_REGISTRY)


WRAPPERS = {
    # cross-fitted on the training users: on JIGSAWS one validation user's scores undercover
    # a new user (docs/calibration.md)
    "conformal": ("dvbase.conformal", "ConformalPredictor", "trajectory",
                  "split-conformal 95 % regions per arm and horizon", {"calibration": "cross"}),
    "temperature": ("dvbase.temperature", "TemperatureScaledPredictor", "state",
                    "state forecasts temperature-scaled on the validation user", {}),
}
"""Wrapper name -> (module, class, task the wrapped method must do, description, its
hyperparameters in every preset; ``method_params`` of the wrapper's name override them)."""


def get(name: str) -> MethodSpec:
    """The method called ``name``, or a wrapper of one (``conformal(kf-singer)``).

    Raises
    ------
    KeyError
        An unknown method (the message lists the allowed names and wrappers), or a
        wrapper around a method without the task it wraps.
    """
    _load()
    if name in _REGISTRY:
        return _REGISTRY[name]
    if name in _WRAPPED:
        return _WRAPPED[name]
    pooled = re.fullmatch(r"\s*(.+?)@([\w.+,-]+)\s*", name)
    if pooled is not None:
        return _trained_on(name, pooled.group(1), pooled.group(2))
    m = re.fullmatch(r"\s*([a-z]+)\((.+)\)\s*", name)
    if m is None or m.group(1) not in WRAPPERS:
        raise KeyError(f"unknown method {name!r}; allowed: {', '.join(_REGISTRY)}, "
                       f"or a wrapper {', '.join(w + '(NAME)' for w in WRAPPERS)}")
    inner = get(m.group(2).strip())
    module, cls, task, what, params = WRAPPERS[m.group(1)]
    if task not in inner.tasks:
        raise KeyError(f"{name}: {inner.name!r} makes no {task} forecasts (it does {', '.join(inner.tasks)})")
    spec = MethodSpec(f"{m.group(1)}({inner.name})", getattr(importlib.import_module(module), cls),
                      f"{what}, of {inner.name}: {inner.description}", needs=inner.needs,
                      presets={p: dict(params) for p in PRESETS}, inner=inner.name,
                      train_tasks=inner.train_tasks)
    _WRAPPED[name] = _WRAPPED[spec.name] = spec
    return spec


def _trained_on(name: str, inner_name: str, tasks: str) -> MethodSpec:
    """``NAME@TASKS``: method NAME trained on the training users' trials of TASKS."""
    inner = get(inner_name.strip())
    if inner.train_tasks is not None:
        raise KeyError(f"{name}: {inner.name!r} already names its training tasks")
    try:
        value = check_train_tasks(tasks, f"the training tasks of {name!r}")
    except ConfigError as e:
        raise KeyError(str(e)) from None
    what = {"all": "every task of the dataset", "same": "its own task",
            "choose": "its own task or every task, chosen on the validation user",
            "unseen": "the other tasks only, never its own"}.get(value, label(value))
    spec = replace(inner, name=f"{inner.name}@{label(value)}", train_tasks=value,
                   description=f"{inner.description}; trained on {what}")
    _WRAPPED[name] = _WRAPPED[spec.name] = spec
    return spec


def all_specs() -> list[MethodSpec]:
    """Every registered method, in registration order."""
    _load()
    return list(_REGISTRY.values())

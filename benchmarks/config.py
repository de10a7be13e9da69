"""Run configuration: defaults < preset file < ``--config`` file < command-line options.

A preset (``benchmarks/presets/<name>.toml``) decides the dataset options (synthetic
size, image size), ``t_obs`` and the horizons; its name is also handed to every
:class:`~benchmarks.registry.MethodSpec`, whose ``presets`` dict holds the method's
hyperparameters. A ``--config FILE.toml`` holds any of the :class:`RunConfig` fields
at its top level, plus the tables ``[synthetic]`` (``make_synthetic`` arguments) and
``[method_params.NAME]`` (hyperparameter overrides of one method)::

    preset = "paper"
    dataset = "jigsaws:~/data/JIGSAWS/Suturing"
    methods = ["hold", "kf-cv"]
    horizons = "1-20"
    folds = ["B", "C"]

    [method_params.kf-cv]
    filtering = "stream"
"""

from __future__ import annotations

import math
import os
import re
from collections import Counter
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from . import registry
from .errors import ConfigError
from .pooling import check_train_tasks

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

PRESET_DIR = Path(__file__).resolve().parent / "presets"
EXECUTORS = ("local", "dask://HOST:PORT")


@dataclass
class RunConfig:
    """Everything a run depends on (written to ``manifest.json``).

    Attributes
    ----------
    dataset : str
        ``synthetic``, ``jigsaws:PATH`` or ``table:SPEC``.
    preset : str
        ``quick`` or ``paper``: dataset options, windows and the methods' hyperparameters.
    methods : list of str or None
        None runs every registered method the dataset has inputs for.
    horizons : list of int
        1-based steps at ``rate_hz`` (1..20 = 0.1..2 s at 10 Hz).
    t_obs : int
        Observed steps per window.
    rate_hz : float
        Row rate the dataset is resampled to.
    folds : list of str or None
        Held-out users to run (all by default).
    validation : bool
        Draw a validation user from the training users of each fold.
    seed : int
        Sets every predictor's ``random_state``, the validation draws and the
        report's bootstrap.
    seeds : list of int or None
        Run every learned method (:attr:`~benchmarks.registry.MethodSpec.per_seed`)
        once per seed, with ``random_state`` set to it, instead of once with
        ``seed``; ``metrics.csv`` then has a ``seed`` column and the tables the mean
        ± std over seeds. ``seed`` still draws the validation users and seeds the
        bootstrap. None (the default): one run per method.
    jobs : int
        Parallel jobs on this machine (joblib) when ``executor == "local"``; by
        default as many as the cores this process may use (:func:`default_jobs`).
        The results do not depend on it.
    executor : str
        ``local`` or ``dask://HOST:PORT`` (a Dask distributed scheduler).
    device : str
        Sets the ``device`` of predictors that have one (``cpu``, ``cuda``, ...).
    synthetic : dict
        ``make_synthetic`` arguments when ``dataset == "synthetic"``.
    method_params : dict of str to dict
        Hyperparameter overrides per method, applied over the preset's.
    out : str or None
        Results folder (``runs/DATE-PRESET`` by default).
    cache_dir : str or None
        Trained-model cache (``OUT/cache`` by default); share it between runs to
        skip fits whose data, method config and fold have not changed.
    resume : bool
        Continue the run in ``out``, skipping finished jobs.
    report : bool
        Write the tables, figures and ``summary.md`` at the end (``dvbench report``
        writes them later otherwise).
    quoted : bool
        Quote the daVinciNet paper's rows in the report when the run's protocol is
        the paper's (:func:`benchmarks.report.paper.protocol_mismatch`); ``--no-quoted``
        sets it to False.
    train_tasks : str or list of str
        Which tasks' trials every method trains on in a run of several tasks:
        ``same`` (the default), ``all``, ``choose``, ``unseen`` or task names
        (:mod:`benchmarks.pooling`); ``[method_params.NAME] train_tasks`` and a
        method named ``NAME@all`` override it for one method.
    figure_methods : list of str or None
        The run's methods drawn in the figures that show a selection
        (``--figure-methods``); None: the report's default selection. Changes the
        report only, not the results.
    """

    dataset: str = "synthetic"
    preset: str = "quick"
    methods: list | None = None
    horizons: list = field(default_factory=lambda: list(range(1, 21)))
    t_obs: int = 20
    rate_hz: float = 10.0
    folds: list | None = None
    validation: bool = True
    seed: int = 0
    seeds: list | None = None
    jobs: int = field(default_factory=lambda: default_jobs())
    executor: str = "local"
    device: str = "cpu"
    synthetic: dict = field(default_factory=dict)
    method_params: dict = field(default_factory=dict)
    out: str | None = None
    cache_dir: str | None = None
    resume: bool = False
    report: bool = True
    quoted: bool = True
    train_tasks: object = "same"
    figure_methods: list | None = None

    def to_dict(self) -> dict:
        """Every field, as written to ``manifest.json``."""
        return asdict(self)


def default_jobs() -> int:
    """The cores this process may run on (its CPU affinity where the OS tells it), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # macOS and Windows have no sched_getaffinity
        return max(1, os.cpu_count() or 1)


FIELDS = tuple(f.name for f in fields(RunConfig))
_PRESET_KEYS = ("description", "dataset", "horizons", "t_obs", "rate_hz", "validation", "synthetic")


def parse_horizons(text) -> list[int]:
    """``"1-20"``, ``"5,10,20"``, ``"1-5,10"`` or a list of ints as sorted distinct steps >= 1."""
    allowed = "allowed: steps >= 1 as '1-20', '5,10,20' or '1-5,10'"
    if isinstance(text, (list, tuple)):
        if not text or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in text):
            raise ConfigError(f"bad horizons {list(text)!r}; {allowed}")
        return sorted(set(text))
    steps = set()
    try:
        for part in str(text).split(","):
            part = part.strip()
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if a > b:
                    raise ValueError
                steps.update(range(a, b + 1))
            else:
                steps.add(int(part))
    except ValueError:
        raise ConfigError(f"bad --horizons {text!r}; {allowed}") from None
    if not steps or min(steps) < 1:
        raise ConfigError(f"bad --horizons {text!r}; {allowed}")
    return sorted(steps)


MAX_SEED = 2 ** 32 - 1
MAX_SEEDS = 1000


def parse_seeds(value, what: str = "--seeds") -> list[int]:
    """``"0,1,2"``, ``"0-4"`` or a list of ints as sorted distinct seeds in 0 .. 2**32 - 1.

    Parameters
    ----------
    value : str or list of int
    what : str, default "--seeds"
        The option's name in the messages.

    Raises
    ------
    ConfigError
        Nothing given, a part that is not a whole number, a negative or too large
        seed, a seed given twice, or more than :data:`MAX_SEEDS` seeds.
    """
    allowed = f"allowed: up to {MAX_SEEDS} distinct whole numbers 0..{MAX_SEED}, as '0,1,2' or '0-4'"
    seeds = []
    if isinstance(value, (list, tuple)):
        if not all(isinstance(x, int) and not isinstance(x, bool) for x in value):
            raise ConfigError(f"bad {what} {list(value)!r}; {allowed}")
        seeds = list(value)
    else:
        try:
            for part in str(value).split(","):
                part = part.strip()
                a, sep, b = part.partition("-")
                if sep and a.strip():  # a range a-b (a leading '-' is a negative number)
                    lo, hi = int(a), int(b)
                    if lo > hi or hi - lo >= MAX_SEEDS:
                        raise ValueError
                    seeds += range(lo, hi + 1)
                else:
                    seeds.append(int(part))
        except ValueError:
            raise ConfigError(f"bad {what} {value!r}; {allowed}") from None
    if not seeds:
        raise ConfigError(f"bad {what} {value!r}: no seed; {allowed}")
    bad = [s for s in seeds if not 0 <= s <= MAX_SEED]
    if bad:
        raise ConfigError(f"bad {what} {value!r}: seed {bad[0]} is out of range; {allowed}")
    twice = sorted(s for s, n in Counter(seeds).items() if n > 1)
    if twice:
        raise ConfigError(f"bad {what} {value!r}: seed {twice[0]} is given twice; {allowed}")
    if len(seeds) > MAX_SEEDS:
        raise ConfigError(f"bad {what} {value!r}: {len(seeds)} seeds; {allowed}")
    return sorted(seeds)


def split_list(values) -> list[str]:
    """``["B,C", "D"]`` or ``"B, C"`` as ``["B", "C", "D"]``."""
    if values is None:
        return []
    if isinstance(values, str):
        values = [values]
    out = []
    for v in values:
        out += [x.strip() for x in str(v).split(",") if x.strip()]
    return out


def check_executor(text: str) -> str:
    """``local`` or ``dask://HOST:PORT``."""
    if text == "local":
        return text
    m = re.fullmatch(r"dask://([^\s:/]+|\[[0-9a-fA-F:]+\]):(\d+)", str(text))
    if not m:
        raise ConfigError(f"bad --executor {text!r}; allowed: {', '.join(EXECUTORS)}")
    return text


def check_device(text, what: str = "--device", *, here: bool = True) -> str:
    """A torch device this machine has: ``cpu`` always, else what torch can use.

    ``cpu`` is accepted without importing torch; any other string is parsed by
    ``torch.device`` and must name a device present here (``cuda`` / ``cuda:N`` with
    N below the number of CUDA devices, ``mps`` where available, any other type
    torch can allocate a tensor on).

    Parameters
    ----------
    text : str
    what : str, default "--device"
        The option's name in the messages.
    here : bool, default True
        The jobs run on this machine. False (a Dask cluster's workers): only check
        that torch, where it is installed here, can parse the string.

    Raises
    ------
    ConfigError
        Not a device string, or a device this machine (or its torch) does not have.
    """
    if text == "cpu":
        return text
    if not isinstance(text, str) or not text.strip():
        raise ConfigError(f"bad {what} {text!r}; allowed: cpu, or cuda, cuda:N, mps where torch has them")
    try:
        import torch
    except ImportError:
        if not here:
            return text
        raise ConfigError(f"bad {what} {text!r}: torch is not installed; allowed: cpu") from None
    if not here:
        try:
            torch.device(text)
        except (RuntimeError, ValueError, TypeError):
            raise ConfigError(f"bad {what} {text!r}: not a torch device; allowed: e.g. cpu, cuda, cuda:N, mps") \
                from None
        return text
    available = ["cpu"]
    n_cuda = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if n_cuda:
        available += ["cuda"] + [f"cuda:{i}" for i in range(n_cuda)]
    mps = getattr(torch.backends, "mps", None)
    if mps is not None and mps.is_available():
        available.append("mps")
    allowed = f"allowed here: {', '.join(available)}"
    try:
        dev = torch.device(text)
    except (RuntimeError, ValueError, TypeError):
        raise ConfigError(f"bad {what} {text!r}: not a torch device; {allowed}") from None
    if dev.type == "cuda":
        if not n_cuda:
            raise ConfigError(f"bad {what} {text!r}: torch {torch.__version__} sees no CUDA device; {allowed}")
        if dev.index is not None and dev.index >= n_cuda:
            raise ConfigError(f"bad {what} {text!r}: this machine has {n_cuda} CUDA device(s); {allowed}")
    elif dev.type == "mps":
        if "mps" not in available:
            raise ConfigError(f"bad {what} {text!r}: torch {torch.__version__} has no MPS device; {allowed}")
    elif dev.type == "meta":
        raise ConfigError(f"bad {what} {text!r}: the meta device holds no data; {allowed}")
    elif dev.type != "cpu":
        try:
            torch.empty(0, device=dev)
        except Exception:  # torch's message is several lines; the device is not usable here
            raise ConfigError(f"bad {what} {text!r}: torch {torch.__version__} cannot use it; {allowed}") from None
    return text


def check_folder(path, what: str) -> None:
    """Raise unless ``path`` is a folder or can be made one (its nearest existing parent is a folder).

    Parameters
    ----------
    path : str or Path or None
        The folder (None: nothing to check).
    what : str
        The option's name in the message (``"--out"``).

    Raises
    ------
    ConfigError
        ``path`` or one of its parents is a file.
    """
    if path is None:
        return
    p = Path(path).expanduser()
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                raise ConfigError(f"bad {what} {str(path)!r}: {q} is a file, not a folder")
            return


def read_toml(path, what: str) -> dict:
    """A TOML file as a dict; a clear one-line error when it cannot be read.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file is, for the message (``"config file"``).

    Raises
    ------
    ConfigError
        Missing, unreadable or invalid TOML.
    """
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{what} {path} does not exist") from None
    except OSError as e:
        raise ConfigError(f"cannot read {what} {path}: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{what} {path} is not valid TOML: {e}") from None


def load_preset(name: str) -> dict:
    """The options of preset ``name`` (``benchmarks/presets/<name>.toml``)."""
    if name not in registry.PRESETS:
        raise ConfigError(f"unknown preset {name!r}; allowed: {', '.join(registry.PRESETS)}")
    data = read_toml(PRESET_DIR / f"{name}.toml", "preset file")
    bad = sorted(set(data) - set(_PRESET_KEYS))
    if bad:
        raise ConfigError(f"preset file {name}.toml has unknown key(s) {bad}; allowed: {', '.join(_PRESET_KEYS)}")
    data.pop("description", None)
    return data


def _normalise(values: dict, source: str) -> dict:
    """Check the keys and types of config values from one source."""
    bad = sorted(set(values) - set(FIELDS))
    if bad:
        raise ConfigError(f"{source}: unknown option(s) {bad}; allowed: {', '.join(FIELDS)}")
    out = dict(values)
    if "horizons" in out:
        out["horizons"] = parse_horizons(out["horizons"])
    if out.get("seeds") is not None:
        on_cli = source == "command line"
        try:
            out["seeds"] = parse_seeds(out["seeds"], "--seeds" if on_cli else "seeds")
        except ConfigError as e:
            raise ConfigError(str(e) if on_cli else f"{source}: {e}") from None
    for key, what in (("methods", "method name (see `dvbench methods`)"), ("folds", "held-out user, e.g. B,C"),
                      ("figure_methods", "method of the run")):
        if key in out and out[key] is not None:
            out[key] = split_list(out[key])
            if not out[key]:  # an empty list is not "all": say so instead of running everything
                name = f"--{key}" if source == "command line" else f"{source}: {key}"
                raise ConfigError(f"{name} needs at least one {what}; leave it out for the default")
    if "device" in out and not isinstance(out["device"], str):
        raise ConfigError(f"{source}: device must be a string such as 'cpu' or 'cuda', got {out['device']!r}")
    for key, typ in (("t_obs", int), ("jobs", int), ("seed", int)):
        if key in out and (not isinstance(out[key], int) or isinstance(out[key], bool)):
            raise ConfigError(f"{source}: {key} must be a whole number, got {out[key]!r}")
    for key in ("validation", "resume", "report", "quoted"):
        if key in out and not isinstance(out[key], bool):
            raise ConfigError(f"{source}: {key} must be true or false, got {out[key]!r}")
    if "train_tasks" in out:
        try:
            value = check_train_tasks(out["train_tasks"], "--train-tasks" if source == "command line" else
                                      "train_tasks")
        except ConfigError as e:
            raise ConfigError(str(e) if source == "command line" else f"{source}: {e}") from None
        out["train_tasks"] = value if isinstance(value, str) else list(value)
    for key in ("synthetic", "method_params"):
        if key in out and not isinstance(out[key], dict):
            raise ConfigError(f"{source}: [{key}] must be a table, got {out[key]!r}")
    for name, params in out.get("method_params", {}).items():
        if not isinstance(params, dict):
            raise ConfigError(f"{source}: [method_params.{name}] must be a table, got {params!r}")
    return out


def resolve_config(cli: dict | None = None, config_file: str | None = None, *,
                   device_check: bool = True) -> RunConfig:
    """Merge defaults, the preset, a config file and command-line options.

    Parameters
    ----------
    cli : dict, optional
        Options given on the command line (only those given: None values are dropped).
    config_file : str, optional
        A TOML file with any :class:`RunConfig` fields.
    device_check : bool, default True
        Check that ``device`` is one this machine has (:func:`check_device`; torch
        is imported only for a device other than ``cpu``). Off for commands that
        fit nothing.

    Raises
    ------
    ConfigError
        An unknown preset or option, a bad value (a device this machine does not
        have, an ``out`` or ``cache_dir`` that is a file), an unreadable file.
    """
    cli = _normalise({k: v for k, v in (cli or {}).items() if v is not None}, "command line")
    file_values = _normalise(read_toml(config_file, "config file"), f"config file {config_file}") \
        if config_file else {}
    preset = cli.get("preset", file_values.get("preset", RunConfig.preset))
    merged = {**_normalise(load_preset(preset), f"preset {preset}"), **file_values, **cli}
    merged["preset"] = preset
    config = RunConfig(**merged)
    if config.t_obs < 1:
        raise ConfigError(f"t_obs must be >= 1, got {config.t_obs}")
    if config.jobs < 1:
        raise ConfigError(f"bad --jobs {config.jobs}; allowed: a whole number >= 1")
    if (not isinstance(config.rate_hz, (int, float)) or isinstance(config.rate_hz, bool)
            or not math.isfinite(config.rate_hz) or config.rate_hz <= 0):
        raise ConfigError(f"rate_hz must be a finite number > 0, got {config.rate_hz!r}")
    if not 0 <= config.seed <= MAX_SEED:
        raise ConfigError(f"bad --seed {config.seed}; allowed: a whole number 0..{MAX_SEED}")
    check_executor(config.executor)
    here = config.executor == "local"  # a Dask cluster's workers have devices this machine may lack
    if device_check and "device" in cli:
        check_device(config.device, here=here)
    elif device_check:
        try:
            check_device(config.device, "device", here=here)
        except ConfigError as e:
            raise ConfigError(f"config file {config_file}: {e}") from None
    check_folder(config.out, "--out")
    check_folder(config.cache_dir, "--cache-dir")
    if config.resume and not config.out:
        raise ConfigError("--resume needs --out DIR (the run folder to continue)")
    for m in list(config.methods or []) + list(config.method_params):
        try:
            spec = registry.get(m)
        except KeyError as e:
            raise ConfigError(e.args[0]) from None
        level = config.method_params.get(m, {}).get("level")
        if spec.inner is not None and level is not None:
            # only a wrapper's level needs it (registry.get of the wrapper has imported it already)
            from dvbase.conformal import ConformalPredictor, check_level

            if spec.factory is ConformalPredictor:
                try:
                    check_level(level)
                except ValueError as e:
                    raise ConfigError(f"[method_params.{m}] {e}") from None
    return config

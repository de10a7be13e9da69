"""Trained-model cache, keyed by (dataset fingerprint, method config, fold, code).

A fitted predictor is stored with its own ``save(path)`` / ``load(path)`` when its
class has both, else pickled; every write goes to a temporary name first and is
renamed into place, so a run killed at any point leaves either no entry or a whole
one. A hit skips ``fit``. An entry that cannot be read is treated as a miss and
rewritten.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import logging
import os
import pickle
import shutil
import tempfile
import time
from pathlib import Path

log = logging.getLogger("dvbench")

# hyperparameters that change what is printed, not what is learned
IGNORED_PARAMS = ("progress", "verbose")


def canonical(value):
    """A JSON-able form of a hyperparameter value that changes whenever the value does.

    Estimators (anything with ``get_params``) become their class and parameters,
    arrays their dtype, shape and SHA-256, other objects their ``repr``.
    """
    if isinstance(value, dict):
        return {str(k): canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [canonical(v) for v in value]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if hasattr(value, "get_params") and not isinstance(value, type):
        cls = type(value)
        return {"__class__": f"{cls.__module__}.{cls.__qualname__}",
                **canonical(value.get_params(deep=False))}
    if hasattr(value, "dtype") and hasattr(value, "shape") and hasattr(value, "tobytes"):
        import numpy as np

        arr = np.ascontiguousarray(value)
        return {"__array__": [str(arr.dtype), list(arr.shape), hashlib.sha256(arr.tobytes()).hexdigest()]}
    if isinstance(value, type):
        return f"{value.__module__}.{value.__qualname__}"
    return repr(value)


def cache_key(parts: dict) -> str:
    """SHA-256 of ``parts`` as canonical JSON (see :func:`canonical`)."""
    text = json.dumps(canonical(parts), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


_CODE_FP: dict[str, str] = {}


def _package_files(module_name: str) -> list[Path]:
    import importlib.util

    try:
        spec = importlib.util.find_spec(module_name)
    except (ImportError, ValueError):
        return []
    if spec is None or not spec.submodule_search_locations:
        return []
    root = Path(list(spec.submodule_search_locations)[0])
    return sorted(root.rglob("*.py"))


def code_fingerprint(factory) -> str:
    """SHA-256 of the library code a method runs: every ``.py`` file of ``dvbase`` and
    ``davincinet`` and the file that defines ``factory``.

    Any change to that code invalidates the cached models, so a cache never hands
    back a model that the current code would not have fitted.
    """
    try:
        own = inspect.getsourcefile(factory) or ""
    except TypeError:
        own = ""
    if own not in _CODE_FP:
        h = hashlib.sha256()
        files = _package_files("dvbase") + _package_files("davincinet")
        if own and Path(own) not in files:
            files.append(Path(own))
        for p in files:
            try:
                h.update(str(p.name).encode() + p.read_bytes())
            except OSError:
                continue
        _CODE_FP[own] = h.hexdigest()
    return _CODE_FP[own]


def _own_format(pred) -> bool:
    cls = type(pred)
    return callable(getattr(pred, "save", None)) and callable(getattr(cls, "load", None))


class ModelCache:
    """Fitted predictors under ``root/models``.

    Parameters
    ----------
    root : str or Path or None
        None disables the cache.
    """

    def __init__(self, root):
        self.root = None if root is None else Path(root) / "models"

    def _path(self, key: str, own: bool) -> Path:
        return self.root / (f"{key}.model" if own else f"{key}.pkl")

    def load(self, key: str, template):
        """The cached fit for ``key``, or None.

        Parameters
        ----------
        key : str
            :func:`cache_key` of the job.
        template : Predictor
            An unfitted instance (its class decides the file format).
        """
        if self.root is None:
            return None
        own = _own_format(template)
        path = self._path(key, own)
        if not path.exists():
            return None
        try:
            if own:
                return type(template).load(str(path))
            with open(path, "rb") as f:
                return pickle.load(f)
        except Exception as e:  # a damaged or incompatible entry: refit and overwrite
            log.warning("model cache entry %s unreadable (%s: %s); refitting", path.name, type(e).__name__, e)
            return None

    def save(self, key: str, pred) -> bool:
        """Store a fitted predictor atomically; False (and a warning) when it cannot be stored.

        Parameters
        ----------
        key : str
        pred : Predictor
            Fitted.
        """
        if self.root is None:
            return False
        own = _own_format(pred)
        path = self._path(key, own)
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(dir=self.root, prefix=f".{key}.", suffix=".tmp"))
            try:
                target = tmp / path.name
                if own:
                    pred.save(str(target))
                else:
                    with open(target, "wb") as f:
                        pickle.dump(pred, f, protocol=pickle.HIGHEST_PROTOCOL)
                        f.flush()
                        os.fsync(f.fileno())
                if path.is_dir():
                    shutil.rmtree(path, ignore_errors=True)
                os.replace(target, path)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
            return True
        except Exception as e:  # the run goes on without caching this fit
            log.warning("cannot cache the model %s (%s: %s)", path.name, type(e).__name__, e)
            return False

    def clean_stale(self, older_than_s: float = 3600.0) -> None:
        """Remove temporary entries left by killed runs (old enough not to be another run's)."""
        if self.root is None or not self.root.is_dir():
            return
        now = time.time()
        for p in self.root.glob(".*.tmp"):
            try:
                if now - p.stat().st_mtime > older_than_s:
                    shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink()
            except OSError:
                pass

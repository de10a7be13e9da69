"""The one cache of TorchScript-compiled functions of the package (one compile per process)."""

from __future__ import annotations

import warnings

import torch

_COMPILED: dict = {}


def compiled(fn):
    """``fn`` compiled with :func:`torch.jit.script`, compiled the first time it is asked for.

    Parameters
    ----------
    fn : callable
        A TorchScript-compilable function; it is its own cache key.

    Returns
    -------
    torch.jit.ScriptFunction
    """
    if fn not in _COMPILED:
        with warnings.catch_warnings():  # TorchScript is deprecated in torch 2.x, and still the fastest here
            warnings.simplefilter("ignore", DeprecationWarning)
            _COMPILED[fn] = torch.jit.script(fn)
    return _COMPILED[fn]

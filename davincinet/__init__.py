"""davincinet: the daVinciNet joint model (Qin et al., IROS 2020) in PyTorch.

The public API is :data:`__all__`: the predictors and estimators, their
hyperparameter groups, online inference and checkpoints. Each name is imported from
its module when first used (``davincinet.DaVinciNetPredictor``), so ``import
davincinet`` itself imports neither torch nor any submodule. The public submodules
(``predictors``, ``params``, ``online``, ``checkpoint``, ``fusion``, ``recognizer``,
``tcn_filter``, ``gru``, ``model``, ``encoders``, ``decoders``, ``inputs``, ``augment``,
``base``, ``tcn``, ``training``, ``vision``) stay importable as they are; modules
whose names start with ``_`` are the package's own.
"""

from importlib import import_module

_EXPORTS = {
    "DaVinciNetPredictor": "predictors", "VARIANTS": "predictors", "Variant": "predictors",
    "ArchitectureParams": "params", "TrainingParams": "params", "AugmentationParams": "params",
    "OnlinePredictor": "online", "OnlineEstimator": "online", "OnlineForecast": "online",
    "save_checkpoint": "checkpoint", "load_checkpoint": "checkpoint", "CheckpointError": "checkpoint",
    "FusionKVE": "fusion", "RNNFilter": "recognizer", "RecognizerStream": "recognizer",
    "TCNFilter": "tcn_filter", "TCNFilterStream": "tcn_filter", "GRUPredictor": "gru",
    "DaVinciNet": "model", "ModelConfig": "model", "FitMemory": "base",
}
"""Each public name and the submodule that defines it."""

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    globals()[name] = value  # imported once
    return value


def __dir__() -> list:
    return sorted(set(globals()) | set(__all__))

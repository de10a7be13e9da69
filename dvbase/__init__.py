"""dvbase: the shared data interface, forecasts, metrics and classical baselines.

``dvbase`` has no torch dependency: the Kalman-filter and Markov-model baselines,
the data loaders, the metrics and the predictor protocol live here so that
``davincinet`` and ``benchmarks`` build on one foundation.
"""

__version__ = "0.1.0"

__all__ = ["__version__", "checks", "conformal", "data", "forecast", "kalman", "markov", "metrics", "reference",
           "temperature"]

"""Speed benchmarks (``dvbench perf``): scripts that print figures, one module per target.

- :mod:`~benchmarks.perf.kalman`: the Kalman engine against filterpy
- :mod:`~benchmarks.perf.online`: one online forecast step, per method
- :mod:`~benchmarks.perf.suite`: the default run, serial against parallel
- :mod:`~benchmarks.perf.vision`: frame feature extraction
"""

__all__ = ["kalman", "online", "suite", "vision"]

"""Method registrations, one module per family (see :data:`benchmarks.registry.METHOD_MODULES`).

Importing a module registers its methods; :func:`benchmarks.registry.get` imports them all.
"""

__all__ = ["davincinet", "kalman", "learned", "markov", "reference"]

"""The report's figures: which methods each figure draws, and the drawing (matplotlib)."""

from .core import figure_methods, write_figures

__all__ = ["figure_methods", "write_figures"]

"""The report stage: tables, figures and ``summary.md`` of a results folder."""

from .core import ReportError, load_cells, load_run, method_order, write_report

__all__ = ["ReportError", "load_cells", "load_run", "method_order", "write_report"]

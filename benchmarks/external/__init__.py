"""Models outside the registry: the evaluation windows written to a documented file
(:mod:`~benchmarks.external.windows`), forecasts read back (:mod:`~benchmarks.external.submission`,
CSV or Parquet through :mod:`~benchmarks.external.tabular`), checked for look-ahead
(:mod:`~benchmarks.external.leakage`) and scored beside a run's methods
(:mod:`~benchmarks.external.scoring`).
"""

from .scoring import score_submission
from .submission import SubmissionError, read_submission, write_submission
from .tabular import TableError
from .windows import export_windows, read_export

__all__ = ["SubmissionError", "TableError", "export_windows", "read_export", "read_submission",
           "score_submission", "write_submission"]

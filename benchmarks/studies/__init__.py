"""Studies beyond the suite's table (``dvbench study``), each a run of its own with its report.

- :mod:`~benchmarks.studies.users`: the learning curve, MAE against the number of training users
- :mod:`~benchmarks.studies.tasks`: transfer across tasks (same task, every task, unseen tasks)
"""

from .tasks import execute_study_tasks, plan_study_tasks, write_study_report
from .users import execute_study, plan_study

__all__ = ["execute_study", "execute_study_tasks", "plan_study", "plan_study_tasks", "write_study_report"]

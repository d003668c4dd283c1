"""The benchmark behind docs/results.md (``make results``).

Named tasks with train / validation / test splits, several training seeds, the zero and
constant-gain references, every metric of a row, and the results page.

See :mod:`experiments.study.tasks` (what the benchmark runs on each registered task),
:mod:`experiments.study.metrics` (the numbers of a row) and :mod:`experiments.study.plan` (train,
choose on validation, read test once, write).
"""

from .metrics import measure
from .plan import Entry, plan_entries, run_dir, write_study
from .tasks import TASKS, TEST_SEED, TRAIN_SEEDS, VALIDATION_SEED, StudyTask, get_task

__all__ = [
    "Entry",
    "TASKS",
    "TEST_SEED",
    "TRAIN_SEEDS",
    "VALIDATION_SEED",
    "StudyTask",
    "get_task",
    "measure",
    "plan_entries",
    "run_dir",
    "write_study",
]

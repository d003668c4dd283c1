"""Per-epoch metrics through TorchRL's loggers (CSV by default, TensorBoard, Weights & Biases).

A run with a folder logs its scalars there, under ``logs/`` (``--logger``): the direct trainer
each epoch's training loss and learning rate, and each validation check's cost; the RL trainer
each batch's training cost, ``r(T)``, exploration scale and PPO losses, and each learning-curve
point. With ``csv`` every scalar is a file ``logs/scalars/<name>.csv`` of ``step,value`` lines. A
resumed run appends to them (the steps after its last checkpoint appear twice, the later being
the run's).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any, Literal, get_args

from kuramoto_env import ConfigError

__all__ = ["LoggerKind", "LOGGERS", "check_logger", "make_logger"]

LoggerKind = Literal["csv", "tensorboard", "wandb", "none"]
"""The loggers a run can write to (``none``: only ``metrics.json`` at the end)."""
LOGGERS: tuple[str, ...] = get_args(LoggerKind)
_NEEDS = {"tensorboard": "tensorboard", "wandb": "wandb"}


def check_logger(kind: str) -> None:
    """A one-line :class:`ConfigError` if the logger's package is missing (before any work)."""
    package = _NEEDS.get(kind)
    if package is not None and importlib.util.find_spec(package) is None:
        raise ConfigError(f"--logger {kind} needs the {package} package: pip install {package}")


def make_logger(kind: str, out: Path | None) -> Any | None:
    """TorchRL's logger ``kind`` writing under ``out/logs`` (``None`` without a folder or logger)."""
    if kind == "none" or out is None:
        return None
    check_logger(kind)
    from torchrl.record.loggers import get_logger  # imported only by a run that logs

    return get_logger(kind, logger_name=str(Path(out)), experiment_name="logs")

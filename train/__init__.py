"""Trainers: direct differentiable training of closed-loop policies on Kuramoto networks.

Public API:

* :class:`TrainConfig`, :data:`PRESETS`, :func:`get_preset` (``train.config``): typed settings.
* :func:`train` and :func:`evaluate` (``train.direct``): Adam on the cost of eq. (opt_prob).
* :func:`closed_loop_rollout` and :func:`adjoint_rollout` (``train.rollout``): the closed loop.

Command line: ``python -m train {direct,demo,figures,results}`` (see :mod:`train.cli`).
"""

from .config import PRESETS, TrainConfig, get_preset
from .direct import evaluate, train
from .rollout import adjoint_rollout, closed_loop_rollout

__all__ = [
    "PRESETS",
    "TrainConfig",
    "adjoint_rollout",
    "closed_loop_rollout",
    "evaluate",
    "get_preset",
    "train",
]

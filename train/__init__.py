"""Trainers: direct differentiable training of closed-loop policies on Kuramoto networks.

Public API:

* :class:`TrainConfig`, :data:`PRESETS`, :func:`get_preset` (``train.config``): typed settings.
* :func:`train` and :func:`evaluate` (``train.direct``): Adam on the cost of eq. (opt_prob).
* :func:`closed_loop_rollout` and :func:`adjoint_rollout` (``train.rollout``): the closed loop.
* :class:`RLConfig` (``train.rl_config``) and ``train.rl.train_rl``: MAPPO / IPPO through TorchRL
  on the same problem (``train.rl`` imports TorchRL; it is not imported here).

Command line: ``python -m train {direct,rl,demo,figures,results,rl-results}`` (:mod:`train.cli`).
"""

from .config import PRESETS, TrainConfig, get_preset
from .direct import evaluate, train
from .rl_config import RLConfig
from .rollout import adjoint_rollout, closed_loop_rollout

__all__ = [
    "PRESETS",
    "RLConfig",
    "TrainConfig",
    "adjoint_rollout",
    "closed_loop_rollout",
    "evaluate",
    "get_preset",
    "train",
]

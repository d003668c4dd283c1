"""Trainers of closed-loop policies on Kuramoto networks: direct differentiable training and RL.

Public API:

* configuration (:mod:`train.config`): :class:`TrainConfig` (direct), :class:`RLConfig` (MAPPO /
  IPPO), both holding the problem as a :class:`kuramoto_env.KuramotoConfig` (``cfg.env``);
  :data:`PRESETS`, :func:`get_preset`, :func:`get_rl_preset`, :func:`from_task` (a preset on a
  registered task of :mod:`kuramoto_env.tasks`), :func:`run_env_config`;
* direct training (:mod:`train.direct`): :func:`train`, :func:`resume`, :func:`evaluate`,
  :func:`load_run`;
* the closed loop every trainer and experiment runs (:mod:`train.closed_loop`):
  :func:`closed_loop_rollout` (plant + policy over a horizon, with disturbances, noise, substeps
  and the gradient method as options) and :class:`LoopSystem` (the loop as a system ``w -> z``);
* RL (:mod:`train.rl`, which imports TorchRL and is not imported here): ``train_rl``;
* re-simulation of a saved run (:mod:`train.evaluation`): :func:`evaluate_run`.

* the grid's frequency metrics and the passivity bound of its loop (:mod:`train.metrics`).

Command line: ``python -m train {direct,rl,eval,demo}`` (:mod:`train.cli`). The experiments built
on the trainers (the benchmark, the paper figures, the grid studies) are not part of the package:
they live in the repository's ``experiments/`` folder.
"""

from .closed_loop import LoopSystem, Rollout, closed_loop_rollout
from .config import (
    PRESETS,
    RLConfig,
    TrainConfig,
    from_task,
    get_preset,
    get_rl_preset,
    run_env_config,
)
from .direct import evaluate, load_run, resume, train
from .evaluation import evaluate_run

__all__ = [
    "PRESETS",
    "RLConfig",
    "TrainConfig",
    "LoopSystem",
    "Rollout",
    "closed_loop_rollout",
    "evaluate",
    "evaluate_run",
    "from_task",
    "get_preset",
    "get_rl_preset",
    "load_run",
    "resume",
    "run_env_config",
    "train",
]

"""Kuramoto oscillator networks: batched physics and PettingZoo / Gymnasium / TorchRL environments.

Public API (everything else may change):

- physics and graphs: :mod:`kuramoto_env.physics` (``plant_step``, ``order_parameter``,
  ``stage_cost``, ``edge_sin2``, ``disagreement``, ``critical_coupling``), ``make_graph``,
  ``edge_list``, ``EdgeList``, ``neighbour_table``, ``validate_graph``;
- power grids (the swing plant, ``plant="swing", grid="case39"``): :func:`load_grid`,
  :class:`GridModel`, ``GRID_CASES``, :func:`transfer_conductances` (the lossy plant)
  (:mod:`kuramoto_env.power_grid`; ``docs/grids.md``);
- configuration and core: :class:`KuramotoConfig`, :class:`KuramotoProblem` (with
  ``draw_conditions`` and ``plant``), ``new_generator``, :class:`Conditions` (initial conditions and
  their grid events, :mod:`kuramoto_env.events`), :class:`Plant` (a plant's constants and its
  step), :class:`EpisodeCore` (the episode logic every front-end calls: seeding, resets, steps,
  episode ends, autoreset);
- tasks: :class:`Task`, ``TASKS``, :func:`get_task` (:mod:`kuramoto_env.tasks`: every named
  problem with its train / validation / test splits);
- front-ends: :func:`parallel_env` and :func:`env` (PettingZoo, parallel and AEC),
  :class:`KuramotoGymEnv` / :class:`KuramotoVectorEnv` (Gymnasium),
  ``kuramoto_env.torchrl.KuramotoTorchEnv`` (TorchRL, imported lazily so that
  ``import kuramoto_env`` does not import torchrl). Each takes ``task=<name>`` or a config.

Importing the package registers every task under ``kuramoto/<name>`` with Gymnasium's and
PettingZoo's registries (parallel and AEC): ``gym.make("kuramoto/effort-v1")``,
``pettingzoo.make("parallel", "kuramoto/grid39-trip-v1")``, ``gym.make("kuramoto/sync-v0")`` (the
env's defaults).
"""

from . import physics
from .config import ConfigError, KuramotoConfig
from .episode import EpisodeCore
from .events import Conditions
from .graphs import TOPOLOGIES, EdgeList, edge_list, make_graph, neighbour_table, validate_graph
from .gym_env import KuramotoGymEnv, KuramotoVectorEnv
from .pettingzoo_env import KuramotoParallelEnv, env, parallel_env
from .physics import (
    critical_coupling,
    disagreement,
    edge_sin2,
    order_parameter,
    plant_step,
    plant_step_and_cost,
    stage_cost,
)
from .plant import Plant
from .power_grid import GRID_CASES, GridModel, load_grid, transfer_conductances
from .problem import KuramotoProblem, new_generator
from .registration import register_envs
from .tasks import TASKS, Task, get_task

__all__ = [
    "GRID_CASES",
    "TASKS",
    "TOPOLOGIES",
    "Conditions",
    "ConfigError",
    "EdgeList",
    "EpisodeCore",
    "GridModel",
    "KuramotoConfig",
    "KuramotoGymEnv",
    "KuramotoProblem",
    "KuramotoParallelEnv",
    "KuramotoVectorEnv",
    "critical_coupling",
    "edge_list",
    "disagreement",
    "edge_sin2",
    "env",
    "get_task",
    "load_grid",
    "transfer_conductances",
    "make_graph",
    "neighbour_table",
    "new_generator",
    "order_parameter",
    "parallel_env",
    "Plant",
    "physics",
    "plant_step",
    "plant_step_and_cost",
    "register_envs",
    "stage_cost",
    "Task",
    "validate_graph",
]

register_envs()

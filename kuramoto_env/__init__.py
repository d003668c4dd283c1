"""Kuramoto oscillator networks: batched physics and PettingZoo / Gymnasium / TorchRL environments.

Public API (everything else may change):

- physics and graphs: :mod:`kuramoto_env.physics` (``plant_step``, ``order_parameter``,
  ``stage_cost``, ``edge_sin2``, ``disagreement``, ``critical_coupling``), ``make_graph``,
  ``edge_list``, ``EdgeList``, ``neighbour_table``, ``validate_graph``;
- power grids (the swing plant, ``plant="swing", grid="case39"``): :func:`load_grid`,
  :class:`GridModel`, ``GRID_CASES`` (:mod:`kuramoto_env.power_grid`; ``docs/grids.md``);
- configuration and core: :class:`KuramotoConfig`, :class:`KuramotoProblem` (with
  ``sample_initial_state``), ``new_generator``, :class:`EpisodeCore` (the episode logic every
  front-end calls: seeding, resets, steps, episode ends, autoreset);
- front-ends: :func:`parallel_env` and :func:`env` (PettingZoo, parallel and AEC),
  ``KuramotoSync-v0`` / :class:`KuramotoGymEnv` /
  :class:`KuramotoVectorEnv` (Gymnasium), ``kuramoto_env.torchrl.KuramotoTorchEnv`` (TorchRL, imported
  lazily so that ``import kuramoto_env`` does not import torchrl).

Importing the package registers ``KuramotoSync-v0`` with Gymnasium and ``kuramoto_sync_v0`` with
PettingZoo's registries (parallel and AEC), and the grid tasks ``GridFrequency{9,39,118}-v0`` /
``grid_frequency{9,39,118}_v0``.
"""

from . import physics
from .config import ConfigError, KuramotoConfig
from .episode import EpisodeCore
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
from .power_grid import GRID_CASES, GridModel, load_grid
from .problem import KuramotoProblem, new_generator
from .registration import register_envs

__all__ = [
    "GRID_CASES",
    "TOPOLOGIES",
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
    "load_grid",
    "make_graph",
    "neighbour_table",
    "new_generator",
    "order_parameter",
    "parallel_env",
    "physics",
    "plant_step",
    "plant_step_and_cost",
    "register_envs",
    "stage_cost",
    "validate_graph",
]

register_envs()

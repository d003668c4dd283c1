r"""What a power grid's closed loop is judged by: frequency metrics and the passivity bound.

The swing plant (``docs/grids.md``; ``kuramoto_env`` with ``plant="swing"``), in seconds, radians,
rad/s and per unit of the system base::

    M_i theta_i'' + D_i theta_i' = P_i - sum_j K_ij sin(theta_i - theta_j) + u_i + w_i,   y_i = theta_i'

:func:`grid_metrics` reads a recorded rollout (:func:`train.closed_loop.closed_loop_rollout`) per
condition: the trainer's cost ``J``, ``int |theta'|^2 dt`` ((rad/s)^2 s), the nadir of the
inertia-weighted mean frequency deviation (Hz), the largest rate of change of that mean (Hz/s),
the effort ``int |u|^2 dt`` (p.u.^2 s), the largest deviation of any machine (Hz) and the total
injection of the first period (p.u.).

The guarantee: with the storage ``S`` of the grid (:func:`kuramoto_env.physics.swing_storage`) and
``H`` of a pH controller (Theorem 2), ``d(S + H)/dt <= w^T y - delta |y|^2 - epsilon |u_c|^2`` with
``delta = min_i D_i``, so the L2 gain ``w -> y`` is at most ``1 / delta`` plus the storage term,
for every weight of the controller (locally, where ``S`` is positive, in continuous time).
:func:`swing_gain` measures the gain of a loop from below and states that bound.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn

from kuramoto_env.physics import swing_storage
from kuramoto_env.tasks import TaskData
from ph_policy.analysis import l2_gain, theorem2_bound

from .closed_loop import LoopSystem, Rollout

__all__ = ["GRID_METRICS", "grid_metrics", "storage", "grid_loop", "swing_gain"]

GRID_METRICS = (
    "cost",
    "deviation",
    "nadir_hz",
    "rocof_hz_s",
    "effort",
    "max_dev_hz",
    "first_injection",
)
"""Per-condition metrics of :func:`grid_metrics` (module docstring)."""

_TO_HZ = 1.0 / (2 * math.pi)


def grid_metrics(ro: Rollout, inertia: Tensor, dt: float) -> dict[str, Tensor]:
    """The metrics of every condition of a recorded rollout, ``(S,)`` each (:data:`GRID_METRICS`).

    ``cost``: the rollout's ``J``; ``deviation``: ``dt sum_{k>=1} |x_k|^2``; ``nadir_hz``:
    ``min_k xbar_k / 2 pi`` with ``xbar = sum M_i x_i / sum M``; ``rocof_hz_s``:
    ``max_k |xbar_{k+1} - xbar_k| / (2 pi dt)``; ``effort``: ``dt sum_k |u_k|^2``; ``max_dev_hz``:
    ``max_k,i |x_i| / 2 pi``; ``first_injection``: ``sum_i u_i`` of the first period (p.u.), the
    injection before the controller has seen the event (it sets the first step's rate of change).
    """
    if ro.u is None or ro.x.dim() < 3:
        raise ValueError("grid_metrics needs a recorded rollout (record=True)")
    mean = (ro.x * inertia).sum(-1) / inertia.sum()  # (n + 1, S)
    return {
        "cost": ro.cost_per_ic,
        "deviation": dt * (ro.x[1:] ** 2).sum((0, -1)),
        "nadir_hz": mean.amin(0) * _TO_HZ,
        "rocof_hz_s": (mean.diff(dim=0).abs().amax(0) / dt) * _TO_HZ,
        "effort": ro.energy,
        "max_dev_hz": ro.x.abs().amax((0, -1)) * _TO_HZ,
        "first_injection": ro.u[0].sum(-1),
    }


def storage(data: TaskData, policy: nn.Module, state: Tensor) -> Tensor:
    """``S + H`` of a loop state ``(*B, N, 2 + n)`` (``[theta, x, xi]``; ``H = 0`` without one)."""
    net = data.problem
    assert net.theta_star is not None and net.inertia is not None  # a grid's problem has them
    theta, x, xi = state[..., 0], state[..., 1], state[..., 2:]
    s = swing_storage(theta, x, net.theta_star, net.edges, net.inertia)
    if hasattr(policy, "hamiltonian"):
        controller: Any = policy  # the pH controller's hamiltonian, beyond nn.Module's type
        s = s + controller.hamiltonian(xi)
    return s


def grid_loop(data: TaskData, policy: nn.Module, controller_step: str | None = None) -> LoopSystem:
    """The closed loop as a system ``w -> y = theta'`` from the operating point ``(theta*, 0)``."""
    theta_star = data.problem.theta_star
    assert theta_star is not None  # a grid's problem has its operating point
    return LoopSystem(
        policy, data.plant, (theta_star, torch.zeros_like(theta_star)), controller_step
    )


def swing_gain(
    data: TaskData,
    policy: nn.Module,
    dt: float,
    n_steps: int,
    controller_step: str | None = None,
    amplitude: float = 1.0,
    restarts: int = 3,
    iterations: int = 30,
    seed: int = 0,
) -> dict:
    """The measured L2 gain ``w -> y`` of the closed loop against the passivity bound.

    The ratio ``|y| / |w|`` maximised by :func:`ph_policy.analysis.l2_gain` over disturbances of
    norm ``amplitude`` (p.u. s^(1/2)) from the operating point: a lower bound of the gain. The
    bound (module docstring): ``d(S + H)/dt <= w^T y - delta |y|^2`` with ``delta = min_i D_i``
    gives ``|y| / |w| <= (1 + sqrt(1 + 4 delta D / |w|^2)) / (2 delta)``
    (:func:`~ph_policy.analysis.theorem2_bound` with ``epsilon = delta``), ``D = (S + H)(0) -
    (S + H)(T)`` the storage released along the worst signal found, which is ``1 / delta`` when
    ``D <= 0``. It holds for any passive controller (droop, the pH controller with any weights) in
    continuous time; an MLP has no bound.
    """
    loop = grid_loop(data, policy, controller_step)
    est = l2_gain(
        loop, n_steps, dt, amplitude=amplitude, restarts=restarts, iterations=iterations, seed=seed
    )
    assert data.problem.damping is not None  # a grid's problem has the machines' damping
    delta = float(data.problem.damping.min())
    with torch.no_grad():
        state = loop.initial_state((1,))
        s0 = float(storage(data, policy, state)[0])
        structure = loop.structure()
        for k in range(n_steps):
            state, _ = loop.step(state, est.signal[None, k], dt, structure=structure)
        s_end = float(storage(data, policy, state)[0])
    drop = s0 - s_end
    return {
        "gain": est.ratio,
        "bound": theorem2_bound(delta, amplitude, drop),
        "bound_zero_drop": 1.0 / delta,
        "storage_drop": drop,
        "amplitude": amplitude,
    }

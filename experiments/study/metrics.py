"""Every number of a benchmark row, for any policy, on one split of a task.

:func:`measure` simulates a policy from a split's initial conditions and returns, with ``T`` the
task's horizon and ``hold = hold_factor T``:

* ``cost``: the task's own cost ``J`` of eq. (opt_prob) on ``[0, T]``, effort term included (mean
  over the split), and ``effort``: its effort part ``beta mean_k |u_k|^2 / N``;
* ``r_{phase,frequency}_{T,hold}_{mean,min}``: the order parameter on both signals, and
  ``curve_r_{phase,frequency}``: its mean over the split at every sampling instant up to ``hold``;
* ``control_energy``: ``int_0^T |u|^2 dt`` (mean), ``u_max_abs``: ``max |u|`` on ``[0, T]``;
* ``u_sign_flip_rate``: the fraction of steps on ``[0, T]`` at which a node's gain changes sign;
* ``diverged``: the fraction of conditions whose state is not finite or exceeds
  :data:`DIVERGED` in absolute value at some step up to ``hold``;
* ``dg_steps``, ``dg_failed_steps``, ``dg_max_residual``: the discrete-gradient solver's record
  over these simulations (zeros for other steps; never silent);
* ``accurate_*``: the same controller at its own sampling period under zero-order hold with the
  plant integrated by :data:`SUBSTEPS` RK4 steps per period (cost, r on both signals at ``T`` and
  ``hold``), and, for the second-order plant, ``first_order_*``: the first-order Kuramoto model
  eq. (kuramoto) with the network's ``omega``, driven by the same controller (its observation
  ``y`` is then the instantaneous frequency ``theta'``), integrated the same way.

The second-order form eq. (passive_kuramoto) equals eq. (kuramoto) only while the gain is constant
(each jump of a held gain makes the first-order model's frequency jump); a controller that works
only through a discretisation artefact loses its performance in the ``accurate_`` and
``first_order_`` columns.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from kuramoto_env.physics import order_parameter
from kuramoto_env.tasks import TaskData
from train.closed_loop import closed_loop_rollout, trajectory_cost
from train.config import TrainConfig
from train.direct import build_problem, finite_mean

__all__ = ["measure", "split_cost", "split_problem", "SUBSTEPS", "DIVERGED"]

SUBSTEPS = 10
"""RK4 steps of the plant per sampling period in the accurate-plant check."""
DIVERGED = 1e6
"""A state larger than this in absolute value counts as diverged."""


def split_problem(cfg: TrainConfig, seed: int, n: int, plant: str | None = None) -> TaskData:
    """The problem of ``cfg`` whose held-out conditions are the first ``n`` draws of ``seed``.

    ``plant`` replaces the configuration's plant (the same phases are drawn; see
    :func:`train.direct.build_problem`).
    """
    if plant is not None and plant != cfg.env.plant:
        cfg = cfg.replace(plant=plant)
    return build_problem(cfg, n_test=n, test_seed=seed)


def _run(cfg, data: TaskData, policy, n_steps, integrator, substeps):
    env = cfg.env
    cond = data.test
    return closed_loop_rollout(
        policy,
        data.plant.replace(integrator=integrator),
        cond.theta0,
        cond.x0,
        env.dt,
        n_steps,
        controller_step=cfg.controller_step,
        w=cond.disturbance(n_steps, env.dt),
        substeps=substeps,
        cost_on=env.cost_on,
        beta=env.beta,
        record=True,
    )


def _signals(ro, k: int, prefix: str, curves: bool = False) -> dict:
    out = {}
    for signal, z in (("phase", ro.theta), ("frequency", ro.x)):
        r = order_parameter(z)
        r = torch.where(torch.isfinite(r), r, torch.zeros_like(r))  # diverged: r counts as 0
        for at, idx in (("T", k), ("hold", -1)):
            out[f"{prefix}r_{signal}_{at}_mean"] = float(r[idx].mean())
            out[f"{prefix}r_{signal}_{at}_min"] = float(r[idx].min())
        if curves:
            out[f"{prefix}curve_r_{signal}"] = [float(v) for v in r.mean(-1)]
    return out


def _cost_on_horizon(cfg, ro, edges, k: int) -> tuple[Tensor, Tensor]:
    """``J`` and its effort part per condition on ``[0, T]`` from a recorded rollout."""
    env = cfg.env
    return trajectory_cost(ro.theta, ro.x, ro.u, edges, env.cost_on, env.beta, k)


@torch.no_grad()
def split_cost(cfg: TrainConfig, policy: nn.Module, seed: int, n: int) -> float:
    """The task's cost ``J`` on ``[0, T]`` alone (what selection needs), mean over the split."""
    data = split_problem(cfg, seed, n)
    ro = _run(cfg, data, policy, cfg.n_steps, cfg.env.integrator, 1)
    return finite_mean(ro.cost_per_ic)


@torch.no_grad()
def measure(cfg: TrainConfig, policy: nn.Module, seed: int, n: int, checks: bool = True) -> dict:
    """The row's numbers of ``policy`` on the ``n`` conditions drawn by ``seed`` (module docstring).

    ``checks=False`` leaves out the accurate-plant and first-order simulations (most of the time).
    """
    k = cfg.n_steps
    n_hold = k * cfg.hold_factor
    record = getattr(policy, "solver_record", None)
    if record is not None:
        record.reset()
    data = split_problem(cfg, seed, n)
    edges = data.plant.edges
    ro = _run(cfg, data, policy, n_hold, cfg.env.integrator, 1)
    cost, effort = _cost_on_horizon(cfg, ro, edges, k)
    u = ro.u[:k]
    big = torch.stack([ro.theta.abs().amax((0, -1)), ro.x.abs().amax((0, -1))]).amax(0)
    diverged = ~torch.isfinite(big) | (big > DIVERGED)
    flips = (u[1:] * u[:-1] < 0).double().mean() if k > 1 else torch.tensor(math.nan)
    out = {
        "n": n,
        "seed": seed,
        "cost": finite_mean(cost),
        "effort": finite_mean(effort),
        "control_energy": finite_mean(cfg.env.dt * (u * u).sum(-1).sum(0)),
        "u_max_abs": float(u.abs().max()),
        "u_sign_flip_rate": float(flips),
        "diverged": float(diverged.double().mean()),
        **_signals(ro, k, "", curves=True),
    }
    if checks:
        acc = _run(cfg, data, policy, n_hold, "rk4", SUBSTEPS)
        out["accurate_cost"] = finite_mean(_cost_on_horizon(cfg, acc, edges, k)[0])
        out |= _signals(acc, k, "accurate_")
        if cfg.env.plant == "second_order":
            fo = split_problem(cfg, seed, n, plant="first_order")
            first = _run(cfg, fo, policy, n_hold, "rk4", SUBSTEPS)
            out |= _signals(first, k, "first_order_")
    record = getattr(policy, "solver_record", None)
    out |= (
        record.as_dict()
        if record is not None
        else {"dg_steps": 0, "dg_failed_steps": 0, "dg_max_residual": 0.0}
    )
    return out

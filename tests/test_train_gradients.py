"""Gradients: BPTT through the discretised closed loop agrees with the adjoint method."""

import pytest
import torch

from ph_policy import DistributedGRU
from train.config import TrainConfig
from train.direct import build_problem, make_policy, rollout
from train.rollout import adjoint_rollout, closed_loop_rollout

SMALL = TrainConfig().replace(
    topology="complete",
    n_agents=5,
    n_train=3,
    dtype="float64",
    dt=0.05,
    max_steps=20,  # T = 1
    x_std=0.3,
    theta_scale=0.3,
    init_scale=0.2,  # moderate damping: the adjoint's backward state reconstruction stays accurate
)


def _grads(policy, cfg, problem, gradient):
    policy.zero_grad()
    ro = rollout(cfg, problem, policy, problem.train_theta0, problem.train_x0, gradient=gradient)
    ro.cost.backward()
    return ro.cost.detach(), torch.cat([p.grad.flatten() for p in policy.parameters()])


def test_bptt_and_adjoint_gradients_agree_and_converge():
    problem = build_problem(SMALL)
    policy = make_policy(SMALL, problem.graph)
    cost_adj, g_adj = _grads(policy, SMALL, problem, "adjoint")
    errors = {}
    for dt in (0.05, 0.005):
        cfg = SMALL.replace(dt=dt, max_steps=round(1 / dt), integrator="rk4", controller_step="rk4")
        cost, g = _grads(policy, cfg, problem, "bptt")
        errors[dt] = float((g - g_adj).norm() / g_adj.norm())
        assert torch.isclose(cost, cost_adj, rtol=0.05)
    assert errors[0.005] < 2e-2, errors
    # The discretisation error (zero-order hold, Riemann sum) shrinks with dt: same gradient.
    assert errors[0.005] < errors[0.05] / 4, errors


def test_every_trainable_parameter_receives_a_gradient():
    problem = build_problem(SMALL)
    policy = make_policy(SMALL, problem.graph)
    _grads(policy, SMALL, problem, "bptt")
    for name, p in policy.named_parameters():
        assert p.grad is not None and torch.count_nonzero(p.grad) > 0, name


def test_adjoint_refuses_the_discrete_time_gru():
    problem = build_problem(SMALL)
    gru = DistributedGRU(problem.graph, hidden=4, dtype=torch.float64)
    with pytest.raises(ValueError, match="discrete-time"):
        adjoint_rollout(
            gru,
            "second_order",
            problem.train_theta0,
            problem.train_x0,
            problem.omega,
            problem.edges,
            problem.coupling,
            1.0,
        )


def test_rollout_shapes_and_cost_definition():
    problem = build_problem(SMALL)
    policy = make_policy(SMALL, problem.graph)
    n = SMALL.n_steps
    with torch.no_grad():
        ro = closed_loop_rollout(
            policy,
            "second_order",
            problem.train_theta0,
            problem.train_x0,
            problem.omega,
            problem.edges,
            problem.coupling,
            SMALL.env.dt,
            n,
            record=True,
        )
    assert ro.theta.shape == ro.x.shape == (n + 1, 3, 5)
    assert ro.u.shape == (n, 3, 5)
    # Cost: mean over the grid t_1..t_n of (1/N) sum_ij sin^2(x_j - x_i) on the frequencies.
    diff = ro.x[1:, :, :, None] - ro.x[1:, :, None, :]
    sin2 = torch.sin(diff).pow(2).sum(dim=(-1, -2)) / 5
    assert torch.allclose(ro.cost_per_ic, sin2.mean(0))
    assert torch.allclose(ro.energy, SMALL.env.dt * (ro.u**2).sum(-1).sum(0))

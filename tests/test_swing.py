"""The swing-equation plant of kuramoto_env.physics: reference ODE solution, storage function."""

import networkx as nx
import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from kuramoto_env import edge_list
from kuramoto_env.physics import (
    electrical_power,
    plant_step,
    plant_step_and_cost,
    swing_rhs,
    swing_storage,
)

F64 = torch.float64
N = 6


def _problem(seed=0):
    """A weighted 6-node graph, M, D > 0 and an operating point theta* with P = P_e(theta*)."""
    rng = np.random.default_rng(seed)
    g = nx.cycle_graph(N)
    g.add_edges_from([(0, 3), (1, 4)])
    for i, j in g.edges:
        g[i][j]["weight"] = float(rng.uniform(0.5, 3.0))
    edges = edge_list(g, dtype=F64)
    k = nx.to_numpy_array(g, nodelist=range(N), weight="weight")
    m = torch.as_tensor(rng.uniform(0.05, 0.3, N), dtype=F64)
    d = torch.as_tensor(rng.uniform(0.01, 0.1, N), dtype=F64)
    theta_star = torch.as_tensor(rng.normal(0, 0.2, N), dtype=F64)
    power = electrical_power(theta_star, edges)
    return edges, k, m, d, theta_star, power, rng


def test_electrical_power_and_rhs_match_dense_formula():
    edges, k, m, d, _, power, rng = _problem()
    theta, x, u, w = (torch.as_tensor(rng.normal(0, 0.7, N), dtype=F64) for _ in range(4))
    th = theta.numpy()
    p_e = (k * np.sin(th[:, None] - th[None, :])).sum(1)
    assert np.allclose(electrical_power(theta, edges).numpy(), p_e, atol=1e-13)
    theta_dot, x_dot = swing_rhs(theta, x, u, power, edges, m, d, w=w)
    want = (power.numpy() - p_e - d.numpy() * x.numpy() + u.numpy() + w.numpy()) / m.numpy()
    assert torch.equal(theta_dot, x)
    assert np.allclose(x_dot.numpy(), want, atol=1e-12)
    # P balances the network at theta*: the sum of injections is zero
    assert abs(float(power.sum())) < 1e-13


def test_rk4_matches_solve_ivp():
    edges, k, m, d, theta_star, power, rng = _problem(1)
    theta0 = theta_star + torch.as_tensor(rng.normal(0, 0.3, N), dtype=F64)
    x0 = torch.as_tensor(rng.normal(0, 0.5, N), dtype=F64)
    u = torch.as_tensor(rng.normal(0, 0.4, N), dtype=F64)
    mn, dn, pn, un = m.numpy(), d.numpy(), power.numpy(), u.numpy()

    def f(_, s):
        th, xx = s[:N], s[N:]
        p_e = (k * np.sin(th[:, None] - th[None, :])).sum(1)
        return np.concatenate([xx, (pn - p_e - dn * xx + un) / mn])

    dt, steps = 0.002, 1500  # fastest mode about 11 rad/s: omega dt = 0.02
    ref = solve_ivp(
        f, (0, dt * steps), np.concatenate([theta0, x0]), method="DOP853", rtol=1e-12, atol=1e-12
    ).y[:, -1]
    errors = {}
    for method, step in (("rk4", dt), ("euler", dt)):
        theta, x = theta0, x0
        for _ in range(round(dt * steps / step)):
            theta, x = plant_step(
                "swing", theta, x, u, power, edges, 1.0, step, method, inertia=m, damping=d
            )
        errors[method] = np.abs(np.concatenate([theta, x]) - ref).max()
    assert errors["rk4"] < 1e-7, errors
    assert errors["euler"] < 0.2, errors  # first order: a sanity check only


def test_rk4_is_fourth_order_and_euler_first_order():
    edges, _, m, d, theta_star, power, rng = _problem(2)
    theta0 = theta_star + torch.as_tensor(rng.normal(0, 0.3, N), dtype=F64)
    x0 = torch.as_tensor(rng.normal(0, 0.5, N), dtype=F64)
    u = torch.zeros(N, dtype=F64)
    horizon = 0.4

    def run(method, dt):
        theta, x = theta0, x0
        for _ in range(round(horizon / dt)):
            theta, x = plant_step(
                "swing", theta, x, u, power, edges, 1.0, dt, method, inertia=m, damping=d
            )
        return torch.cat([theta, x])

    for method, order, dts in (("rk4", 4, (0.04, 0.02, 0.01)), ("euler", 1, (4e-3, 2e-3, 1e-3))):
        fine = run("rk4", 1e-3)
        err = [float((run(method, h) - fine).abs().max()) for h in dts]
        slopes = np.log2(np.array(err[:-1]) / np.array(err[1:]))
        assert np.all(np.abs(slopes - order) < 0.35), (method, slopes)


def test_operating_point_is_an_equilibrium_and_storage_vanishes_there():
    edges, _, m, d, theta_star, power, _ = _problem(3)
    zero = torch.zeros(N, dtype=F64)
    theta, x = theta_star, zero
    for _ in range(50):
        theta, x = plant_step(
            "swing", theta, x, zero, power, edges, 1.0, 0.05, "rk4", inertia=m, damping=d
        )
    assert float((theta - theta_star).abs().max()) < 1e-12 and float(x.abs().max()) < 1e-12
    assert abs(float(swing_storage(theta_star, zero, theta_star, edges, m))) < 1e-15


def test_storage_is_shift_invariant_and_positive_near_the_operating_point():
    edges, _, m, _, theta_star, _, rng = _problem(4)
    theta = theta_star + torch.as_tensor(rng.normal(0, 0.3, (256, N)), dtype=F64)
    x = torch.as_tensor(rng.normal(0, 0.5, (256, N)), dtype=F64)
    s = swing_storage(theta, x, theta_star, edges, m)
    assert s.shape == (256,)
    assert bool((s > 0).all())
    shifted = swing_storage(theta + 1.234, x, theta_star, edges, m)
    assert torch.allclose(s, shifted, atol=1e-12)


def test_storage_rate_equals_supply_minus_dissipation_at_every_state():
    """dS/dt = grad S . f = -sum D x^2 + (u + w)^T x exactly (autograd), also far from theta*."""
    edges, _, m, d, theta_star, power, rng = _problem(5)
    theta = theta_star + torch.as_tensor(rng.normal(0, 1.5, (64, N)), dtype=F64)
    x = torch.as_tensor(rng.normal(0, 1.0, (64, N)), dtype=F64)
    u = torch.as_tensor(rng.normal(0, 1.0, (64, N)), dtype=F64)
    w = torch.as_tensor(rng.normal(0, 0.5, (64, N)), dtype=F64)
    theta.requires_grad_(True)
    x.requires_grad_(True)
    s = swing_storage(theta, x, theta_star, edges, m)
    g_theta, g_x = torch.autograd.grad(s.sum(), (theta, x))
    theta_dot, x_dot = swing_rhs(theta, x, u, power, edges, m, d, w=w)
    rate = (g_theta * theta_dot + g_x * x_dot).sum(-1)
    supply = (-(d * x * x) + (u + w) * x).sum(-1)
    assert torch.allclose(rate, supply, atol=1e-11)


def test_storage_inequality_along_trajectories():
    """S(T) - S(0) = int (u^T y - sum D y^2) dt <= int u^T y dt - min(D) int |y|^2 dt.

    Along RK4 trajectories under piecewise-constant random inputs (the envs' zero-order hold),
    the two sides of the storage balance agree to the quadrature error, and the output strict
    passivity inequality holds.
    """
    edges, _, m, d, theta_star, power, rng = _problem(6)
    batch, dt, steps, sub = 16, 0.05, 80, 10
    theta = theta_star + torch.as_tensor(rng.normal(0, 0.3, (batch, N)), dtype=F64)
    x = torch.as_tensor(rng.normal(0, 0.5, (batch, N)), dtype=F64)
    s0 = swing_storage(theta, x, theta_star, edges, m)
    supply = torch.zeros(batch, dtype=F64)
    dissipation = torch.zeros(batch, dtype=F64)
    energy_y = torch.zeros(batch, dtype=F64)
    h = dt / sub
    for _ in range(steps):
        u = torch.as_tensor(rng.normal(0, 0.5, (batch, N)), dtype=F64)  # held over the step
        ys = [x]
        for _ in range(sub):
            theta, x = plant_step(
                "swing", theta, x, u, power, edges, 1.0, h, "rk4", inertia=m, damping=d
            )
            ys.append(x)
        y = torch.stack(ys)  # Simpson's rule over the step's sub-steps
        wts = torch.ones(sub + 1, dtype=F64)
        wts[1:-1:2], wts[2:-1:2] = 4.0, 2.0
        wts = wts * h / 3
        supply += torch.einsum("t,tbn,bn->b", wts, y, u)
        dissipation += torch.einsum("t,tbn,n->b", wts, y * y, d)
        energy_y += torch.einsum("t,tbn->b", wts, y * y)
    s1 = swing_storage(theta, x, theta_star, edges, m)
    balance = (s1 - s0) - (supply - dissipation)
    scale = s0 + supply.abs() + dissipation
    assert float((balance.abs() / scale).max()) < 1e-6, balance / scale
    assert bool((s1 - s0 <= supply - float(d.min()) * energy_y + 1e-8).all())


def test_batched_step_equals_row_by_row_and_cost_matches():
    edges, _, m, d, theta_star, power, rng = _problem(7)
    theta = theta_star + torch.as_tensor(rng.normal(0, 0.3, (3, N)), dtype=F64)
    x, u, w = (torch.as_tensor(rng.normal(0, 0.5, (3, N)), dtype=F64) for _ in range(3))
    for method in ("euler", "rk4"):
        th_b, x_b = plant_step(
            "swing", theta, x, u, power, edges, 1.0, 0.05, method, w, inertia=m, damping=d
        )
        for b in range(3):
            th_r, x_r = plant_step(
                "swing", theta[b], x[b], u[b], power, edges, 1.0, 0.05, method, w[b],
                inertia=m, damping=d,
            )  # fmt: skip
            assert torch.allclose(th_b[b], th_r, atol=1e-14)
            assert torch.allclose(x_b[b], x_r, atol=1e-14)
        th_c, x_c, cost = plant_step_and_cost(
            "swing", theta, x, u, power, edges, 1.0, 0.05, method, w, "deviation", 0.3,
            inertia=m, damping=d,
        )  # fmt: skip
        assert torch.equal(th_c, th_b) and torch.equal(x_c, x_b)
        assert torch.allclose(cost, x * x + 0.3 * u * u, atol=1e-15)


def test_additive_input_accelerates_and_missing_constants_raise():
    edges, _, m, d, theta_star, power, _ = _problem(8)
    zero = torch.zeros(N, dtype=F64)
    u = torch.zeros(N, dtype=F64)
    u[2] = 1.0
    _, x = plant_step(
        "swing", theta_star, zero, u, power, edges, 1.0, 0.01, "rk4", inertia=m, damping=d
    )
    assert float(x[2]) > 0 and float(x[2]) == pytest.approx(0.01 / float(m[2]), rel=1e-2)
    with pytest.raises(ValueError, match="inertia and damping"):
        plant_step("swing", theta_star, zero, zero, power, edges, 1.0, 0.01, "rk4")
    with pytest.raises(ValueError, match="inertia and damping"):
        plant_step_and_cost(
            "swing", theta_star, zero, zero, power, edges, 1.0, 0.01, cost_on="deviation"
        )

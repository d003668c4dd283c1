import networkx as nx
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from kuramoto_env import critical_coupling, edge_list, make_graph, order_parameter, stage_cost
from kuramoto_env.graphs import EdgeList
from kuramoto_env.physics import (
    disagreement,
    edge_diff,
    edge_sin2,
    first_order_rhs,
    neighbour_sum,
    plant_step,
    plant_step_and_cost,
    second_order_rhs,
)
from kuramoto_env.problem import KuramotoProblem

F64 = torch.float64


def _graph():
    g = nx.cycle_graph(5)
    nx.set_edge_attributes(g, 1.0, "weight")
    g.add_edge(0, 2, weight=0.7)
    g[3][4]["weight"] = 1.8
    return g


def _dense(g):
    return nx.to_numpy_array(g, nodelist=range(g.number_of_nodes()), weight="weight")


def _rollout(plant, theta, x, u, omega, edges, k, dt, method, steps):
    for _ in range(steps):
        theta, x = plant_step(plant, theta, x, u, omega, edges, k, dt, method)
    return theta, x


def test_rk4_matches_solve_ivp_both_plants():
    g = _graph()
    p = _dense(g)
    edges = edge_list(g, dtype=F64)
    rng = np.random.default_rng(0)
    theta0, x0 = rng.normal(0, 0.8, 5), rng.normal(0, 0.5, 5)
    omega = rng.normal(0, 0.3, 5)
    u = np.array([1.0, 2.5, 0.5, 3.0, 1.5])
    k, dt, steps = 0.9, 0.01, 150

    def f1(_, th):
        return omega + k * u * (p * np.sin(th[None, :] - th[:, None])).sum(1)

    def f2(_, s):
        th, xx = s[:5], s[5:]
        d = th[None, :] - th[:, None]
        return np.concatenate([xx, k * u * (p * np.cos(d) * (xx[None, :] - xx[:, None])).sum(1)])

    T = dt * steps
    ref1 = solve_ivp(f1, (0, T), theta0, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    ref2 = solve_ivp(
        f2, (0, T), np.concatenate([theta0, x0]), method="DOP853", rtol=1e-12, atol=1e-12
    ).y[:, -1]
    args = (
        torch.as_tensor(theta0),
        torch.as_tensor(x0),
        torch.as_tensor(u),
        torch.as_tensor(omega),
    )
    th1, x1 = _rollout("first_order", *args, edges, k, dt, "rk4", steps)
    np.testing.assert_allclose(th1.numpy(), ref1, rtol=0, atol=1e-9)
    np.testing.assert_allclose(x1.numpy(), f1(0, ref1), rtol=0, atol=1e-9)
    th2, x2 = _rollout("second_order", *args, edges, k, dt, "rk4", steps)
    np.testing.assert_allclose(np.concatenate([th2.numpy(), x2.numpy()]), ref2, rtol=0, atol=1e-9)


@pytest.mark.parametrize("method, order", [("euler", 1), ("rk4", 4)])
def test_convergence_order(method, order):
    g = _graph()
    edges = edge_list(g, dtype=F64)
    rng = np.random.default_rng(1)
    theta0, x0 = (torch.as_tensor(rng.normal(0, 0.8, 5)) for _ in range(2))
    u = torch.full((5,), 2.0, dtype=F64)
    ref = _rollout("second_order", theta0, x0, u, u, edges, 0.9, 1e-3, "rk4", 1000)
    errs = []
    for n in (25, 50):
        th, xx = _rollout("second_order", theta0, x0, u, u, edges, 0.9, 1.0 / n, method, n)
        errs.append(float(torch.cat([th - ref[0], xx - ref[1]]).abs().max()))
    assert np.log2(errs[0] / errs[1]) == pytest.approx(order, abs=0.35)


@pytest.mark.parametrize("plant", ["first_order", "second_order"])
def test_global_phase_shift_changes_nothing(plant):
    edges = edge_list(_graph(), dtype=F64)
    gen = torch.Generator().manual_seed(0)
    theta, x, omega = (torch.randn(3, 5, generator=gen, dtype=F64) for _ in range(3))
    u = torch.rand(3, 5, generator=gen, dtype=F64) * 4
    a = plant_step(plant, theta, x, u, omega, edges, 0.5, 0.05, "rk4")
    b = plant_step(plant, theta + 1.234, x, u, omega, edges, 0.5, 0.05, "rk4")
    torch.testing.assert_close(b[0], a[0] + 1.234)
    torch.testing.assert_close(b[1], a[1])
    torch.testing.assert_close(edge_sin2(theta + 1.234, edges), edge_sin2(theta, edges))
    torch.testing.assert_close(order_parameter(theta + 1.234), order_parameter(theta))


def test_first_order_mean_frequency_is_mean_omega():
    # symmetric graph, uniform gain (u = 1: the uncontrolled network, u = 0: no coupling)
    edges = edge_list(_graph(), dtype=F64)
    gen = torch.Generator().manual_seed(2)
    theta, omega = (
        torch.randn(4, 5, generator=gen, dtype=F64),
        torch.randn(5, generator=gen, dtype=F64),
    )
    for gain in (0.0, 1.0, 7.0):
        u = torch.full((4, 5), gain, dtype=F64)
        rate = first_order_rhs(theta, u, omega, edges, 0.8)
        torch.testing.assert_close(rate.mean(-1), omega.mean().expand(4))
        th, _ = _rollout("first_order", theta, theta, u, omega, edges, 0.8, 0.05, "rk4", 40)
        torch.testing.assert_close((th - theta).mean(-1), 2.0 * omega.mean().expand(4))
    # a non-uniform gain breaks it (the test can fail)
    u = torch.linspace(0, 5, 5, dtype=F64).expand(4, 5)
    rate = first_order_rhs(theta, u, omega, edges, 0.8)
    assert (rate.mean(-1) - omega.mean()).abs().max() > 1e-3


def test_second_order_conserves_sum_x_for_uniform_gain():
    edges = edge_list(_graph(), dtype=F64)
    gen = torch.Generator().manual_seed(3)
    theta, x = (
        torch.randn(4, 5, generator=gen, dtype=F64),
        torch.randn(4, 5, generator=gen, dtype=F64),
    )
    for gain in (0.0, 2.0):
        u = torch.full((4, 5), gain, dtype=F64)
        _, x_dot = second_order_rhs(theta, x, u, edges, 0.8)
        torch.testing.assert_close(x_dot.sum(-1), torch.zeros(4, dtype=F64), atol=1e-12, rtol=0)
        for method in ("euler", "rk4"):
            _, xx = _rollout("second_order", theta, x, u, u, edges, 0.8, 0.05, method, 60)
            torch.testing.assert_close(xx.sum(-1), x.sum(-1), atol=1e-11, rtol=0)
    u = torch.linspace(0, 5, 5, dtype=F64).expand(4, 5)
    _, x_dot = second_order_rhs(theta, x, u, edges, 0.8)
    assert x_dot.sum(-1).abs().max() > 1e-3


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=30),
    st.sampled_from([torch.float32, torch.float64]),
)
def test_order_parameter_in_unit_interval(z, dtype):
    r = float(order_parameter(torch.tensor(z, dtype=dtype)))
    assert 0.0 <= r <= 1.0 + 1e-6
    assert float(order_parameter(torch.full((7,), z[0], dtype=dtype))) == pytest.approx(1, abs=1e-6)


def test_order_parameter_matches_paper_formula():
    z = torch.tensor([0.1, 1.2, -0.7, 2.0], dtype=F64)
    paper = np.sqrt(np.cos(z.numpy()[None, :] - z.numpy()[:, None]).sum()) / 4
    assert float(order_parameter(z)) == pytest.approx(paper, rel=1e-12)


def test_large_constant_gain_synchronises():
    net = KuramotoProblem(n_agents=16, topology="square_lattice", dtype="float64")
    gen = torch.Generator().manual_seed(0)
    omega = net.sample_omega((), gen)
    coupling = net.coupling_over_n(omega)
    theta, x = net.sample_initial_state((), gen)
    theta, x = 3 * theta, 3 * x  # start well away from synchrony
    # K u / N = 5: well inside RK4's stability region at dt = 0.05 (lambda_max(L) <= 8)
    u = (5.0 / coupling).expand(16)
    r0 = float(order_parameter(x))
    th, xx = _rollout("second_order", theta, x, u, omega, net.edges, coupling, 0.05, "rk4", 200)
    assert float(order_parameter(xx)) > 1 - 1e-9 > r0
    assert float(xx.std()) < 1e-4 * float(x.std())
    # first order: a large gain locks the frequencies (phase offsets ~ omega / gain remain, so
    # r(theta) is close to, not at, 1); a zero gain does not
    th1, x1 = _rollout("first_order", theta, theta, u, omega, net.edges, coupling, 0.05, "rk4", 200)
    assert float(x1.std()) < 1e-6 * float(omega.std())
    th0, _ = _rollout(
        "first_order", theta, theta, 0 * u, omega, net.edges, coupling, 0.05, "rk4", 200
    )
    assert float(order_parameter(th1)) > 0.99 > float(order_parameter(th0))


def test_stage_cost_matches_dense_formula_and_fused_step():
    g = _graph()
    p = _dense(g)
    edges = edge_list(g, dtype=F64)
    gen = torch.Generator().manual_seed(4)
    theta, x, omega = (torch.randn(2, 5, generator=gen, dtype=F64) for _ in range(3))
    u = torch.randn(2, 5, generator=gen, dtype=F64)
    zt = theta.numpy()
    dense = (p[None] * np.sin(zt[:, None, :] - zt[:, :, None]) ** 2).sum((1, 2))
    dense = dense + 0.3 * (u.numpy() ** 2).sum(-1)
    np.testing.assert_allclose(stage_cost(theta, u, edges, 0.3).numpy(), dense, rtol=1e-12)
    for plant in ("first_order", "second_order"):
        for method in ("euler", "rk4"):
            for cost_on, z in (("phase", theta), ("frequency", x)):
                a = plant_step(plant, theta, x, u, omega, edges, 0.7, 0.1, method)
                b = plant_step_and_cost(
                    plant, theta, x, u, omega, edges, 0.7, 0.1, method, None, cost_on, 0.3
                )
                torch.testing.assert_close(b[0], a[0], rtol=0, atol=0)
                torch.testing.assert_close(b[1], a[1], rtol=0, atol=0)
                torch.testing.assert_close(b[2], edge_sin2(z, edges) + 0.3 * u * u)


def test_critical_coupling_complete_graph_and_batched():
    g = make_graph("complete", 8)
    omega = np.random.default_rng(0).normal(0, 0.2, 8)
    # complete graph: L^+ omega = (omega - mean) / N, so K_c = max - min
    assert critical_coupling(g, omega) == pytest.approx(np.ptp(omega), rel=1e-10)
    net = KuramotoProblem(n_agents=8, topology="watts_strogatz", graph_params={"k": 2})
    om = torch.as_tensor(np.random.default_rng(1).normal(0, 0.2, (3, 8)))
    batched = net.critical_coupling(om)
    for i in range(3):
        assert float(batched[i]) == pytest.approx(critical_coupling(net.graph, om[i]), rel=1e-10)


def test_dtypes_and_gradients():
    g = _graph()
    gen = torch.Generator().manual_seed(5)
    theta, x = torch.randn(5, generator=gen, dtype=F64), torch.randn(5, generator=gen, dtype=F64)
    u = torch.rand(5, generator=gen, dtype=F64)
    out = {}
    for dtype in (torch.float32, torch.float64):
        e = edge_list(g, dtype=dtype)
        th, xx = plant_step(
            "second_order",
            theta.to(dtype),
            x.to(dtype),
            u.to(dtype),
            u.to(dtype),
            e,
            0.5,
            0.1,
            "rk4",
        )
        assert th.dtype == dtype and xx.dtype == dtype
        out[dtype] = torch.cat([th, xx]).double()
    torch.testing.assert_close(out[torch.float32], out[torch.float64], rtol=1e-5, atol=1e-6)
    e = edge_list(g, dtype=F64)
    for plant in ("first_order", "second_order"):
        torch.autograd.gradcheck(
            lambda th, xx, uu, plant=plant: plant_step(plant, th, xx, uu, uu, e, 0.5, 0.1, "rk4"),
            (
                theta.clone().requires_grad_(),
                x.clone().requires_grad_(),
                u.clone().requires_grad_(),
            ),
        )


def test_bad_plant_or_integrator():
    e = edge_list(_graph(), dtype=F64)
    z = torch.zeros(5, dtype=F64)
    with pytest.raises(ValueError, match="plant"):
        plant_step("third_order", z, z, z, z, e, 1.0, 0.1)
    with pytest.raises(ValueError, match="integrator"):
        plant_step("second_order", z, z, z, z, e, 1.0, 0.1, "midpoint")
    with pytest.raises(ValueError, match="cost_on"):
        plant_step_and_cost("second_order", z, z, z, z, e, 1.0, 0.1, cost_on="both")


def test_many_batch_dimensions_give_the_numbers_of_each_row():
    # more than one batch dimension is flattened inside the gathers and neighbour sums
    edges = edge_list(_graph(), dtype=F64)
    gen = torch.Generator().manual_seed(0)
    z = torch.randn(2, 3, 5, dtype=F64, generator=gen, requires_grad=True)
    values = torch.randn(2, 3, edges.n_edges, dtype=F64, generator=gen)
    cost = edge_sin2(z, edges)
    sums = neighbour_sum(values, edges)
    diffs = edge_diff(z, edges)
    assert cost.shape == (2, 3, 5) and sums.shape == (2, 3, 5) and diffs.shape == (2, 3, 12)
    for i in range(2):
        for j in range(3):
            assert torch.equal(cost[i, j], edge_sin2(z[i, j], edges))
            assert torch.equal(sums[i, j], neighbour_sum(values[i, j], edges))
            assert torch.equal(diffs[i, j], edge_diff(z[i, j], edges))
    (grad,) = torch.autograd.grad(cost.sum(), z)
    (row,) = torch.autograd.grad(edge_sin2(z[1, 2], edges).sum(), z)
    torch.testing.assert_close(grad[1, 2], row[1, 2])


@pytest.mark.parametrize("unit", [False, True])
def test_disagreement_closed_form_backward_equals_autograd(unit):
    # bitwise the forward of edge_sin2(...).sum(-1); the hand-written backward equals autograd's
    g = _graph()
    if unit:
        nx.set_edge_attributes(g, 1.0, "weight")
    edges = edge_list(g, dtype=F64)
    assert edges.unit_weights == unit
    gen = torch.Generator().manual_seed(3)
    z = (2.0 * torch.randn(4, 3, 5, dtype=F64, generator=gen)).requires_grad_()
    cot = torch.randn(4, 3, dtype=F64, generator=gen)
    value = disagreement(z, edges)
    reference = edge_sin2(z, edges).sum(-1)
    assert torch.equal(value, reference)
    (grad,) = torch.autograd.grad(value, z, cot)
    (expected,) = torch.autograd.grad(reference, z, cot)
    torch.testing.assert_close(grad, expected, rtol=1e-12, atol=1e-12)
    assert torch.autograd.gradcheck(
        lambda v: disagreement(v, edges), (z[0].detach().requires_grad_(),)
    )


def test_disagreement_refuses_an_edge_list_without_reversed_twins():
    one_way = EdgeList(
        src=torch.tensor([0, 1]), dst=torch.tensor([1, 2]), weight=torch.ones(2), n_nodes=3
    )
    with pytest.raises(ValueError, match="reverse twin"):
        disagreement(torch.zeros(3, requires_grad=True), one_way)

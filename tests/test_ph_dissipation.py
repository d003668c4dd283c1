"""Theorem 2 along the continuous-time controller: pointwise dissipation, the integrated L2 bound
with random and adversarial (gradient-ascent) inputs under fine RK4, and gradients through a
closed-loop rollout with the Kuramoto plant.

Sign convention: u = G^T dH/dxi, so dH/dt <= u^T y - eps |u|^2 (eps-output strict passivity from y
to u); the loop is closed in negative feedback, the plant receives plant_gain(u) = -u.
"""

import pytest
import torch
from ph_helpers import HAMS, hamiltonian_args, random_controller, random_signals

from kuramoto_env.graphs import edge_list, make_graph
from kuramoto_env.physics import plant_step, stage_cost
from ph_policy import PortHamiltonianController, plant_gain


@pytest.mark.parametrize("ham", HAMS)
@pytest.mark.parametrize("scale", [1.0, 10.0])
@pytest.mark.parametrize("graph", ["er8", "star5"])
def test_pointwise_dissipation(ham, scale, graph):
    for seed in range(5):
        ctrl = random_controller(graph, ham, seed=seed, scale=scale)
        xi, y = random_signals(ctrl, seed=seed, batch=(64,), scale=3.0)
        xi_dot, u = ctrl.dynamics(xi, y)
        dh = ctrl.grad_hamiltonian(xi)
        power = (dh * xi_dot).sum((-1, -2))
        supply = (u * y).sum((-1, -2)) - ctrl.epsilon * (u * u).sum((-1, -2))
        # exact power balance: dH/dt = -dH^T R dH + u^T y
        r = torch.exp(ctrl.d) + ctrl.alpha()
        balance = -(r * dh * dh).sum((-1, -2)) + (u * y).sum((-1, -2))
        torch.testing.assert_close(power, balance, rtol=1e-9, atol=1e-9)
        tol = 1e-9 * (1 + power.abs() + supply.abs())
        assert torch.all(power <= supply + tol), (power - supply).max()


def test_plant_gain_is_negative_feedback():
    u = torch.tensor([[[0.5], [-2.0]]])
    assert torch.equal(plant_gain(u), torch.tensor([[-0.5, 2.0]]))


def _rollout_gain_ratio(ctrl, y_pieces, xi0, steps_per_piece, dt):
    """RK4 on (xi, q) with q' = |u|^2 - |y|^2 / eps^2, y piecewise constant; returns the ratio
    int |u|^2 / (int |y|^2 / eps^2 + (2 / eps) (H(xi0) - H(xi(T)))), which Theorem 2 bounds by 1."""
    eps = ctrl.epsilon
    s = ctrl.structure()

    def f(xi, y):
        xi_dot, u = ctrl.dynamics(xi, y, s)
        return xi_dot, (u * u).sum((-1, -2)), (y * y).sum((-1, -2))

    xi = xi0
    uu = xi0.new_zeros(xi0.shape[:-2])
    yy = xi0.new_zeros(xi0.shape[:-2])
    for y in y_pieces:
        for _ in range(steps_per_piece):
            k1 = f(xi, y)
            k2 = f(xi + 0.5 * dt * k1[0], y)
            k3 = f(xi + 0.5 * dt * k2[0], y)
            k4 = f(xi + dt * k3[0], y)
            ks = list(zip(k1, k2, k3, k4, strict=True))
            inc = [(a + 2 * b + 2 * c + d) * (dt / 6) for a, b, c, d in ks]
            xi, uu, yy = xi + inc[0], uu + inc[1], yy + inc[2]
    budget = yy / eps**2 + (2 / eps) * (ctrl.hamiltonian(xi0) - ctrl.hamiltonian(xi))
    return uu / budget


@pytest.mark.parametrize("ham", HAMS)
@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_integrated_l2_bound_random_inputs(ham, scale):
    ctrl = random_controller("cycle6", ham, seed=7, scale=scale)
    gen = torch.Generator().manual_seed(7)
    shape = (4, ctrl.n_agents, 1)
    xi0 = 2 * torch.randn(4, ctrl.n_agents, 2, generator=gen, dtype=torch.float64)
    # fine RK4: dt * (spectral radius of the linearised controller at xi0) = 0.05
    jac = torch.autograd.functional.jacobian(
        lambda a: ctrl.dynamics(a, torch.zeros(shape[1:], dtype=torch.float64))[0], xi0[0]
    ).reshape(2 * ctrl.n_agents, -1)
    rho = float(torch.linalg.eigvals(jac).abs().max())
    dt = 0.05 / max(rho, 1.0)
    steps = 200
    pieces = [2 * torch.randn(shape, generator=gen, dtype=torch.float64) for _ in range(5)]
    with torch.no_grad():
        ratio = _rollout_gain_ratio(ctrl, pieces, xi0, steps_per_piece=steps // 5, dt=dt)
    assert torch.all(ratio <= 1 + 1e-6), ratio
    assert torch.all(ratio > 0)


@pytest.mark.slow
@pytest.mark.parametrize("ham", ["logcosh", "mlp"])
def test_integrated_l2_bound_adversarial_inputs(ham):
    """Gradient ascent on the gain ratio over y(t) and xi(0): it approaches but never exceeds 1."""
    ctrl = random_controller("cycle6", ham, seed=11, scale=1.0)
    for p in ctrl.parameters():
        p.requires_grad_(False)
    gen = torch.Generator().manual_seed(11)
    y = (
        0.5 * torch.randn(5, 2, ctrl.n_agents, 1, generator=gen, dtype=torch.float64)
    ).requires_grad_()
    xi0 = (
        0.5 * torch.randn(2, ctrl.n_agents, 2, generator=gen, dtype=torch.float64)
    ).requires_grad_()
    opt = torch.optim.Adam([y, xi0], lr=0.2)
    best = 0.0
    for _ in range(12):
        ratio = _rollout_gain_ratio(ctrl, list(y), xi0, steps_per_piece=8, dt=0.02)
        best = max(best, float(ratio.detach().max()))
        assert torch.all(ratio <= 1 + 1e-6), ratio
        opt.zero_grad()
        (-ratio.sum()).backward()
        opt.step()
    print(f"best adversarial gain ratio {best:.4f}")
    assert best > 0.1  # the adversary found a non-trivial input


@pytest.mark.parametrize("ham", HAMS)
@pytest.mark.parametrize("method", ["euler", "discrete_gradient"])
def test_gradients_reach_every_parameter_through_closed_loop(ham, method):
    graph = make_graph("watts_strogatz", 8, seed=1, k=4, p=0.3)
    edges = edge_list(graph, dtype=torch.float64)
    name, hk = hamiltonian_args(ham)
    ctrl = PortHamiltonianController(
        graph, hamiltonian=name, hamiltonian_kwargs=hk, seed=0, dtype=torch.float64
    )
    gen = torch.Generator().manual_seed(0)
    theta = 0.5 * torch.randn(2, 8, generator=gen, dtype=torch.float64)
    x = 0.3 * torch.randn(2, 8, generator=gen, dtype=torch.float64)
    xi = ctrl.initial_state((2,))
    s = ctrl.structure()
    loss = 0.0
    for _ in range(5):
        xi, u = ctrl.step(xi, x[..., None], 0.1, method=method, structure=s)
        theta, x = plant_step("second_order", theta, x, plant_gain(u), None, edges, 2.0 / 8, 0.1)
        loss = loss + stage_cost(x, plant_gain(u), edges, beta=0.1).sum()
    loss.backward()
    for name, p in ctrl.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name

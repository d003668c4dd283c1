"""The passivity argument of docs/grids.md at work: swing plant + pH controller, any weights.

The swing plant is output strictly passive from u to y = theta' (dS/dt = -sum D y^2 + u^T y) and
every pH controller of Theorem 2 is epsilon-output strictly passive (dH/dt <= y^T u_c -
epsilon |u_c|^2), so in negative feedback, u = -u_c, d(S + H)/dt <= -min(D) |y|^2 - epsilon |u_c|^2
for random and large weights alike.
"""

import pytest
import torch

from kuramoto_env.physics import rk4_step, swing_rhs, swing_storage
from kuramoto_env.problem import KuramotoProblem
from kuramoto_env.tasks import get_task
from ph_policy import PortHamiltonianController

F64 = torch.float64


def _loop(seed, init_scale):
    net = KuramotoProblem(get_task("grid39-v0").env, dtype="float64")
    ctrl = PortHamiltonianController(
        net.comm_graph, seed=seed, init_scale=init_scale, dtype=F64
    ).requires_grad_(False)
    power = torch.tensor(net.grid.power)
    structure = ctrl.structure()  # J - R, G and alpha, once per rollout

    def rhs(theta, x, xi):
        xi_dot, u_c = ctrl.dynamics(xi, x.unsqueeze(-1), structure)
        u = -u_c.squeeze(-1)  # negative feedback
        theta_dot, x_dot = swing_rhs(theta, x, u, power, net.edges, net.inertia, net.damping)
        return theta_dot, x_dot, xi_dot, u_c.squeeze(-1)

    def energy(theta, x, xi):
        s = swing_storage(theta, x, net.theta_star, net.edges, net.inertia)
        return s + ctrl.hamiltonian(xi)

    return net, ctrl, rhs, energy


@pytest.mark.parametrize(("seed", "init_scale"), [(0, 0.5), (1, 3.0), (2, 10.0)])
def test_closed_loop_energy_rate_at_random_states(seed, init_scale):
    net, ctrl, rhs, energy = _loop(seed, init_scale)
    gen = torch.Generator().manual_seed(seed)
    theta = net.theta_star + 0.3 * torch.randn(64, 10, generator=gen, dtype=F64)
    x = torch.randn(64, 10, generator=gen, dtype=F64)
    xi = 2.0 * torch.randn(64, 10, ctrl.state_dim, generator=gen, dtype=F64)
    state = [t.requires_grad_(True) for t in (theta, x, xi)]
    grads = torch.autograd.grad(energy(*state).sum(), state)
    theta_dot, x_dot, xi_dot, u_c = rhs(*(t.detach() for t in state))
    flows = (theta_dot, x_dot, xi_dot)
    rate = sum((g * f).flatten(1).sum(-1) for g, f in zip(grads, flows, strict=True))
    bound = -(net.damping * x * x).sum(-1) - ctrl.epsilon * (u_c * u_c).sum(-1)
    assert bool((rate <= bound.detach() + 1e-9).all()), float((rate - bound).max())


@pytest.mark.parametrize(
    ("init_scale", "dt", "horizon", "ratio"), [(0.5, 0.005, 1.0, 0.5), (3.0, 0.001, 0.4, 0.9)]
)
def test_closed_loop_energy_decreases_along_trajectories(init_scale, dt, horizon, ratio):
    """The continuous-time guarantee, seen through RK4 with a step that resolves the loop.

    The controller's damping alpha grows with |G|^2 (alpha = 36 at init_scale 0.5, 1300 at 3.0):
    a step that does not resolve it (RK4 at dt = 5 ms with init_scale 3) gains energy numerically.
    """
    net, ctrl, rhs, energy = _loop(seed=3, init_scale=init_scale)
    gen = torch.Generator().manual_seed(3)
    theta = net.theta_star + 0.2 * torch.randn(8, 10, generator=gen, dtype=F64)
    x = 0.5 * torch.randn(8, 10, generator=gen, dtype=F64)
    xi = torch.randn(8, 10, ctrl.state_dim, generator=gen, dtype=F64)
    e_prev = e0 = energy(theta, x, xi)
    for _ in range(round(horizon / dt)):  # RK4 of the joint continuous-time loop
        theta, x, xi = rk4_step(lambda s: rhs(*s)[:3], (theta, x, xi), dt)
        e = energy(theta, x, xi)
        assert bool((e <= e_prev + 1e-9).all())
        e_prev = e
    assert bool((e < ratio * e0).all()), (e / e0).max()

"""The fused Euler steps (hand-written backward) agree with the generic autograd path."""

import pytest
import torch

from kuramoto_env import edge_list, make_graph
from kuramoto_env.physics import euler_step, second_order_rhs
from kuramoto_env.second_order_euler import reverse_edges, second_order_euler
from ph_policy import PortHamiltonianController
from ph_policy.euler_step import AffineEulerStep

F64 = torch.float64


def _graph(n=10, seed=3):
    return make_graph("watts_strogatz", n, seed=seed, k=4)


def _random_weights(g):
    """Coupling weights in [0.5, 1.5) on every edge of ``g`` (in place)."""
    gen = torch.Generator().manual_seed(0)
    for i, j in g.edges:
        g[i][j]["weight"] = 0.5 + float(torch.rand((), generator=gen))


def _reference_plant(theta, x, u, edges, coupling, dt):
    def f(s):
        return second_order_rhs(s[0], s[1], u, edges, coupling)

    return euler_step(f, (theta, x), dt)


@pytest.mark.parametrize("weighted", [False, True])
def test_plant_values_and_gradients(weighted):
    g = _graph()
    if weighted:
        _random_weights(g)
    edges = edge_list(g, dtype=F64)
    gen = torch.Generator().manual_seed(1)
    theta, x, u = (
        torch.randn(3, 10, generator=gen, dtype=F64, requires_grad=True) for _ in range(3)
    )
    out = second_order_euler(theta, x, u, edges, 0.7, 0.1)
    ref = _reference_plant(theta, x, u, edges, 0.7, 0.1)
    for a, b in zip(out, ref, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)  # bitwise: same order of operations
    assert torch.autograd.gradcheck(
        lambda th, xx, uu: second_order_euler(th, xx, uu, edges, 0.7, 0.1), (theta, x, u)
    )


@pytest.mark.parametrize("weighted", [False, True])
def test_plant_step_into_reused_buffers_is_bitwise_the_plain_step(weighted):
    from kuramoto_env.physics import edge_sin2, sin2_of_differences
    from kuramoto_env.second_order_euler import EdgeBuffers, euler_forward

    g = _graph()
    if weighted:
        _random_weights(g)
    edges = edge_list(g)
    weight = None if edges.unit_weights else edges.weight
    work = EdgeBuffers()
    gen = torch.Generator().manual_seed(1)
    for batch in (3, 3, 5):  # the buffers are reused, then reallocated for another batch
        theta, x, u = (torch.randn(batch, 10, generator=gen) for _ in range(3))
        plain = euler_forward(theta, x, u, edges.src, edges.dst, weight, 0.7, 0.1)
        into = euler_forward(theta, x, u, edges.src, edges.dst, weight, 0.7, 0.1, work)
        assert all(torch.equal(a, b) for a, b in zip(plain[:2], into[:2], strict=True))
        assert all(torch.equal(a, b) for a, b in zip(plain[2], into[2], strict=True))
        cost = sin2_of_differences(into[2][2], edges, overwrite=True)
        assert torch.equal(cost, edge_sin2(x, edges))


def test_plant_broadcast_gain_gradient():
    edges = edge_list(_graph(), dtype=F64)
    theta = torch.randn(4, 10, dtype=F64)
    x = torch.randn(4, 10, dtype=F64)
    u = torch.randn(10, dtype=F64, requires_grad=True)  # one gain per node for the whole batch
    (g_fused,) = torch.autograd.grad(second_order_euler(theta, x, u, edges, 0.3, 0.2)[1].sum(), u)
    (g_ref,) = torch.autograd.grad(_reference_plant(theta, x, u, edges, 0.3, 0.2)[1].sum(), u)
    torch.testing.assert_close(g_fused, g_ref)


def test_reverse_edges_twins():
    edges = edge_list(_graph())
    rev = reverse_edges(edges)
    assert torch.equal(edges.src[rev], edges.dst) and torch.equal(edges.dst[rev], edges.src)


HAMILTONIAN_CASES = [
    ("logcosh", {"bias": True}),
    ("logcosh", {"bias": False}),
    ("logcosh", {"bias": True, "amplitude": 1.0}),
    ("quadratic", {"bias": True}),
]


def _random_amplitude(c, gen):
    # a learned amplitude away from its initial value 1, so the tests see it
    if getattr(c.H, "log_amplitude", None) is not None:
        with torch.no_grad():
            c.H.log_amplitude.copy_(torch.randn(c.n_agents, generator=gen, dtype=F64))


@pytest.mark.parametrize("hamiltonian,kwargs", HAMILTONIAN_CASES)
@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_controller_values_and_gradients(hamiltonian, kwargs, scale):
    c = PortHamiltonianController(
        _graph(), hamiltonian=hamiltonian, hamiltonian_kwargs=kwargs, seed=5, dtype=F64
    )
    gen = torch.Generator().manual_seed(2)
    with torch.no_grad():
        for p in c.parameters():
            p.mul_(scale)
    _random_amplitude(c, gen)
    xi = torch.randn(2, 10, 2, generator=gen, dtype=F64, requires_grad=True)
    y = torch.randn(2, 10, 1, generator=gen, dtype=F64, requires_grad=True)
    s = c.structure()
    optional = [c.H.b, getattr(c.H, "log_amplitude", None)]
    present = [t is not None for t in optional]
    leaves = [t.detach().requires_grad_() for t in [s.jr, c.G, c.H.K, *optional] if t is not None]

    def fused(xi, y, jr, g, k, *rest):
        it = iter(rest)
        b, log_amp = (next(it) if p else None for p in present)
        return AffineEulerStep.apply(xi, y, jr, g, k, b, log_amp, c.row, c.col, 0.1, hamiltonian)

    xi_dot, u_ref = c.dynamics(xi, y, s)
    xi_next, u = fused(xi, y, *leaves)
    amp = 1.0 if optional[1] is None else float(optional[1].detach().exp().max())
    tol = 1e-12 * scale**3 * amp
    torch.testing.assert_close(xi_next, xi + 0.1 * xi_dot, rtol=1e-13, atol=tol)
    torch.testing.assert_close(u, u_ref, rtol=1e-13, atol=tol)
    assert torch.autograd.gradcheck(fused, (xi, y, *leaves))


@pytest.mark.parametrize("hamiltonian,kwargs", [c for c in HAMILTONIAN_CASES if c[1]["bias"]])
def test_fused_rollout_matches_generic_rollout(hamiltonian, kwargs):
    from kuramoto_env import Plant
    from train.closed_loop import closed_loop_rollout
    from train.loop_adjoint import can_fuse

    g = _graph()
    edges = edge_list(g, dtype=F64)
    c = PortHamiltonianController(
        g,
        hamiltonian=hamiltonian,
        hamiltonian_kwargs=kwargs,
        seed=7,
        dtype=F64,
        step_method="euler",
    )
    assert can_fuse(c, "second_order", "euler", "euler", 0.4)
    assert not can_fuse(c, "second_order", "rk4", "euler", 0.4)
    gen = torch.Generator().manual_seed(3)
    _random_amplitude(c, gen)
    theta0 = 0.3 * torch.randn(4, 10, generator=gen, dtype=F64)
    x0 = (0.3 * torch.randn(4, 10, generator=gen, dtype=F64)).requires_grad_()
    results = []
    plant = Plant("second_order", edges, None, 0.4)
    for backend in ("fused_euler", "generic"):
        c.zero_grad()
        ro = closed_loop_rollout(
            c, plant, theta0, x0, 0.1, 12, beta=1e-3, record=True, backend=backend
        )
        assert ro.backend == backend
        (g_x0,) = torch.autograd.grad(ro.cost, x0, retain_graph=True)
        ro.cost.backward()
        results.append((ro, g_x0, [p.grad.clone() for p in c.parameters()]))
    (fr, fg, fp), (gr, gg, gp) = results
    for a, b in ((fr.theta, gr.theta), (fr.x, gr.x), (fr.u, gr.u), (fr.cost, gr.cost)):
        torch.testing.assert_close(a, b, rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(fg, gg, rtol=1e-10, atol=1e-12)
    assert len(fp) == len(gp) > 0
    for a, b in zip(fp, gp, strict=True):
        assert torch.count_nonzero(b) > 0
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_fused_rollout_without_gradients_keeps_no_per_step_terms(monkeypatch):
    # Evaluation runs under no_grad: the same numbers, but no edge terms kept for a backward.
    from kuramoto_env import Plant
    from train import loop_adjoint as fused_rollout
    from train.closed_loop import closed_loop_rollout

    g = _graph()
    edges = edge_list(g, dtype=F64)
    c = PortHamiltonianController(
        g, hamiltonian_kwargs={"bias": True}, seed=7, dtype=F64, step_method="euler"
    )
    theta0 = 0.3 * torch.randn(4, 10, generator=torch.Generator().manual_seed(3), dtype=F64)
    kept = []
    real_forward = fused_rollout._Rollout.forward

    def spy(ctx, *args):
        out = real_forward(ctx, *args)
        kept.append(len(ctx.p_saved))
        return out

    monkeypatch.setattr(fused_rollout._Rollout, "forward", staticmethod(spy))
    args = (c, Plant("second_order", edges, None, 0.4), theta0, theta0.clone(), 0.1, 12)
    with torch.no_grad():
        quiet = closed_loop_rollout(*args, record=True)  # the loop without an autograd node
        kept_quiet = list(kept)
        direct = fused_rollout.ph_euler_rollout(c, theta0, theta0.clone(), edges, 0.4, 0.1, 12)
    loud = closed_loop_rollout(*args, record=True)
    assert kept_quiet == [] and kept == [12]
    assert torch.equal(quiet.x, loud.x.detach()) and torch.equal(quiet.u, loud.u.detach())
    assert torch.equal(direct[1], loud.x.detach())


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("cost_on", ["frequency", "phase"])
@pytest.mark.parametrize("n_steps,segments", [(12, 1), (12, 5), (1, 1)])
def test_loop_summed_disagreement_is_bitwise_that_of_the_trajectory(
    weighted, cost_on, n_steps, segments
):
    # Without autograd the fused loop sums the cost from the plant's edge differences; it must
    # give bitwise what the disagreement of the recorded trajectory gives (the path with
    # gradients computes it that way), for every step count, segmentation and weighting.
    from kuramoto_env import Plant
    from kuramoto_env.physics import disagreement
    from train.closed_loop import closed_loop_rollout

    g = _graph(n=16)
    if weighted:
        _random_weights(g)
    edges = edge_list(g, dtype=torch.float32)
    c = PortHamiltonianController(g, hamiltonian_kwargs={"bias": True}, seed=7)
    gen = torch.Generator().manual_seed(3)
    theta0, x0 = (torch.randn(2, 3, 16, generator=gen) for _ in range(2))
    args = (c, Plant("second_order", edges, None, 0.4), theta0, x0, 0.1, n_steps)
    kw = dict(beta=1e-3, cost_on=cost_on, record=True, segments=segments)
    with torch.no_grad():
        ro = closed_loop_rollout(*args, **kw)
    signal = ro.x if cost_on == "frequency" else ro.theta
    ref = disagreement(signal[1:], edges) + 1e-3 * (ro.u * ro.u).sum(-1)
    ref = ref.mean(0) / 16
    assert ro.cost_per_ic.shape == (2, 3)
    assert torch.equal(ro.cost_per_ic, ref)
    grad = closed_loop_rollout(*args, **kw)  # the path with autograd, stacked trajectory
    assert torch.equal(ro.cost_per_ic, grad.cost_per_ic.detach())
    with pytest.raises(ValueError, match="n_steps must be an integer >= 1"):
        closed_loop_rollout(*args[:-1], 0)


def test_block_operators_equal_the_dense_G():
    """The CSR products of BlockOps are G^T a, G y and the per-block sum a_row b_col of dense G."""
    from ph_policy.euler_step import BlockOps, structure_ops

    ctrl = PortHamiltonianController(_graph(n=9), state_dim=3, seed=1, dtype=F64)
    n_agents, n, m = ctrl.n_agents, 3, 4
    s = ctrl.structure()
    dense = torch.zeros(n_agents, n, n_agents, dtype=F64)  # G as (N n, N): block (row, col)
    dense[ctrl.row, :, ctrl.col] = s.g.detach()[..., 0]
    dense = dense.reshape(n_agents * n, n_agents)
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(n_agents, m, n, generator=gen, dtype=F64)
    y = torch.randn(n_agents, m, generator=gen, dtype=F64)
    ops = BlockOps(s.g, ctrl.row, ctrl.col, n_agents)
    a_flat = a.transpose(1, 2).reshape(n_agents * n, m)
    torch.testing.assert_close(ops.out(a), dense.T @ a_flat, rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(
        ops.inj(y), (dense @ y).view(n_agents, n, m).transpose(1, 2), rtol=1e-13, atol=1e-13
    )
    outer = (a_flat @ y.T).view(n_agents, n, n_agents)[ctrl.row, :, ctrl.col]  # (E_c, n)
    torch.testing.assert_close(ops.outer(a, y)[..., 0], outer, rtol=1e-13, atol=1e-13)
    # one set of operators per structure and version of G: an in-place change of G is seen
    assert structure_ops(s, ctrl.row, ctrl.col, n_agents) is structure_ops(
        s, ctrl.row, ctrl.col, n_agents
    )
    first = structure_ops(s, ctrl.row, ctrl.col, n_agents).out(a)
    with torch.no_grad():
        ctrl.G.mul_(2.0)
    torch.testing.assert_close(structure_ops(s, ctrl.row, ctrl.col, n_agents).out(a), 2 * first)

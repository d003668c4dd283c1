"""Theorem 2's structure, for arbitrary parameters: skew J, R >= eps lambda_max(G G^T) I, the
communication pattern of G, certified alpha bounds, locality by Jacobian, and input validation."""

import math

import networkx as nx
import numpy as np
import pytest
import torch
from ph_helpers import GRAPHS, HAMS, pattern_of, random_controller, random_signals

from ph_policy import ALPHA_BOUNDS, PortHamiltonianController
from ph_policy.hamiltonians import log_cosh, log_cosh_divided_difference

SEEDS = range(6)
F64 = torch.float64


@pytest.mark.parametrize("graph", list(GRAPHS))
@pytest.mark.parametrize("scale", [1.0, 10.0])
@pytest.mark.parametrize("bound", ["collatz", "schur"])
@pytest.mark.parametrize("decentralised", [False, True])
def test_structure_for_random_parameters(graph, scale, bound, decentralised):
    for seed in SEEDS:
        ctrl = random_controller(
            graph, seed=seed, scale=scale, alpha_bound=bound, decentralised=decentralised
        )
        mats = ctrl.matrices()
        j, r, g, alpha = mats["J"], mats["R"], mats["G"], mats["alpha"]
        n, m, big_n = ctrl.state_dim, ctrl.input_dim, ctrl.n_agents
        assert torch.equal(j, -j.T)  # skew, exactly
        lam = torch.linalg.eigvalsh(g @ g.T)[-1]
        # R - eps lambda_max(G G^T) I is PSD (R is diagonal here: check its smallest entry)
        assert torch.equal(r, torch.diag(torch.diagonal(r)))
        assert torch.diagonal(r).min() >= ctrl.epsilon * lam * (1 - 1e-12)
        assert alpha >= ctrl.epsilon * lam * (1 - 1e-12)
        # block-sparsity: every block outside the pattern is exactly zero
        blocks = g.reshape(big_n, n, big_n, m).permute(0, 2, 1, 3)
        pattern = pattern_of(ctrl)
        if decentralised:
            assert np.array_equal(pattern, np.eye(big_n, dtype=bool))
        else:
            expect = (nx.to_numpy_array(GRAPHS[graph]) + np.eye(big_n)) != 0
            assert np.array_equal(pattern, expect)
        assert torch.all(blocks[torch.as_tensor(~pattern)] == 0)
        assert torch.all(blocks[torch.as_tensor(pattern)].abs().sum((-1, -2)) > 0)


@pytest.mark.parametrize("graph", list(GRAPHS))
def test_alpha_bounds_are_certified_and_ordered(graph):
    for seed in range(10):
        for scale in (1.0, 10.0):
            vals = {}
            for b in ALPHA_BOUNDS:
                vals[b] = random_controller(
                    graph, seed=seed, scale=scale, alpha_bound=b
                ).lambda_max_bound()
            exact = vals["exact"]
            assert vals["collatz"] >= exact * (1 - 1e-12)
            assert vals["schur"] >= vals["collatz"] * (1 - 1e-12)  # Collatz never worse


def test_collatz_monotone_in_iterations():
    prev = None
    for k in (0, 1, 2, 4, 8, 32):
        b = random_controller("er8", seed=1, collatz_iters=k).lambda_max_bound().item()
        if prev is not None:
            assert b <= prev * (1 + 1e-12)
        prev = b
    assert random_controller("er8", seed=1, collatz_iters=0).lambda_max_bound() <= (
        random_controller("er8", seed=1, alpha_bound="schur").lambda_max_bound() * (1 + 1e-12)
    )


def test_alpha_is_differentiable_and_recomputed():
    ctrl = random_controller("cycle6", seed=2)
    a0 = ctrl.alpha()
    a0.backward()
    assert ctrl.G.grad is not None and ctrl.G.grad.abs().sum() > 0
    with torch.no_grad():
        ctrl.G.mul_(2.0)
    torch.testing.assert_close(ctrl.alpha(), 4.0 * a0.detach())


@pytest.mark.parametrize("ham", HAMS)
@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_locality_by_jacobian(ham, scale):
    ctrl = random_controller("er8", ham, seed=3, scale=scale if ham != "mlp" else 1.0)
    xi, y = random_signals(ctrl, seed=3, batch=())
    big_n, n, m = ctrl.n_agents, ctrl.state_dim, ctrl.input_dim
    pattern = torch.as_tensor(pattern_of(ctrl))

    def support(jac, rows, cols):
        blocks = jac.reshape(big_n, rows, big_n, cols).abs().sum((1, 3))
        return blocks != 0

    jx, jy = torch.autograd.functional.jacobian(lambda a, b: ctrl.dynamics(a, b)[0], (xi, y))
    ju = torch.autograd.functional.jacobian(lambda a: ctrl.dynamics(a, y)[1], xi)
    eye = torch.eye(big_n, dtype=torch.bool)
    assert torch.equal(support(jx, n, n), eye)  # xi_dot_i depends on xi_i only
    assert torch.equal(support(jy, n, m), pattern)  # ... and on y_j, j in N_c(i)
    assert torch.equal(support(ju, m, n), pattern)  # u_i depends on xi_j, j in N_c(i)


@pytest.mark.parametrize("ham", HAMS)
def test_hamiltonian_nonnegative_and_gradient(ham):
    for seed in range(4):
        ctrl = random_controller("cycle6", ham, seed=seed, scale=3.0)
        xi, _ = random_signals(ctrl, seed=seed, batch=(50,), scale=5.0)
        h = ctrl.hamiltonian(xi)
        assert h.shape == (50,) and torch.all(h >= 0)
        x = xi.clone().requires_grad_(True)
        (g_auto,) = torch.autograd.grad(ctrl.hamiltonian(x).sum(), x)
        torch.testing.assert_close(ctrl.grad_hamiltonian(xi), g_auto)
        if ham == "mlp":  # radially unbounded: H_i >= 1/2 exp(s_i) |xi_i|^2
            quad = 0.5 * torch.exp(ctrl.H.log_scale) * (xi * xi).sum(-1)
            assert torch.all(ctrl.H(xi) >= quad)


def test_mlp_hamiltonian_gradient_trains():
    ctrl = random_controller("cycle6", "mlp", seed=0)
    xi, y = random_signals(ctrl, seed=0)
    _, u = ctrl.dynamics(xi, y)
    u.square().sum().backward()
    for name, p in ctrl.H.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("ham", HAMS)
def test_discrete_gradient_identity(ham):
    ctrl = random_controller("cycle6", ham, seed=5, scale=3.0)
    xi, _ = random_signals(ctrl, seed=5, batch=(4,), scale=3.0)
    for eps in (0.0, 1e-12, 1e-7, 1e-3, 1.0, 30.0):
        d = eps * random_signals(ctrl, seed=6, batch=(4,))[0]
        gbar = ctrl.H.discrete_grad(xi, xi + d)
        dh = ctrl.H(xi + d) - ctrl.H(xi)
        err = (dh - (gbar * d).sum(-1)).abs()
        assert torch.all(err <= 1e-10 * (1 + ctrl.H(xi).abs())), (eps, err.max())
        if eps <= 1e-7:
            torch.testing.assert_close(gbar, ctrl.grad_hamiltonian(xi), atol=1e-5, rtol=1e-5)


def test_log_cosh_divided_difference_matches_direct_formula():
    gen = torch.Generator().manual_seed(0)
    z = 20 * torch.randn(2000, generator=gen, dtype=torch.float64)
    for h in (1e-9, 1e-4, 0.3, 0.6, 5.0, 50.0):
        z2 = z + h * torch.randn(2000, generator=gen, dtype=torch.float64)
        q = log_cosh_divided_difference(z, z2)
        # the mean value theorem: q = tanh(c) for some c between z and z2
        lo, hi = torch.tanh(torch.minimum(z, z2)), torch.tanh(torch.maximum(z, z2))
        assert torch.all(q >= lo - 1e-12) and torch.all(q <= hi + 1e-12)
        if h >= 0.3:
            direct = (log_cosh(z2) - log_cosh(z)) / (z2 - z)
            torch.testing.assert_close(q, direct, atol=1e-12, rtol=1e-9)
    torch.testing.assert_close(log_cosh_divided_difference(z, z), torch.tanh(z))


# ---------------------------------------------------------------------------- bad input
def test_bad_constructor_input():
    ok = np.ones((3, 3))
    with pytest.raises(ValueError, match="square"):
        PortHamiltonianController(np.ones((3, 4)))
    with pytest.raises(ValueError, match="symmetric"):
        PortHamiltonianController(np.triu(ok))
    with pytest.raises(ValueError, match="undirected"):
        PortHamiltonianController(nx.DiGraph([(0, 1), (1, 0)]))
    with pytest.raises(ValueError, match="NaN"):
        PortHamiltonianController(np.full((3, 3), np.nan))
    for eps in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="epsilon"):
            PortHamiltonianController(ok, epsilon=eps)
    with pytest.raises(ValueError, match="unknown hamiltonian"):
        PortHamiltonianController(ok, hamiltonian="cubic")
    with pytest.raises(ValueError, match="alpha_bound"):
        PortHamiltonianController(ok, alpha_bound="guess")
    with pytest.raises(ValueError, match="state_dim"):
        PortHamiltonianController(ok, state_dim=0)
    with pytest.raises(ValueError, match="hidden"):
        PortHamiltonianController(ok, hamiltonian="mlp", hamiltonian_kwargs={"hidden": 0})
    for amp in (0.0, -2.0, float("nan"), float("inf"), True):
        with pytest.raises(ValueError, match="amplitude"):
            PortHamiltonianController(ok, hamiltonian_kwargs={"amplitude": amp})
    with pytest.raises(ValueError, match="at least 2"):
        PortHamiltonianController(np.ones((1, 1)))


def test_amplitude_starts_at_its_initial_value_and_scales_h():
    # c0 = 1 gives the same controller as no amplitude; c0 = 4 multiplies H and dH by 4
    base = random_controller("cycle6", "logcosh", seed=4, scale=None)
    xi, _ = random_signals(base, seed=4)
    for c0 in (1.0, 4.0):
        amp = PortHamiltonianController(
            GRAPHS["cycle6"],
            hamiltonian_kwargs={"bias": True, "amplitude": c0},
            seed=4,
            dtype=torch.float64,
        )
        assert torch.allclose(amp.H.log_amplitude, torch.full((6,), math.log(c0), dtype=F64))
        torch.testing.assert_close(amp.H(xi), c0 * base.H(xi))
        torch.testing.assert_close(amp.grad_hamiltonian(xi), c0 * base.grad_hamiltonian(xi))


def test_bad_call_input():
    ctrl = random_controller("cycle6")
    xi, y = random_signals(ctrl)
    with pytest.raises(ValueError, match="xi must have shape"):
        ctrl.dynamics(xi[..., :1], y)
    with pytest.raises(ValueError, match="y must have shape"):
        ctrl.dynamics(xi, y[:2])
    with pytest.raises(TypeError, match="torch.Tensor"):
        ctrl.dynamics(xi.numpy(), y)
    with pytest.raises(ValueError, match="unknown step method"):
        ctrl.step(xi, y, 0.1, method="rk45")
    for dt in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="dt"):
            ctrl.step(xi, y, dt, method="discrete_gradient")


def test_sparse_construction_matches_dense_pattern():
    from ph_policy.controller import communication_edges, communication_pattern

    for g in GRAPHS.values():
        n, row, col = communication_edges(g)
        dense = communication_pattern(g)
        assert n == dense.shape[0]
        r2, c2 = np.nonzero(dense)
        assert np.array_equal(row, r2) and np.array_equal(col, c2)
        a = PortHamiltonianController(g, seed=0)
        b = PortHamiltonianController(nx.to_numpy_array(g), seed=0)
        assert torch.equal(a.row, b.row) and torch.equal(a.col, b.col)
        assert torch.equal(a.G, b.G)

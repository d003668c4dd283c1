"""The empirical L2 gain tool of ph_policy.analysis on systems of known gain, and Theorem 2's bound.

Known gains: the sampled-data (forward Euler) systems below are linear and time-invariant, so their
exact l2 gain is the H-infinity norm of the discrete transfer matrix ``H(z) = C (zI - Ad)^-1 Bd + D``,
the maximum over the unit circle of its largest singular value (computed on a fine grid). The tool
returns a lower bound on a finite horizon, which must be within 2% of it.
"""

import networkx as nx
import numpy as np
import pytest
import torch
from ph_helpers import random_controller
from torch import nn

from ph_policy import (
    DistributedMLP,
    PortHamiltonianController,
    ZeroGain,
    certificate,
    euler_region,
    io_ratio,
    l2_gain,
    stiffness,
    theorem2_bound,
)


class LinearSystem(nn.Module):
    """``xi' = A xi + B y, u = C xi + D y`` with the closed-loop interface (one agent, Euler step)."""

    def __init__(self, a, b, c, d):
        super().__init__()
        for name, val in zip("ABCD", (a, b, c, d), strict=True):
            self.register_buffer(name, torch.as_tensor(np.atleast_2d(val), dtype=torch.float64))
        self.n_agents, self.input_dim, self.state_dim = 1, self.B.shape[1], self.A.shape[0]

    def structure(self):
        return None

    def initial_state(self, batch_shape=(), device=None, dtype=None):
        return torch.zeros((*batch_shape, 1, self.state_dim), dtype=torch.float64)

    def dynamics(self, xi, y, structure=None):
        return xi @ self.A.T + y @ self.B.T, xi @ self.C.T + y @ self.D.T

    def step(self, xi, y, dt, method="euler", structure=None):
        xi_dot, u = self.dynamics(xi, y)
        return xi + dt * xi_dot, u

    def hinf_discrete(self, dt, points=200_001):
        """Exact l2 gain of the Euler-sampled system (max over the unit circle, fine grid)."""
        a = np.eye(self.state_dim) + dt * self.A.numpy()
        b, c, d = dt * self.B.numpy(), self.C.numpy(), self.D.numpy()
        z = np.exp(1j * np.linspace(0.0, np.pi, points))
        lam, vec = np.linalg.eig(a)  # diagonalise once: (zI - a)^-1 = V diag(1/(z - lam)) V^-1
        cv, vb = c @ vec, np.linalg.solve(vec, b)
        h = np.einsum("ik,fk,kj->fij", cv, 1.0 / (z[:, None] - lam[None]), vb) + d
        return float(np.linalg.svd(h, compute_uv=False)[:, 0].max())


def test_scalar_first_order_gain_is_one_over_a():
    a, dt = 2.0, 0.25
    sys = LinearSystem([[-a]], [[1.0]], [[1.0]], [[0.0]])
    exact = sys.hinf_discrete(dt)
    assert exact == pytest.approx(1 / a, rel=1e-9)  # at z = 1: dt / (a dt)
    est = l2_gain(sys, 40, dt, restarts=2, iterations=15, seed=0)
    assert 0.98 * exact <= est.ratio <= exact * (1 + 1e-9), (est.ratio, exact)
    torch.testing.assert_close(io_ratio(sys, est.signal, dt), torch.tensor(est.ratio).double())
    assert est.signal.shape == (40, 1, 1)
    energy = dt * float((est.signal**2).sum())
    assert energy == pytest.approx(1.0, rel=1e-9)


def test_mimo_linear_system_gain_matches_hinf_norm():
    a = [[-1.5, 1.0, 0.0], [-1.0, -1.5, 0.0], [0.0, 0.0, -2.0]]
    b = [[1.0, 0.0], [0.5, 1.0], [0.0, 1.0]]
    c = [[1.0, 0.0, 0.5], [0.0, 1.0, -1.0]]
    d = [[0.2, 0.0], [0.0, -0.1]]
    sys, dt = LinearSystem(a, b, c, d), 0.25
    exact = sys.hinf_discrete(dt)
    est = l2_gain(sys, 60, dt, amplitude=3.0, restarts=3, iterations=20, lr=0.3, seed=1)
    assert 0.98 * exact <= est.ratio <= exact * (1 + 1e-9), (est.ratio, exact)
    assert max(est.ratios) == est.ratio and len(est.ratios) == 3


@pytest.mark.slow
@pytest.mark.parametrize("graph", ["cycle6", "star5"])
@pytest.mark.parametrize("epsilon", [0.05, 0.85])
@pytest.mark.parametrize("ham", ["logcosh", "quadratic"])
def test_ph_euler_small_dt_stays_below_theorem2_bound(graph, epsilon, ham):
    """Constructor initialisation (logcosh / quadratic with a bias), Euler with ``dt`` small
    against the controller's time scales; the bound allows for the storage released from ``0``."""
    for seed in range(2):
        ctrl = random_controller(graph, ham, seed=seed, scale=None, epsilon=epsilon)
        for amp in (0.2, 5.0):
            est = l2_gain(ctrl, 30, 0.02, amplitude=amp, restarts=2, iterations=15, seed=seed)
            bound = theorem2_bound(epsilon, amp, est.storage_drop)
            assert 0 < est.ratio <= bound * 1.01, (est.ratio, bound)


@pytest.mark.parametrize("epsilon", [0.05, 0.85])
def test_ph_discrete_gradient_stays_below_theorem2_bound(epsilon):
    ctrl = PortHamiltonianController(
        nx.complete_graph(3), epsilon=epsilon, seed=3, dtype=torch.float64
    )
    with torch.no_grad():
        for p in ctrl.parameters():
            p.mul_(10.0)
    est = l2_gain(ctrl, 6, 0.5, amplitude=1.0, method="discrete_gradient", restarts=2, iterations=4)
    assert est.storage_drop <= 1e-9  # H has no bias: its minimum is at xi = 0
    assert 0 < est.ratio <= ctrl.l2_gain_bound * (1 + 1e-6), est.ratio


def test_scaled_mlp_exceeds_the_bound():
    """The test can fail: an unconstrained policy scaled up has a gain far above 1/epsilon."""
    mlp = DistributedMLP(nx.cycle_graph(6), hidden=16, seed=0, dtype=torch.float64)
    with torch.no_grad():
        for p in mlp.parameters():
            p.mul_(10.0)
    est = l2_gain(mlp, 10, 0.1, amplitude=1.0, restarts=2, iterations=10)
    assert est.ratio > 1 / 0.85 and est.storage_drop is None


def test_seeded_and_global_rng_untouched():
    sys = LinearSystem([[-1.0]], [[1.0]], [[1.0]], [[0.5]])
    torch.manual_seed(123)
    before = torch.random.get_rng_state()
    a = l2_gain(sys, 20, 0.1, restarts=3, iterations=3, seed=5)
    b = l2_gain(sys, 20, 0.1, restarts=3, iterations=3, seed=5)
    assert torch.equal(torch.random.get_rng_state(), before)
    assert a.ratios == b.ratios and torch.equal(a.signal, b.signal)
    assert a.signal.dtype == torch.float64


def test_zero_policy_has_zero_gain():
    est = l2_gain(ZeroGain(4), 5, 0.1, restarts=1, iterations=2)
    assert est.ratio == 0.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"horizon_steps": 0},
        {"horizon_steps": 2.5},
        {"dt": 0.0},
        {"dt": float("nan")},
        {"dt": -1.0},
        {"amplitude": 0.0},
        {"amplitude": float("nan")},
        {"amplitude": float("inf")},
        {"restarts": 0},
        {"iterations": -1},
        {"lr": 0.0},
        {"initial_state": torch.full((1, 1), float("nan"), dtype=torch.float64)},
        {"initial_state": torch.zeros(2, 1)},
    ],
)
def test_bad_arguments_raise(kwargs):
    sys = LinearSystem([[-1.0]], [[1.0]], [[1.0]], [[0.0]])
    args = {"horizon_steps": 5, "dt": 0.1, **kwargs}
    with pytest.raises(ValueError):
        l2_gain(sys, **args)


def test_io_ratio_bad_signals_raise():
    sys = LinearSystem([[-1.0]], [[1.0]], [[1.0]], [[0.0]])
    with pytest.raises(ValueError):
        io_ratio(sys, torch.zeros(5, 1, 1, dtype=torch.float64), 0.1)
    with pytest.raises(ValueError):
        io_ratio(sys, torch.full((5, 1, 1), float("nan")), 0.1)
    with pytest.raises(ValueError):
        io_ratio(sys, torch.ones(5, 2, 1), 0.1)
    with pytest.raises(ValueError):
        theorem2_bound(0.5, 1.0, float("nan"))
    assert theorem2_bound(0.5, 1.0, -3.0) == 2.0
    assert theorem2_bound(0.5, 1.0, 1.0) > 2.0


@pytest.mark.parametrize(
    "ham, kw",
    [("logcosh", {"bias": True, "amplitude": 3.0}), ("quadratic", {"bias": True}), ("mlp", {})],
)
def test_stiffness_is_the_linearisations_spectral_radius(ham, kw):
    """The block-wise Hessian passes give the eigenvalues of the dense Jacobian of eq. (Controller)."""
    ctrl = PortHamiltonianController(
        nx.cycle_graph(5), hamiltonian=ham, hamiltonian_kwargs=kw, seed=2, init_scale=1.0,
        dtype=torch.float64,
    )  # fmt: skip
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        if ham != "mlp":
            ctrl.H.b.copy_(torch.randn(ctrl.H.b.shape, generator=gen, dtype=torch.float64))
    xi0 = torch.randn(5, 2, generator=gen, dtype=torch.float64)
    n = ctrl.n_agents * ctrl.state_dim
    y = torch.zeros(5, 1, dtype=torch.float64)
    jac = torch.autograd.functional.jacobian(
        lambda z: ctrl.dynamics(z.view(5, 2), y)[0].reshape(-1), xi0.reshape(-1)
    ).reshape(n, n)
    want = float(torch.linalg.eigvals(jac).abs().max())
    assert stiffness(ctrl, xi0) == pytest.approx(want, rel=1e-10)


def test_certificate_holds_with_the_stored_energy_and_can_exceed_the_plain_bound():
    """A large bias stores energy: the measured gain then exceeds 1/epsilon (so the plain bound
    would be wrong) and stays under the bound with the stored energy (the discrete-gradient step).
    Without a bias, from xi = 0, nothing is stored and the plain bound holds."""
    graph = nx.cycle_graph(4)
    ctrl = PortHamiltonianController(
        graph, epsilon=0.5, hamiltonian_kwargs={"bias": True}, seed=1, dtype=torch.float64
    )
    with torch.no_grad():
        ctrl.H.b.fill_(6.0)
    cert = certificate(ctrl, 10, 0.2, amplitude=0.1, restarts=2, iterations=10)
    assert cert.step == "discrete_gradient" and cert.covered
    assert cert.stored_energy == pytest.approx(float(ctrl.hamiltonian(ctrl.initial_state())))
    assert cert.stored_energy > 10 and cert.bound > cert.plain_bound == 2.0
    assert cert.plain_bound < cert.gain <= cert.bound * (1 + 1e-6), cert
    rest = PortHamiltonianController(graph, epsilon=0.5, seed=1, dtype=torch.float64)
    c0 = certificate(rest, 10, 0.2, amplitude=0.1, restarts=2, iterations=10)
    assert c0.stored_energy == 0.0 and c0.bound == c0.plain_bound
    assert 0 < c0.gain <= c0.plain_bound * (1 + 1e-6)
    euler = PortHamiltonianController(graph, epsilon=0.5, seed=1, step_method="euler")
    outside, inside = (
        certificate(euler, 4, 2.0, iterations=1),
        certificate(euler, 4, 1e-3, iterations=1),
    )
    assert outside.euler_theta >= 1 and not outside.covered  # Euler outside its region
    assert inside.euler_theta < 1 and inside.covered and inside.bound > inside.plain_bound
    with pytest.raises(ValueError, match="needs a pH controller"):
        certificate(ZeroGain(4), 4, 0.2)


def _euler_excess(ctrl, dt, eps, delta, xi, y):
    """``H(xi+) - H(xi) - dt (u^T y - eps |u|^2 + delta |y|^2)`` of the Euler step, per sample."""
    xn, u = ctrl.step(xi, y, dt, method="euler")
    supply = (u * y).sum((-1, -2)) - eps * (u * u).sum((-1, -2)) + delta * (y * y).sum((-1, -2))
    return ctrl.hamiltonian(xn) - ctrl.hamiltonian(xi) - dt * supply


@pytest.mark.parametrize(
    "ham, kw", [("logcosh", {"bias": True, "amplitude": 2.0}), ("quadratic", {"bias": True})]
)
def test_euler_region_keeps_its_inequality_against_an_adversary(ham, kw):
    """Inside the region (theta < 1) no state and input found by random search and by gradient
    ascent on the excess breaks ``H(xi+) - H(xi) <= dt (u^T y - eps' |u|^2 + delta |y|^2)``; the
    Euler gain stays under the region's bound. Outside it the plain inequality (``eps``, no
    ``delta``) is broken, so the check can fail."""
    gen = torch.Generator().manual_seed(0)
    for seed, dt in ((3, 1e-3), (3, 1e-2), (4, 0.02), (5, 0.3)):
        ctrl = PortHamiltonianController(
            nx.cycle_graph(5), hamiltonian=ham, hamiltonian_kwargs=kw, epsilon=0.5, seed=seed,
            init_scale=1.0, dtype=torch.float64, step_method="euler",
        )  # fmt: skip
        with torch.no_grad():
            ctrl.H.b.copy_(torch.randn(ctrl.H.b.shape, generator=gen, dtype=torch.float64))
        region = euler_region(ctrl, dt)
        xi = 3 * torch.randn(1000, 5, 2, generator=gen, dtype=torch.float64)
        y = 3 * torch.randn(1000, 5, 1, generator=gen, dtype=torch.float64)
        if not region.inside:
            with torch.no_grad():
                assert _euler_excess(ctrl, dt, 0.5, 0.0, xi, y).max() > 0
            continue
        xi, y = xi.requires_grad_(True), y.requires_grad_(True)
        opt = torch.optim.Adam([xi, y], lr=0.05)
        for _ in range(25):
            worst = _euler_excess(ctrl, dt, region.epsilon, region.delta, xi, y)
            assert float(worst.max()) <= 1e-9, (dt, region, float(worst.max()))
            opt.zero_grad()
            (-worst.sum()).backward()
            opt.step()
        est = l2_gain(ctrl, 30, dt, amplitude=1.0, restarts=2, iterations=10)
        assert est.ratio <= region.gain_bound * (1 + 1e-6)
    assert euler_region(ctrl, 1e-6).gain_bound == pytest.approx(1 / 0.5, rel=1e-3)
    with pytest.raises(ValueError, match="no curvature bound"):
        euler_region(PortHamiltonianController(nx.cycle_graph(3), hamiltonian="mlp"), 0.1)


def test_a_controller_kept_in_the_euler_region_stays_there_for_any_weights(tmp_path):
    """``certified_euler_dt`` scales each H_i so that theta <= euler_theta at that dt and below, for
    weights scaled far beyond training; the adversary then finds no state and input that breaks
    the region's inequality, while the same weights without the scaling break the plain one."""
    from ph_policy import load_policy, save_policy
    from ph_policy.discrete_affine import dg_kind
    from ph_policy.euler_step import fused_kind

    gen = torch.Generator().manual_seed(1)
    dt = 0.1
    for ham, kw in (("logcosh", {"bias": True, "amplitude": 1.0}), ("quadratic", {"bias": True})):
        free = PortHamiltonianController(
            nx.cycle_graph(5), hamiltonian=ham, hamiltonian_kwargs=kw, epsilon=0.5, seed=0,
            init_scale=1.0, dtype=torch.float64, step_method="euler",
        )  # fmt: skip
        kept = PortHamiltonianController(
            nx.cycle_graph(5), hamiltonian=ham, hamiltonian_kwargs=kw, epsilon=0.5, seed=0,
            init_scale=1.0, dtype=torch.float64, step_method="euler", certified_euler_dt=dt,
            euler_theta=0.6,
        )  # fmt: skip
        with torch.no_grad():
            for a, b in zip(free.parameters(), kept.parameters(), strict=True):
                a.mul_(8.0).add_(torch.randn(a.shape, generator=gen, dtype=a.dtype))
                b.copy_(a)
        assert not euler_region(free, dt).inside
        for at in (dt, dt / 3):
            assert euler_region(kept, at).theta <= 0.6 * at / dt * (1 + 1e-9)
        region = euler_region(kept, dt)
        xi = 3 * torch.randn(500, 5, 2, generator=gen, dtype=torch.float64)
        y = 3 * torch.randn(500, 5, 1, generator=gen, dtype=torch.float64)
        with torch.no_grad():
            assert _euler_excess(free, dt, 0.5, 0.0, xi, y).max() > 0
        xi, y = xi.requires_grad_(True), y.requires_grad_(True)
        opt = torch.optim.Adam([xi, y], lr=0.05)
        for _ in range(20):
            worst = _euler_excess(kept, dt, region.epsilon, region.delta, xi, y)
            assert float(worst.max()) <= 1e-9
            opt.zero_grad()
            (-worst.sum()).backward()
            opt.step()
        # the fused steps do not know the scaling: every backend falls back to the generic step
        assert fused_kind(kept) is None and dg_kind(kept) is None and fused_kind(free) == ham
        save_policy(kept, tmp_path / "kept.pt")
        back = load_policy(tmp_path / "kept.pt")
        assert back.certified_euler_dt == dt and back.euler_theta == 0.6
        assert euler_region(back, dt).theta == pytest.approx(region.theta)
    with pytest.raises(ValueError, match="runs the euler step"):
        kept.step(
            kept.initial_state(), torch.zeros(5, 1, dtype=torch.float64), dt, "discrete_gradient"
        )
    for bad in (
        dict(certified_euler_dt=0.1),  # the default step is the discrete gradient
        dict(certified_euler_dt=-1.0, step_method="euler"),
        dict(certified_euler_dt=0.1, step_method="euler", euler_theta=1.0),
        dict(certified_euler_dt=0.1, step_method="euler", hamiltonian="mlp"),
    ):
        with pytest.raises(ValueError, match="certified_euler_dt|euler_theta"):
            PortHamiltonianController(nx.cycle_graph(3), **bad)

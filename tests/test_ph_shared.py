"""The weight-shared pH controller: the same numbers as the parent controller with the expanded
parameters (every step path, the fast ones included), Theorem 2 for arbitrary weights (pointwise,
integrated, discrete, measured by the gain tool), locality, transfer to other graphs, in-place
changes of the shared weights, gradients, save/load and clear errors."""

import copy
import math

import networkx as nx
import pytest
import torch
from ph_helpers import GRAPHS, HAMS, hamiltonian_args, random_controller, random_signals
from test_ph_dissipation import _rollout_gain_ratio

from kuramoto_env.graphs import edge_list, make_graph
from kuramoto_env.physics import plant_step, stage_cost
from ph_policy import (
    PortHamiltonianController,
    SharedPortHamiltonianController,
    l2_gain,
    load_policy,
    plant_gain,
    save_policy,
)
from ph_policy.controller import graph_from_record
from ph_policy.discrete import discrete_gradient_step, reference_step
from ph_policy.discrete_affine import dg_kind
from ph_policy.euler_step import fused_kind

F64 = torch.float64
Shared = SharedPortHamiltonianController
METHODS = ("euler", "discrete_gradient")


def shared(graph="er8", ham="logcosh", seed=0, scale=1.0, **kwargs):
    return random_controller(graph, ham, seed=seed, scale=scale, cls=Shared, **kwargs)


def no_bias(graph, ham, seed, scale, **kwargs):
    """A float64 controller with ``H`` minimal at ``xi = 0``, its seeded weights times ``scale``."""
    ctrl = Shared(GRAPHS[graph], hamiltonian=ham, seed=seed, dtype=F64, **kwargs)
    with torch.no_grad():
        for p in ctrl.parameters():
            p.mul_(scale)
    return ctrl


def unshared(ctrl):
    """The parent controller on the same graph whose free parameters hold the expanded values."""
    args = ctrl.constructor_args()
    args["adjacency"] = graph_from_record(args["adjacency"])
    args["dtype"] = ctrl.G_self.dtype
    ref = PortHamiltonianController(**args)
    source = dict(ctrl.H_shared.named_parameters())
    with torch.no_grad():
        ref.A.copy_(ctrl.A)
        ref.d.copy_(ctrl.d)
        ref.G.copy_(ctrl.G)
        for name, p in ref.H.named_parameters():
            p.copy_(source[name])  # (1, ...) broadcast over the agents
    return ref


def shared_grads(ctrl, ref):
    """The gradients of the shared parameters implied by the parent's per-agent / per-edge ones."""
    w = ctrl.edge_weight[:, None, None] * ref.G.grad
    out = {
        "A_shared": ref.A.grad.sum(0),
        "d_shared": ref.d.grad.sum(0),
        "G_self": w[ctrl.is_self].sum(0),
        "G_nb": w[~ctrl.is_self].sum(0),
    }
    for name, p in ref.H.named_parameters():
        out[f"H_shared.{name}"] = p.grad.sum(0, keepdim=True)
    return out


# --------------------------------------------------------------------------- the parametrisation
def test_what_is_shared():
    ctrl = Shared(nx.star_graph(4), hamiltonian_kwargs={"bias": True, "amplitude": 2.0})
    shapes = {name: tuple(p.shape) for name, p in ctrl.named_parameters()}
    assert shapes == {
        "A_shared": (2, 2),
        "d_shared": (2,),
        "G_self": (2, 1),
        "G_nb": (2, 1),
        "H_shared.K": (1, 2, 2),
        "H_shared.b": (1, 2),
        "H_shared.log_amplitude": (1,),
    }
    # G_ii = G_self, G_ij = G_nb / sqrt(deg_i deg_j): hub degree 4, leaves degree 1
    g, row, col = ctrl.G, ctrl.row, ctrl.col
    for e in range(ctrl.n_edges):
        i, j = int(row[e]), int(col[e])
        want = ctrl.G_self if i == j else ctrl.G_nb / math.sqrt(4.0)
        torch.testing.assert_close(g[e], want)
    assert torch.equal(ctrl.A[3], ctrl.A_shared) and torch.equal(ctrl.d[0], ctrl.d_shared)
    assert fused_kind(ctrl) == "logcosh" and dg_kind(ctrl) == "logcosh"
    assert type(ctrl.H).__name__ == "LogCoshHamiltonian" and ctrl.H.K.shape == (5, 2, 2)
    assert ctrl.H is ctrl.H  # the same views while the parameters are unchanged


@pytest.mark.parametrize("ham", HAMS)
@pytest.mark.parametrize("method", METHODS)
def test_same_numbers_and_gradients_as_the_parent(ham, method):
    """Against the parent with the expanded values: every output, and the gradient of the shared
    parameters = the parent's per-agent / per-edge gradients summed by role (fused Euler and fast
    discrete-gradient paths for logcosh / quadratic, the generic ones for the MLP)."""
    ctrl = shared("star5", ham, seed=1, scale=None if ham == "mlp" else 1.0)
    ref = unshared(ctrl)
    xi, y = random_signals(ctrl, seed=1, batch=(3,), scale=2.0)
    torch.testing.assert_close(ctrl.alpha(), ref.alpha(), rtol=1e-13, atol=0)
    torch.testing.assert_close(ctrl.hamiltonian(xi), ref.hamiltonian(xi), rtol=1e-13, atol=1e-13)
    for a, b in zip(ctrl.dynamics(xi, y), ref.dynamics(xi, y), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    gen = torch.Generator().manual_seed(0)
    w = torch.randn(xi.shape, generator=gen, dtype=F64)
    grads = []
    for c in (ctrl, ref):
        xi1, u = c.step(xi, y, 0.3, method=method)
        ((w * xi1).sum() + (u * u).sum()).backward()
        grads.append((xi1, u))
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    want = shared_grads(ctrl, ref)
    for name, p in ctrl.named_parameters():
        torch.testing.assert_close(p.grad, want[name], rtol=1e-9, atol=1e-10, msg=name)


@pytest.mark.parametrize(("ham", "n", "dt"), [("logcosh_amplitude", 2, 1.0), ("quadratic", 2, 0.5)])
def test_fast_discrete_gradient_step_equals_the_reference_solver(ham, n, dt):
    ctrl = shared("er8", ham, seed=4, scale=1.0, state_dim=n, input_dim=2)
    assert dg_kind(ctrl) is not None
    xi, y = random_signals(ctrl, seed=4, batch=(3,), scale=2.0)
    params = list(ctrl.parameters())

    def run(step):
        xx, yy = xi.clone().requires_grad_(True), y.clone().requires_grad_(True)
        xi1, u, info = step(ctrl, xx, yy, dt, ctrl.structure(), tol=1e-12)
        loss = (xi1.sin()).sum() + (u * u).sum()
        return xi1, u, info, torch.autograd.grad(loss, [xx, yy, *params])

    fast, ref = run(discrete_gradient_step), run(reference_step)
    assert fast[2]["converged"] and ref[2]["converged"]
    torch.testing.assert_close(fast[0], ref[0], rtol=0, atol=1e-10)
    torch.testing.assert_close(fast[1], ref[1], rtol=0, atol=1e-10)
    for a, b in zip(fast[3], ref[3], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize("method", METHODS)
def test_in_place_changes_of_the_shared_weights_are_seen(method):
    """The Hamiltonian's views read the shared storage: a structure reused after an in-place change
    of K, b or the amplitude gives the new step (the discrete-gradient constants cached on it are
    keyed on the version counters), and a change of G, J or Lambda is seen by a new structure."""
    ctrl = shared("cycle6", "logcosh_amplitude", seed=2, scale=1.0)
    xi, y = random_signals(ctrl, seed=2, batch=(2,))
    with torch.no_grad():
        s = ctrl.structure()
        before = ctrl.step(xi, y, 0.4, method=method, structure=s)
        ctrl.H_shared.K.mul_(1.5)
        ctrl.H_shared.b.add_(0.3)
        ctrl.H_shared.log_amplitude.add_(0.2)
        after = ctrl.step(xi, y, 0.4, method=method, structure=s)
        want = unshared(ctrl).step(xi, y, 0.4, method=method)
        assert not torch.allclose(before[1], after[1])
        for a, b in zip(after, want, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
        if method == "discrete_gradient":
            dg = [key for key in s.cache if key[0] == "dg"]
            assert len(dg) == 2  # one entry per parameter version
        ctrl.G_nb.mul_(-2.0)
        ctrl.A_shared.add_(0.5)
        ctrl.d_shared.sub_(0.5)
        again = ctrl.step(xi, y, 0.4, method=method)  # a new structure
        want = unshared(ctrl).step(xi, y, 0.4, method=method)
        for a, b in zip(again, want, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_views_follow_conversions_copies_and_grad_mode():
    ctrl = Shared(nx.cycle_graph(5), hamiltonian_kwargs={"bias": True}, seed=3)
    xi = torch.randn(2, 5, 2)
    with torch.no_grad():
        ctrl.H  # views made without autograd must not be reused with it  # noqa: B018
    ctrl.hamiltonian(xi).sum().backward()
    assert ctrl.H_shared.K.grad is not None and ctrl.H_shared.K.grad.abs().sum() > 0
    twin = copy.deepcopy(ctrl)
    y = torch.randn(2, 5, 1)
    torch.testing.assert_close(twin.step(xi, y, 0.1), ctrl.step(xi, y, 0.1), rtol=0, atol=0)
    ctrl.double()
    assert ctrl.H.K.dtype == F64 and ctrl.G.dtype == F64 and ctrl.alpha().dtype == F64
    out = ctrl.step(xi.double(), y.double(), 0.1, method="discrete_gradient")
    assert out[0].dtype == F64


# --------------------------------------------------------------------------- Theorem 2
@pytest.mark.parametrize("ham", HAMS)
@pytest.mark.parametrize("scale", [1.0, 10.0])
@pytest.mark.parametrize("graph", ["er8", "star5"])
def test_pointwise_dissipation(ham, scale, graph):
    for seed in range(3):
        ctrl = shared(graph, ham, seed=seed, scale=scale)
        xi, y = random_signals(ctrl, seed=seed, batch=(64,), scale=3.0)
        xi_dot, u = ctrl.dynamics(xi, y)
        dh = ctrl.grad_hamiltonian(xi)
        power = (dh * xi_dot).sum((-1, -2))
        supply = (u * y).sum((-1, -2)) - ctrl.epsilon * (u * u).sum((-1, -2))
        r = torch.exp(ctrl.d) + ctrl.alpha()
        balance = -(r * dh * dh).sum((-1, -2)) + (u * y).sum((-1, -2))
        torch.testing.assert_close(power, balance, rtol=1e-9, atol=1e-9)
        tol = 1e-9 * (1 + power.abs() + supply.abs())
        assert torch.all(power <= supply + tol), (power - supply).max()


@pytest.mark.parametrize("bound", ["collatz", "schur", "exact"])
@pytest.mark.parametrize("graph", ["star5", "er8", "complete4"])
def test_alpha_from_the_actual_expanded_g(bound, graph):
    """alpha >= epsilon lambda_max(G G^T) of the expanded G, and below the graph-free value
    epsilon (|G_self|_F + |G_nb|_F)^2 up to the bound's looseness (exact: at most that)."""
    ctrl = shared(graph, "logcosh", seed=5, scale=2.0, alpha_bound=bound)
    dense = ctrl.matrices()["G"]
    exact = torch.linalg.eigvalsh(dense @ dense.T)[-1]
    alpha = ctrl.alpha()
    assert alpha >= ctrl.epsilon * exact * (1 - 1e-12)
    graph_free = (torch.linalg.norm(ctrl.G_self) + torch.linalg.norm(ctrl.G_nb)) ** 2
    if bound == "exact":
        assert alpha <= ctrl.epsilon * graph_free * (1 + 1e-12)


@pytest.mark.parametrize("ham", HAMS)
@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_integrated_l2_bound_random_inputs(ham, scale):
    ctrl = shared("cycle6", ham, seed=7, scale=scale)
    gen = torch.Generator().manual_seed(7)
    shape = (4, ctrl.n_agents, 1)
    xi0 = 2 * torch.randn(4, ctrl.n_agents, 2, generator=gen, dtype=F64)
    jac = torch.autograd.functional.jacobian(
        lambda a: ctrl.dynamics(a, torch.zeros(shape[1:], dtype=F64))[0], xi0[0]
    ).reshape(2 * ctrl.n_agents, -1)
    dt = 0.05 / max(float(torch.linalg.eigvals(jac).abs().max()), 1.0)
    pieces = [2 * torch.randn(shape, generator=gen, dtype=F64) for _ in range(5)]
    with torch.no_grad():
        ratio = _rollout_gain_ratio(ctrl, pieces, xi0, steps_per_piece=20, dt=dt)
    assert torch.all(ratio <= 1 + 1e-6), ratio
    assert torch.all(ratio > 0)


@pytest.mark.parametrize(("ham", "scale"), [("logcosh_amplitude", 1.0), ("quadratic", 10.0)])
@pytest.mark.parametrize("dt", [0.1, 1.0])
def test_discrete_dissipation_inequality(ham, scale, dt):
    for seed in range(2):
        ctrl = shared("er8", ham, seed=seed, scale=scale)
        xi, y = random_signals(ctrl, seed=seed, batch=(4,), scale=3.0)
        with torch.no_grad():
            xi1, u = ctrl.step(xi, y, dt, method="discrete_gradient")
            lhs = ctrl.hamiltonian(xi1) - ctrl.hamiltonian(xi)
            rhs = dt * ((u * y).sum((-1, -2)) - ctrl.epsilon * (u * u).sum((-1, -2)))
        assert ctrl.step_info["converged"], ctrl.step_info["max_residual"]
        tol = 1e-8 * (1 + ctrl.hamiltonian(xi).abs() + rhs.abs())
        assert torch.all(lhs <= rhs + tol), (lhs - rhs).max()


GAIN_CASES = [
    ("er8", "logcosh", 1.0, 0.85, "discrete_gradient", 0.5),
    ("star5", "quadratic", 10.0, 0.1, "discrete_gradient", 0.5),
    ("cycle6", "logcosh", 10.0, 0.85, "discrete_gradient", 1.0),
    ("er8", "logcosh", 1.0, 0.85, "euler", 0.01),
    ("star5", "quadratic", 1.0, 0.1, "euler", 0.002),
]


@pytest.mark.parametrize(("graph", "ham", "scale", "epsilon", "method", "dt"), GAIN_CASES)
def test_gain_tool_stays_below_one_over_epsilon(graph, ham, scale, epsilon, method, dt):
    """l2_gain's best ratio from xi = 0 (H without bias: no storage to release) <= 1/epsilon:
    exactly (to the solver) for the discrete-gradient step, within 1% for Euler at small dt."""
    ctrl = no_bias(graph, ham, seed=3, scale=scale, epsilon=epsilon)
    est = l2_gain(ctrl, 12, dt, amplitude=1.0, method=method, restarts=2, iterations=8, seed=1)
    assert est.storage_drop <= 1e-9
    slack = 1e-6 if method == "discrete_gradient" else 1e-2
    print(f"{graph} {ham} x{scale} eps={epsilon} {method}: ratio * eps = {est.ratio * epsilon:.4f}")
    assert 0 < est.ratio <= ctrl.l2_gain_bound * (1 + slack), est.ratio


# --------------------------------------------------------------------------- locality
@pytest.mark.parametrize("method", ["dynamics", *METHODS])
def test_locality(method):
    """Perturbing a non-neighbour's y_k leaves agent i's state derivative (or next state) exactly
    unchanged; a neighbour's changes it. u_i depends on the states of N_c(i) only."""
    ctrl = shared("er8", "logcosh_amplitude", seed=6, scale=1.0)
    pattern = ctrl.pattern.numpy()
    xi, y = random_signals(ctrl, seed=6, batch=(1,))

    def state_part(yy):
        with torch.no_grad():
            if method == "dynamics":
                return ctrl.dynamics(xi, yy)[0]
            return ctrl.step(xi, yy, 0.5, method=method, tol=1e-13)[0]

    base = state_part(y)
    for k in range(ctrl.n_agents):
        yk = y.clone()
        yk[:, k] += 1.0
        moved = (state_part(yk) - base).abs().amax((0, 2))
        for i in range(ctrl.n_agents):
            if pattern[i, k]:
                assert moved[i] > 1e-8, (i, k)
            else:
                assert moved[i] == 0, (i, k)
    grad = ctrl.grad_hamiltonian(xi)
    for j in range(ctrl.n_agents):
        g2 = grad.clone()
        g2[:, j] += 1.0
        change = (ctrl.output(g2) - ctrl.output(grad)).abs().amax((0, 2))
        assert torch.equal(change > 0, torch.as_tensor(pattern[:, j]))


# --------------------------------------------------------------------------- transfer
@pytest.mark.slow
def test_the_same_weights_on_graphs_of_other_sizes_and_topologies():
    ctrl = no_bias("er8", "logcosh", seed=8, scale=3.0)
    others = [ctrl.on_graph(nx.cycle_graph(5)), ctrl.on_graph(nx.barabasi_albert_graph(40, 2, 1))]
    for other in [ctrl, *others]:
        for (name, p), q in zip(other.named_parameters(), ctrl.parameters(), strict=True):
            assert torch.equal(p, q) and (p is not q or other is ctrl), name
        dense = other.matrices()["G"]
        exact = torch.linalg.eigvalsh(dense @ dense.T)[-1]
        assert other.alpha() >= other.epsilon * exact  # alpha from its own graph
        xi, y = random_signals(other, seed=8, batch=(16,), scale=3.0)
        xi_dot, u = other.dynamics(xi, y)
        power = (other.grad_hamiltonian(xi) * xi_dot).sum((-1, -2))
        supply = (u * y).sum((-1, -2)) - other.epsilon * (u * u).sum((-1, -2))
        assert torch.all(power <= supply + 1e-9 * (1 + supply.abs()))
        est = l2_gain(other, 8, 0.5, method="discrete_gradient", restarts=2, iterations=6)
        assert 0 < est.ratio <= other.l2_gain_bound * (1 + 1e-6), est.ratio
    assert others[1].n_agents == 40 and others[0].n_agents == 5
    with torch.no_grad():
        ctrl.G_nb.add_(1.0)
    assert not torch.equal(others[0].G_nb, ctrl.G_nb)  # a copy
    tied = ctrl.on_graph(nx.path_graph(3), share=True)
    with torch.no_grad():
        ctrl.H_shared.K.mul_(2.0)
    assert tied.H_shared.K is ctrl.H_shared.K and tied.G_self is ctrl.G_self
    torch.testing.assert_close(tied.H.K[2], ctrl.H_shared.K[0])


@pytest.mark.parametrize("ham", HAMS)
@pytest.mark.parametrize("method", METHODS)
def test_gradients_reach_every_shared_parameter_through_closed_loop(ham, method):
    graph = make_graph("watts_strogatz", 8, seed=1, k=4, p=0.3)
    edges = edge_list(graph, dtype=F64)
    name, hk = hamiltonian_args(ham)
    ctrl = Shared(graph, hamiltonian=name, hamiltonian_kwargs=hk, seed=0, dtype=F64)
    gen = torch.Generator().manual_seed(0)
    theta = 0.5 * torch.randn(2, 8, generator=gen, dtype=F64)
    x = 0.3 * torch.randn(2, 8, generator=gen, dtype=F64)
    xi = ctrl.initial_state((2,))
    s = ctrl.structure()
    loss = 0.0
    for _ in range(5):
        xi, u = ctrl.step(xi, x[..., None], 0.1, method=method, structure=s)
        theta, x = plant_step("second_order", theta, x, plant_gain(u), None, edges, 2.0 / 8, 0.1)
        loss = loss + stage_cost(x, plant_gain(u), edges, beta=0.1).sum()
    loss.backward()
    for pname, p in ctrl.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), pname
        assert p.grad.abs().sum() > 0, pname


@pytest.mark.parametrize("method", METHODS)
def test_torchrl_rollout_trains_the_shared_weights(method):
    """PHPolicy runs it as it runs the parent, and the rollout's gradient reaches every weight."""
    from test_ph_torchrl import N as N_ENV
    from test_ph_torchrl import StandIn
    from torchrl.envs import TransformedEnv

    from ph_policy.torchrl import PHPolicy

    pol = Shared(nx.cycle_graph(N_ENV), seed=0, hamiltonian_kwargs={"bias": True})
    module = PHPolicy(pol, dt=0.1, method=method)
    base = StandIn()
    env = TransformedEnv(base, module.make_tensordict_primer(base))
    td = env.rollout(5, module)
    td["next", "agents", "reward"].sum().backward()
    for name, p in pol.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name
    xi = pol.initial_state((td.batch_size[0],))
    for k in range(5):  # the rollout is the controller stepped by hand
        xi, u = pol.step(xi, td["agents", "observation"][:, k, :, :1], 0.1, method=method)
        torch.testing.assert_close(u, td["agents", "ph_output"][:, k])


# --------------------------------------------------------------------------- files and errors
@pytest.mark.parametrize(
    "kwargs",
    [
        {"hamiltonian_kwargs": {"bias": True, "amplitude": 2.0}},
        {"hamiltonian": "mlp", "hamiltonian_kwargs": {"hidden": 5}, "dtype": F64, "epsilon": 0.5},
    ],
)
def test_save_load_round_trip(kwargs, tmp_path):
    graph = nx.watts_strogatz_graph(7, 4, 0.3, seed=1)
    ctrl = Shared(graph, seed=1, alpha_bound="schur", **kwargs)
    with torch.no_grad():
        for p in ctrl.parameters():
            p.add_(0.1)
    loaded = load_policy(save_policy(ctrl, tmp_path / "shared.pt"))
    assert type(loaded) is Shared and torch.equal(loaded.pattern, ctrl.pattern)
    assert loaded.constructor_args().keys() == ctrl.constructor_args().keys()
    ref, got = ctrl.state_dict(), loaded.state_dict()
    assert ref.keys() == got.keys() and all(torch.equal(ref[k], got[k]) for k in ref)
    gen = torch.Generator().manual_seed(0)
    xi = torch.randn(3, 7, 2, generator=gen, dtype=F64).to(ctrl.G_self.dtype)
    y = torch.randn(3, 7, 1, generator=gen, dtype=F64).to(ctrl.G_self.dtype)
    for method in METHODS:
        for a, b in zip(
            ctrl.step(xi, y, 0.5, method), loaded.step(xi, y, 0.5, method), strict=True
        ):
            assert torch.equal(a, b), method
    moved = loaded.on_graph(nx.cycle_graph(11))  # and it runs on another graph
    assert moved.step(moved.initial_state((2,)), torch.ones(2, 11, 1, dtype=y.dtype), 0.1)[
        1
    ].shape == (
        2,
        11,
        1,
    )


def test_bad_inputs_fail_clearly():
    with pytest.raises(ValueError, match="no links") as err:
        Shared(nx.empty_graph(5))
    assert "\n" not in str(err.value)
    ctrl = Shared(nx.cycle_graph(4))
    with pytest.raises(ValueError, match="no links"):
        ctrl.on_graph(nx.empty_graph(3))
    with pytest.raises(ValueError, match=r"y must have shape \(2, 4, 1\)") as err:
        ctrl.step(torch.zeros(2, 4, 2), torch.zeros(2, 5, 1), 0.1)
    assert "\n" not in str(err.value)
    with pytest.raises(TypeError, match="decentralised"):
        Shared(nx.cycle_graph(4), decentralised=True)
    with pytest.raises(KeyError, match="already exists"):
        ctrl.G = torch.nn.Parameter(torch.zeros(12, 2, 1))  # G is a view of the shared blocks

"""The common closed-loop interface of every policy, and the baselines' locality and seeding."""

import networkx as nx
import numpy as np
import pytest
import torch

from ph_policy import (
    CentralisedMLP,
    ConstantGain,
    DecayingGain,
    DistributedGRU,
    DistributedMLP,
    PortHamiltonianController,
    ZeroGain,
    plant_gain,
)
from ph_policy.baselines import neighbourhood_table

N = 7
GRAPH = nx.cycle_graph(N)  # every agent has 2 neighbours: easy to check locality


def make(kind, dtype=torch.float64, seed=0):
    if kind == "ph":
        return PortHamiltonianController(GRAPH, seed=seed, dtype=dtype)
    if kind == "central":
        return CentralisedMLP(N, hidden=16, seed=seed, dtype=dtype)
    if kind == "dmlp_shared":
        return DistributedMLP(GRAPH, share_params=True, hidden=8, seed=seed, dtype=dtype)
    if kind == "dmlp":
        return DistributedMLP(GRAPH, share_params=False, hidden=8, seed=seed, dtype=dtype)
    if kind == "gru":
        return DistributedGRU(GRAPH, hidden=5, seed=seed, dtype=dtype)
    raise AssertionError(kind)


KINDS = ["ph", "central", "dmlp_shared", "dmlp", "gru"]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("batch", [(), (3,), (2, 2)])
def test_interface_shapes(kind, batch):
    pol = make(kind)
    assert pol.n_agents == N and pol.input_dim == 1
    s = pol.initial_state(batch)
    assert s.shape == (*batch, N, pol.state_dim) and s.dtype == torch.float64
    y = torch.randn(*batch, N, 1, dtype=torch.float64)
    s1, u = pol.step(s, y, 0.1, structure=pol.structure())
    assert s1.shape == s.shape and u.shape == y.shape
    assert plant_gain(u).shape == (*batch, N)
    if kind == "gru":
        with pytest.raises(NotImplementedError, match="discrete-time only"):
            pol.dynamics(s, y)
    else:
        sd, u2 = pol.dynamics(s, y)
        assert sd.shape == s.shape
        # the explicit steps output the continuous-time output at the start of the step (the
        # pH controller's own step, the discrete gradient, outputs G^T gbar(xi_k, xi_{k+1}))
        for method in ("euler", "rk4"):
            torch.testing.assert_close(u2, pol.step(s, y, 0.1, method=method)[1])


@pytest.mark.parametrize("kind", KINDS[1:])
def test_seeded_and_global_rng_untouched(kind):
    state = torch.random.get_rng_state()
    a, b, c = make(kind, seed=4), make(kind, seed=4), make(kind, seed=5)
    pa, pb, pc = (torch.cat([p.flatten() for p in m.parameters()]) for m in (a, b, c))
    assert torch.equal(pa, pb) and not torch.equal(pa, pc)
    # constructors draw from the global RNG internally but the law we use does not depend on it
    torch.manual_seed(123)
    d = make(kind, seed=4)
    assert torch.equal(pa, torch.cat([p.flatten() for p in d.parameters()]))
    torch.random.set_rng_state(state)


def test_neighbourhood_table_self_first():
    index, mask = neighbourhood_table(nx.star_graph(3))  # hub 0, leaves 1..3
    assert index.shape == (4, 4)
    np.testing.assert_array_equal(index[0], [0, 1, 2, 3])
    np.testing.assert_array_equal(index[2], [2, 0, 2, 2])
    np.testing.assert_array_equal(mask[2], [True, True, False, False])


@pytest.mark.parametrize(
    "graph",
    [
        nx.watts_strogatz_graph(30, 4, 0.3, seed=1),
        nx.erdos_renyi_graph(25, 0.2, seed=2),
        nx.star_graph(6),
        nx.complete_graph(5),
    ],
    ids=["watts_strogatz", "erdos_renyi", "star", "complete"],
)
@pytest.mark.parametrize("as_array", [False, True])
def test_neighbourhood_table_lists_each_neighbourhood_self_first(graph, as_array):
    # The table is built from the sparse links; row i must be i, then exactly the neighbours of i
    # of the dense pattern in ascending order, padded with i, at the default and a larger width.
    dense = nx.to_numpy_array(graph, nodelist=sorted(graph.nodes)) != 0
    adjacency = dense.astype(float) if as_array else graph
    need = 1 + int(dense.sum(1).max())
    for width in (None, need + 2):
        index, mask = neighbourhood_table(adjacency, width)
        assert index.shape == mask.shape == (len(dense), need if width is None else width)
        for i, links in enumerate(dense):
            real = [i, *np.flatnonzero(links)]
            np.testing.assert_array_equal(index[i, : len(real)], real)
            assert mask[i, : len(real)].all() and not mask[i, len(real) :].any()
            assert (index[i, len(real) :] == i).all()
    with pytest.raises(ValueError, match="neighbours"):
        neighbourhood_table(adjacency, need - 1)


@pytest.mark.parametrize("kind", ["dmlp_shared", "dmlp", "gru"])
def test_distributed_locality(kind):
    pol = make(kind)
    s = 0.3 * torch.randn(N, pol.state_dim, dtype=torch.float64)
    y = torch.randn(N, 1, dtype=torch.float64)
    jac = torch.autograd.functional.jacobian(lambda yy: pol.step(s, yy, 0.1)[1], y)
    jac = jac.reshape(N, N).abs()
    adj = nx.to_numpy_array(GRAPH) + np.eye(N)
    outside = torch.as_tensor(adj == 0)
    assert torch.all(jac[outside] == 0)
    assert torch.all(jac[~outside] > 0)  # every neighbour actually enters


def test_centralised_is_dense():
    pol = make("central")
    y = torch.randn(N, 1, dtype=torch.float64)
    jac = torch.autograd.functional.jacobian(
        lambda yy: pol.step(pol.initial_state(), yy, 0.1)[1], y
    )
    assert torch.all(jac.reshape(N, N) != 0)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
@pytest.mark.parametrize("kind", KINDS)
def test_bad_dt(kind, bad):
    pol = make(kind)
    with pytest.raises(ValueError, match="dt"):
        pol.step(pol.initial_state(), torch.zeros(N, 1, dtype=torch.float64), bad)


@pytest.mark.parametrize("kind", KINDS)
def test_bad_shapes(kind):
    pol = make(kind)
    with pytest.raises(ValueError, match="shape"):
        pol.step(pol.initial_state(), torch.zeros(N + 1, 1, dtype=torch.float64), 0.1)
    with pytest.raises(ValueError, match="shape"):
        pol.step(pol.initial_state((2,)), torch.zeros(3, N, 1, dtype=torch.float64), 0.1)


def test_bad_constructor_args():
    with pytest.raises(ValueError, match="symmetric"):
        DistributedMLP(np.triu(np.ones((3, 3))))
    with pytest.raises(ValueError, match="hidden"):
        DistributedGRU(GRAPH, hidden=0)
    with pytest.raises(ValueError, match="n_agents"):
        CentralisedMLP(0)


@pytest.mark.parametrize(
    "pol, gain", [(ConstantGain(N, gain=2.5), 2.5), (ZeroGain(N), 0.0)], ids=["const", "zero"]
)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_reference_policies_interface(pol, gain, dtype):
    assert pol.gain == gain and pol.state_dim == 0 and pol.input_dim == 1
    assert pol.structure() is None and list(pol.parameters()) == []
    assert pol.initial_state((3,)).shape == (3, N, 0)
    s = pol.initial_state((3,), dtype=dtype)
    assert s.dtype == dtype
    y = torch.randn(3, N, 1, dtype=dtype)
    s1, u = pol.step(s, y, 0.1)
    assert s1.shape == s.shape and u.dtype == dtype
    assert torch.all(u == -gain)
    assert torch.all(plant_gain(u) == gain)  # the plant receives the gain
    sd, u2 = pol.dynamics(s, y, pol.structure())  # continuous-time rollouts work too
    assert sd.shape == s.shape and torch.equal(u2, u)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_decaying_gain_is_an_open_loop_schedule(dtype):
    """u_k = -a exp(-k dt / tau) at every agent whatever y; tau = inf is the constant gain."""
    import math

    pol = DecayingGain(N, gain=4.0, tau=0.8)
    assert pol.state_dim == 1 and list(pol.parameters()) == []
    gen = torch.Generator().manual_seed(0)
    dt, s, s_other = (
        0.25,
        pol.initial_state((3,), dtype=dtype),
        pol.initial_state((3,), dtype=dtype),
    )
    for k in range(6):
        y = torch.randn(3, N, 1, generator=gen, dtype=torch.float64).to(dtype)
        s, u = pol.step(s, y, dt)
        s_other, u_other = pol.step(s_other, 100 * y, dt)
        assert u.dtype == dtype and torch.equal(u, u_other)  # no feedback
        want = torch.full_like(u, -4.0 * math.exp(-k * dt / 0.8))
        torch.testing.assert_close(u, want)
    assert s.shape == (3, N, 1) and torch.allclose(s, torch.full_like(s, 6 * dt))
    sd, u_c = pol.dynamics(s, y)
    assert torch.equal(sd, torch.ones_like(s))
    torch.testing.assert_close(u_c, torch.full_like(u_c, -4.0 * math.exp(-6 * dt / 0.8)))
    const, flat = ConstantGain(N, gain=4.0), DecayingGain(N, gain=4.0, tau=math.inf)
    s = flat.initial_state((2,), dtype=dtype)
    for _ in range(3):
        s, u = flat.step(s, y[:2], dt)
        assert torch.equal(u, const.step(torch.zeros(2, N, 0, dtype=dtype), y[:2], dt)[1])
    for bad in (0.0, -1.0, float("nan"), "1", True):
        with pytest.raises(ValueError, match="tau"):
            DecayingGain(N, gain=1.0, tau=bad)
    with pytest.raises(ValueError, match="gain"):
        DecayingGain(N, gain=float("nan"))


def test_reference_policies_bad_input():
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="n_agents"):
            ConstantGain(bad)
    for bad in (float("nan"), float("inf"), "1", None):
        with pytest.raises(ValueError, match="gain"):
            ConstantGain(N, gain=bad)
    with pytest.raises(ValueError, match="shape"):
        ConstantGain(N).step(torch.zeros(N + 1, 0), torch.zeros(N + 1, 1), 0.1)
    with pytest.raises(ValueError, match="dt"):
        ZeroGain(N).step(torch.zeros(N, 0), torch.zeros(N, 1), 0.0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_reference_policies_inside_phpolicy(dtype):
    from tensordict.nn import InteractionType, set_interaction_type
    from torchrl.envs import InitTracker, TransformedEnv

    from kuramoto_env.torchrl import KuramotoTorchEnv
    from ph_policy.torchrl import PHPolicy, make_probabilistic_actor

    base = KuramotoTorchEnv(
        num_envs=2, n_agents=4, topology="complete", seed=0, max_steps=5, dtype=dtype
    )
    for pol, gain in ((ConstantGain(4, gain=1.5), 1.5), (ZeroGain(4), 0.0)):
        module = PHPolicy(pol, dt=base.config.dt)
        env = TransformedEnv(base, InitTracker())
        env.append_transform(module.make_tensordict_primer(base))
        td = env.rollout(5, module)
        assert td["agents", "action"].dtype == dtype
        assert torch.all(td["agents", "action"] == gain)
        assert td["agents", "ph_state"].shape == (2, 5, 4, 0)
        for spec in (env.action_spec, None):  # no parameters: the dtype from the spec or loc
            actor = make_probabilistic_actor(module, spec=spec)
            with set_interaction_type(InteractionType.RANDOM):
                noisy = env.rollout(5, actor)
            assert torch.all(noisy["agents", "loc"] == gain)
            assert noisy["agents", "action"].dtype == dtype
            assert noisy["agents", "action_log_prob"].dtype == dtype

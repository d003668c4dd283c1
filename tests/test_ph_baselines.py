"""The common closed-loop interface of every policy, and the baselines' locality and seeding."""

import networkx as nx
import numpy as np
import pytest
import torch

from ph_policy import (
    CentralisedMLP,
    DistributedGRU,
    DistributedMLP,
    PortHamiltonianController,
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
        # the sampled-data step outputs the continuous-time output at the start of the step
        torch.testing.assert_close(u2, u)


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

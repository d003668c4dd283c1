"""The lossy swing plant: the transfer conductances' term is the reduced network's AC power, it
keeps the operating point, and it runs on the generic closed loop only."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import ph_policy
from experiments.grid.common import GridStudy
from kuramoto_env.graphs import edge_list
from kuramoto_env.physics import TransferConductances, swing_rhs
from kuramoto_env.plant import Plant
from kuramoto_env.power_grid import grid_from_pandapower, load_grid, transfer_conductances
from train.closed_loop import choose_backend, closed_loop_rollout

F64 = torch.float64


def _rhs(grid, theta, losses):
    edges = edge_list(grid.graph(), dtype=F64)
    zeros = torch.zeros_like(theta)
    power = torch.as_tensor(np.array(grid.power))
    m, d = torch.as_tensor(np.array(grid.inertia)), torch.as_tensor(np.array(grid.damping))
    if losses:
        loss = transfer_conductances(grid, edges)
        return swing_rhs(theta, zeros, zeros, power, edges, m, d, 1.0, None, loss)[1] * m
    return swing_rhs(theta, zeros, zeros, power, edges, m, d)[1] * m


@pytest.mark.parametrize("case", ["case39", "case118"])
def test_the_operating_point_stays_an_equilibrium(case):
    grid = load_grid(case)
    star = torch.as_tensor(np.array(grid.theta_star))[None]
    assert float(_rhs(grid, star, True).abs().max()) < 1e-12
    # and away from it the term is there, of the size of the conductances
    theta = star + 0.3 * torch.randn(4, grid.n_nodes, generator=torch.Generator().manual_seed(0))
    assert float((_rhs(grid, theta, True) - _rhs(grid, theta, False)).abs().max()) > 1e-3


def test_zero_conductances_are_the_lossless_plant_bit_for_bit():
    grid = load_grid("case39")
    edges = edge_list(grid.graph(), dtype=F64)
    theta = torch.randn(3, grid.n_nodes, generator=torch.Generator().manual_seed(1), dtype=F64)
    x, u = torch.randn_like(theta), torch.randn_like(theta)
    power = torch.as_tensor(np.array(grid.power))
    m, d = torch.as_tensor(np.array(grid.inertia)), torch.as_tensor(np.array(grid.damping))
    none = TransferConductances(torch.zeros(edges.n_edges, dtype=F64), torch.ones(edges.n_edges))
    a = swing_rhs(theta, x, u, power, edges, m, d, 1.0, None, none)[1]
    assert torch.equal(a, swing_rhs(theta, x, u, power, edges, m, d)[1])


@pytest.mark.slow
@pytest.mark.parametrize("case", ["case9", "case39"])
def test_the_lossy_term_is_the_reduced_networks_ac_power(case):
    """``P_e,i(theta) - P_e,i(theta*)`` from ``Re(E_i conj(sum_j Y_ij E_j))`` with the reduced
    admittance matrix is what the lossy plant subtracts: the conductance sign and scale agree."""
    networks = pytest.importorskip("pandapower.networks")
    from kuramoto_env.power_grid import reduce_network

    net = getattr(networks, case)()
    grid = grid_from_pandapower(net, name=case)
    y_red = reduce_network(getattr(networks, case)(), 0.3, case)["y_red"]
    star = np.array(grid.theta_star)
    gen = np.random.default_rng(0)
    theta = star + 0.4 * gen.standard_normal((5, grid.n_nodes))

    def ac_power(th):
        e = grid.emf * np.exp(1j * th)
        return (e * np.conj(e @ y_red.T)).real

    expected = ac_power(theta) - ac_power(star)[None]
    # the plant's acceleration times M is -(P_e(theta) - P_e(theta*)) at x = u = 0
    got = -_rhs(grid, torch.as_tensor(theta), True).numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-11)
    lossless = -_rhs(grid, torch.as_tensor(theta), False).numpy()
    assert np.abs(lossless - expected).max() > 1e-3  # the lossless model does leave them out


def test_conductances_off_the_coupling_graph_and_other_plants_are_refused():
    grid = load_grid("case9")
    graph = grid.graph()
    graph.remove_edge(0, 1)
    with pytest.raises(ValueError, match="coupling graph does not join"):
        transfer_conductances(grid, edge_list(graph, dtype=F64))
    edges = edge_list(grid.graph(), dtype=F64)
    losses = transfer_conductances(grid, edges)
    with pytest.raises(ValueError, match="swing plant only"):
        Plant("second_order", edges, None, 1.0, losses=losses)


def test_the_lossy_loop_runs_generic_and_rests_at_the_operating_point():
    study = GridStudy.of("grid9-trip-v1")
    lossy = study.lossy_plant()
    droop = ph_policy.Droop.from_kappa(study.grid, 20.0)
    assert choose_backend(droop, lossy, "euler") == "generic"
    star = torch.as_tensor(np.array(study.grid.theta_star))[None].expand(2, -1)
    ro = closed_loop_rollout(droop, lossy, star, torch.zeros_like(star), study.dt, 20, record=True)
    assert float((ro.theta - star).abs().max()) < 1e-12
    # with the event, the lossy loop differs from the lossless one
    test = study.data.test
    a = study.metrics(droop, test, plant=lossy)["cost"]
    b = study.metrics(droop, test)["cost"]
    assert not torch.allclose(a, b)


@pytest.mark.slow
def test_the_tripped_plant_is_the_case_without_its_most_loaded_line():
    pytest.importorskip("pandapower.networks")
    study = GridStudy.of("grid9-trip-v1")
    plant, line = study.tripped_plant()
    assert line.startswith("line ")
    assert plant.n_agents == study.n_agents
    assert torch.equal(plant.inertia, study.data.plant.inertia)
    # the couplings changed, and the new operating point balances the new injections
    assert not torch.allclose(plant.edges.weight, study.data.plant.edges.weight)
    assert abs(float(plant.omega.sum())) < 1e-10

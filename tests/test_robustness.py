"""Stress scenarios (experiments.study.robustness): the stressed loop equals the trainer's loop without
stress, the closed-loop gain tool on a loop of known gain, Theorem 2 for perturbed weights, the
shared-weight baselines on another graph, and a tiny study end to end."""

import json

import networkx as nx
import numpy as np
import pytest
import torch
from conftest import tiny_study_task

from experiments.study import robustness as rob
from experiments.study.tasks import TEST_SEED, get_task
from ph_policy import (
    ConstantGain,
    DistributedGRU,
    DistributedMLP,
    PortHamiltonianController,
    ZeroGain,
    load_policy,
    save_policy,
)
from ph_policy.analysis import l2_gain
from train import direct
from train.direct import build_problem

pytestmark = pytest.mark.usefixtures("one_thread")


def _cfg(**changes):
    base = dict(n_agents=8, max_steps=6, dtype="float64", policy="distributed_mlp")
    base.update(changes)
    return get_task("paper-v1").config.replace(**base)


def test_stressed_rollout_without_stress_is_the_trainers_loop():
    cfg = _cfg()
    problem = build_problem(cfg, n_test=3, test_seed=TEST_SEED)
    policy = DistributedMLP(problem.comm_graph, seed=3, dtype=torch.float64)
    theta, x = rob.stressed_rollout(cfg, problem, policy, cfg.n_steps)
    ro = direct.rollout(cfg, problem, policy, problem.test, record=True)
    torch.testing.assert_close(theta, ro.theta, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(x, ro.x, rtol=1e-12, atol=1e-12)


def test_disturbance_and_measurement_noise_enter_where_documented():
    cfg = _cfg()
    problem = build_problem(cfg, n_test=2, test_seed=TEST_SEED)
    steps, dt = cfg.n_steps, cfg.env.dt
    # no coupling: x' = w exactly, so x_T - x_0 = dt sum_k w_k (forward Euler is exact here)
    w = torch.randn(steps, 2, 8, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    _, x = rob.stressed_rollout(cfg, problem, ZeroGain(8), steps, w=w)
    torch.testing.assert_close(x[-1] - x[0], dt * w.sum(0), rtol=1e-12, atol=1e-12)
    # a constant gain ignores y: measurement noise changes nothing
    ref = rob.stressed_rollout(cfg, problem, ConstantGain(8, 3.0), steps)
    noisy = rob.stressed_rollout(cfg, problem, ConstantGain(8, 3.0), steps, noise=10 * w)
    torch.testing.assert_close(noisy[1], ref[1], rtol=0, atol=0)
    # a feedback policy sees it
    pol = DistributedMLP(problem.comm_graph, seed=0, dtype=torch.float64)
    moved = rob.stressed_rollout(cfg, problem, pol, steps, noise=w)[1]
    assert not torch.allclose(moved, rob.stressed_rollout(cfg, problem, pol, steps)[1])


@pytest.mark.slow
def test_closed_loop_gain_of_the_uncoupled_loop_is_the_integrators_norm():
    # gain 0: x_{k+1} = x_k + dt w_k, output x - mean(x); for zero-mean w the map w -> y is the
    # lower-triangular dt matrix L applied per node, so the gain over T steps is ||L||_2.
    cfg = _cfg(max_steps=8)
    problem = build_problem(cfg, n_test=1, test_seed=TEST_SEED)
    loop = rob.kuramoto_loop(cfg, problem, ZeroGain(8))
    est = l2_gain(loop, 8, cfg.env.dt, restarts=3, iterations=200, lr=0.05, seed=1)
    exact = np.linalg.norm(cfg.env.dt * np.tril(np.ones((8, 8))), 2)
    assert est.ratio <= exact * (1 + 1e-9)
    assert est.ratio >= 0.98 * exact


def test_perturbed_ph_weights_keep_theorem_2_under_the_discrete_gradient_step():
    graph = nx.cycle_graph(6)
    pol = PortHamiltonianController(graph, epsilon=0.5, seed=0, dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    for scale in (0.3, 3.0):
        moved = rob.perturb_weights(pol, scale, gen)
        assert all(
            not torch.equal(a, b) for a, b in zip(pol.parameters(), moved.parameters(), strict=True)
        )
        est = l2_gain(moved, 8, 0.2, method="discrete_gradient", restarts=2, iterations=20)
        assert est.ratio * 0.5 <= 1 + 1e-6  # ratio <= 1 / epsilon for any weights


@pytest.mark.parametrize("cls", [DistributedMLP, DistributedGRU])
def test_shared_baselines_move_to_another_graph_and_stay_local(cls, tmp_path):
    source = nx.watts_strogatz_graph(12, 4, 0.3, seed=0)
    pol = cls(source, seed=2, dtype=torch.float64)
    target = nx.path_graph(5)
    moved = pol.on_graph(target)
    assert moved.n_agents == 5 and moved.neigh.width == pol.neigh.width
    for a, b in zip(pol.parameters(), moved.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    # u_0 depends on the neighbourhood {0, 1} of node 0 only
    y = torch.randn(1, 5, 1, dtype=torch.float64)
    state = moved.initial_state((1,))
    u = moved.step(state, y, 0.1)[1]
    y2 = y.clone()
    y2[0, 2:] += 5.0
    torch.testing.assert_close(moved.step(state, y2, 0.1)[1][0, 0], u[0, 0], rtol=0, atol=0)
    # the trained width survives a save and load
    save_policy(moved, tmp_path / "p.pt")
    back = load_policy(tmp_path / "p.pt")
    torch.testing.assert_close(back.step(state, y, 0.1)[1], u, rtol=0, atol=0)
    with pytest.raises(ValueError, match="neighbours"):
        pol.on_graph(nx.complete_graph(9))


def test_per_agent_mlp_refuses_to_move():
    pol = DistributedMLP(nx.cycle_graph(5), share_params=False)
    with pytest.raises(ValueError, match="per-agent"):
        pol.on_graph(nx.cycle_graph(6))


@pytest.fixture
def tiny(monkeypatch):
    task = tiny_study_task(
        monkeypatch,
        base="paper-v1",
        n_val=3,
        n_test=3,
        env={"n_agents": 9, "max_steps": 4},
        train={"n_train": 1, "epochs": 2, "hold_factor": 2},
        topologies=("watts_strogatz", "square_lattice"),
        seeds=(0,),
        gains=(0.0, 2.0),
    )
    monkeypatch.setattr(rob, "TRANSFER_SIZES", (16,))
    return task


@pytest.mark.slow
def test_tiny_study_end_to_end(tiny, tmp_path):
    runs, out, figs = tmp_path / "runs", tmp_path / "robustness.md", tmp_path / "figs"
    out.write_text("# Robustness\n\nprose kept\n")
    budget = rob.Budget(n_conditions=2, gain_restarts=1, gain_iterations=1, curve_level=0)
    paths = rob.write_robustness(
        runs, out, figs, task_name=tiny.name, topologies=("watts_strogatz",), budget=budget
    )
    assert all(p.exists() for p in paths)
    text = out.read_text()
    assert "prose kept" in text
    for block in ("setup", "io", "tables", "transfer", "figures"):
        assert f"<!-- BEGIN robustness tiny-v1 {block} -->" in text
    data = json.loads((runs / "robustness" / "tiny-v1" / "watts_strogatz.json").read_text())
    assert set(data) == {"ph", "distributed_mlp", "zero", "constant"}
    for row in data.values():
        assert set(rob.SCENARIOS) <= set(row)
        for scenario, levels in rob.SCENARIOS.items():
            for per_seed in row[scenario]:
                assert len(per_seed) == len(levels)
                for cell in per_seed:
                    assert 0.0 <= cell["diverged"] <= 1.0
                    assert 0.0 <= cell["r_frequency_min"] <= cell["r_frequency"] <= 1.0 + 1e-12
    # the pH controller's y -> u gain under the discrete-gradient step: <= 1 / epsilon
    ph = data["ph"]
    for cell in [ph["nominal"][0][0], *ph["weights"][0]]:
        assert cell["io_discrete_gradient"] <= 1 + 1e-6
    # transfer: the source graph, the other size and the other topology
    transfer = json.loads((runs / "robustness" / "tiny-v1" / "transfer.json").read_text())
    assert set(transfer) == {"watts_strogatz N=9", "watts_strogatz N=16", "square_lattice N=9"}
    assert all(len(v["shared_ph"]) == 1 for v in transfer.values())
    # cached: a second call reads the same numbers
    again = rob.write_robustness(
        runs, out, figs, task_name=tiny.name, topologies=("watts_strogatz",), budget=budget
    )
    assert again[0].read_text() == text


def test_unknown_topology_is_refused(tiny, tmp_path):
    with pytest.raises(ValueError, match="is not run on"):
        rob.write_robustness(tmp_path, tmp_path / "r.md", tmp_path, tiny.name, ("complete",))

"""Power grids: the loader (bundled reductions and pandapower), the config, the grid envs."""

import json

import gymnasium as gym
import networkx as nx
import numpy as np
import pettingzoo
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import kuramoto_env
from kuramoto_env import ConfigError, KuramotoConfig
from kuramoto_env.episode import EpisodeCore
from kuramoto_env.physics import electrical_power, swing_storage
from kuramoto_env.power_grid import GRID_CASES, GRID_PARAMS, grid_from_pandapower, load_grid
from kuramoto_env.problem import KuramotoProblem
from kuramoto_env.tasks import TASKS, get_task

F64 = torch.float64
GRID39 = get_task("grid39-v0").env  # the swing plant on case39 without an event


@pytest.mark.parametrize("case", list(GRID_CASES))
def test_bundled_model_invariants(case):
    grid = load_grid(case)
    n = GRID_CASES[case]
    k = grid.coupling
    assert grid.n_nodes == n and k.shape == (n, n)
    assert np.array_equal(k, k.T) and np.all(np.diag(k) == 0)
    assert np.all(k[~np.eye(n, dtype=bool)] > 0)  # the reduced network is complete
    g = grid.conductance
    assert np.array_equal(g, g.T) and np.all(np.diag(g) == 0)
    nz = k > 0
    assert np.isclose(np.abs(g[nz] / k[nz]).max(), grid.conductance_ratio, rtol=1e-12)
    assert np.all(grid.inertia > 0) and np.all(grid.damping > 0)
    # theta* is an exact equilibrium, the injections balance
    assert grid.equilibrium_residual() < 1e-12
    assert abs(grid.power.sum()) < 1e-10
    # locally stable: every |theta*_i - theta*_j| < pi/2, so the potential's Hessian (the
    # Laplacian of K_ij cos(theta*_ij)) is positive semidefinite with the shift as only null mode
    d = grid.theta_star[:, None] - grid.theta_star[None, :]
    assert np.abs(d).max() < np.pi / 2
    w = k * np.cos(d)
    hessian = np.diag(w.sum(1)) - w
    eig = np.linalg.eigvalsh(hessian)
    assert abs(eig[0]) < 1e-9 and eig[1] > 1e-6
    # the linearisation about (theta*, 0) has every eigenvalue but the shift's in the left half-plane
    minv = np.diag(1 / grid.inertia)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ hessian, -minv @ np.diag(grid.damping)]])
    re = np.sort(np.linalg.eigvals(a).real)
    assert re[-1] < 1e-9 and re[-2] < -1e-4
    # H and d on the machine rating: M / D = 2 H / d
    ratio = 2 * GRID_PARAMS["inertia_h"] / GRID_PARAMS["damping_d"]
    assert np.allclose(grid.inertia / grid.damping, ratio)


def test_loader_parameters_and_errors():
    base = load_grid("case39")
    heavy = load_grid("case39", inertia_h=10.0, damping_d=1.0)
    assert np.allclose(heavy.inertia, 2 * base.inertia) and np.allclose(
        heavy.damping, base.damping / 2
    )
    assert np.array_equal(heavy.coupling, base.coupling)
    assert load_grid("case39") is base  # cached, so read-only
    with pytest.raises(ValueError, match="read-only"):
        base.power[0] = 1.0
    sparse = base.comm_graph(0.5)
    assert nx.is_connected(sparse) and sparse.number_of_edges() < base.graph().number_of_edges()
    assert base.comm_graph().number_of_edges() == base.graph().number_of_edges() == 45
    with pytest.raises(ValueError, match="unknown grid 'case3'"):
        load_grid("case3")
    with pytest.raises(ValueError, match="unknown grid parameter"):
        load_grid("case39", inertia=3.0)
    with pytest.raises(ValueError, match="inertia_h must be a finite number > 0"):
        load_grid("case39", inertia_h=0.0)
    with pytest.raises(ValueError, match="source='pandapower'"):
        load_grid("case39", source="bundled", xd_prime=0.2)
    with pytest.raises(ValueError, match="source must be"):
        load_grid("case39", source="disk")


@pytest.mark.slow
def test_bundled_reduction_equals_pandapower():
    """The shipped reduction of case9 is pandapower's power flow reduced now (needs pandapower)."""
    networks = pytest.importorskip("pandapower.networks")
    net = networks.case9()
    fresh = grid_from_pandapower(net, name="case9")
    bundled = load_grid("case9", source="bundled")
    keys = ("coupling", "conductance", "theta_star", "power", "inertia", "damping", "emf")
    for key in (*keys, "machine_power"):
        assert np.allclose(getattr(fresh, key), getattr(bundled, key), rtol=1e-9, atol=1e-12), key
    assert np.array_equal(fresh.gen_bus, bundled.gen_bus)
    # case9's machines at buses 0, 1, 2 (pandapower's indices): 71.6 (slack), 163, 85 MW
    assert list(fresh.gen_bus) == [0, 1, 2]
    assert np.allclose(fresh.machine_power[1:], [1.63, 0.85])
    # a larger x'_d weakens every coupling (a longer path through the machine reactances)
    weak = grid_from_pandapower(net, xd_prime=0.6)
    assert np.all(weak.coupling[~np.eye(3, dtype=bool)] < fresh.coupling[~np.eye(3, dtype=bool)])
    assert weak.equilibrium_residual() < 1e-12


def test_config_checks():
    cfg = KuramotoConfig(plant="swing", grid="case39", cost_on="deviation")
    assert cfg.n_agents == 10
    assert KuramotoConfig.from_json(json.loads(json.dumps(cfg.to_json()))) == cfg
    assert KuramotoConfig(plant="swing", grid="case39", cost_on="deviation", n_agents=10) == cfg
    bad = {
        "needs a grid": dict(plant="swing", cost_on="deviation"),
        "needs plant='swing'": dict(grid="case39"),
        "grid must be None or one of": dict(plant="swing", grid="case30", cost_on="deviation"),
        "has 10 generator buses": dict(
            plant="swing", grid="case39", cost_on="deviation", n_agents=9
        ),
        "set topology='complete'": dict(
            plant="swing", grid="case39", cost_on="deviation", topology="erdos_renyi"
        ),
        "cost_on='deviation'": dict(plant="swing", grid="case39"),
        "grid_params: unknown grid parameter": dict(
            plant="swing", grid="case39", cost_on="deviation", grid_params={"H": 3}
        ),
        "grid_params needs a grid": dict(grid_params={"inertia_h": 3.0}),
    }
    for message, kwargs in bad.items():
        with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
            KuramotoConfig(**kwargs)


def test_network_constants_and_the_operating_point_at_rest():
    net = KuramotoProblem(GRID39, dtype="float64")
    grid = net.grid
    assert net.n_agents == 10 and net.edges.n_edges == 90
    core = EpisodeCore(net)
    core.reset(options={"theta": grid.theta_star, "x": np.zeros(10)})
    assert torch.allclose(core.omega, torch.tensor(grid.power))  # omega carries P
    assert float(core.coupling) == 1.0
    for _ in range(20):
        out = core.step(torch.zeros(10, dtype=F64))
    assert float((out.theta - net.theta_star).abs().max()) < 1e-12
    assert float(out.x.abs().max()) < 1e-12 and float(out.reward.abs().max()) < 1e-20
    # the coupling graph's edge weights are K_ij and the physics' power balance holds at theta*
    assert torch.allclose(electrical_power(net.theta_star, net.edges), torch.tensor(grid.power))
    # initial conditions are drawn around theta*
    core.reset(seed=3)
    assert float((core.theta - net.theta_star).abs().max()) < 10 * GRID39.theta_scale


def test_droop_makes_the_storage_decrease_along_env_trajectories():
    """u = -k y with k > 0 on the swing plant: dS/dt = -y^T (D + k) y <= 0 (RK4, small dt)."""
    net = KuramotoProblem(GRID39, dtype="float64", dt=0.01)
    core = EpisodeCore(net, batch_shape=(8,))
    core.reset(seed=0)
    s_prev = swing_storage(core.theta, core.x, net.theta_star, net.edges, net.inertia)
    for _ in range(100):
        out = core.step(-2.0 * core.x)
        s = swing_storage(out.theta, out.x, net.theta_star, net.edges, net.inertia)
        assert bool((s <= s_prev + 1e-12).all())
        s_prev = s
    assert bool(
        (s < 0.5 * swing_storage(*_start(net), net.theta_star, net.edges, net.inertia)).all()
    )


def _start(net):
    core = EpisodeCore(net, batch_shape=(8,))
    core.reset(seed=0)
    return core.theta, core.x


def test_registered_ids_and_checkers():
    env = gym.make("kuramoto/grid9-v0")
    assert env.unwrapped.config.grid == "case9" and env.unwrapped.config.plant == "swing"
    check_env(env.unwrapped, skip_render_check=True)
    assert {t.env_id for t in TASKS.values()} <= set(gym.registry)
    par = pettingzoo.make("parallel", "kuramoto/grid39-v0")
    assert len(par.possible_agents) == 10
    with pytest.warns(UserWarning, match="ignored"):
        parallel_api_test(par, num_cycles=30)
    aec = pettingzoo.make("aec", "kuramoto/grid9-v0", max_steps=5)
    aec.reset(seed=0)
    for _agent in aec.agent_iter():
        _, _, term, trunc, _ = aec.last()
        aec.step(None if term or trunc else np.array([0.5], dtype=np.float32))


def test_torchrl_env_specs_and_front_ends_agree():
    from torchrl.envs.utils import check_env_specs

    from kuramoto_env.torchrl import KuramotoTorchEnv

    cfg = GRID39.replace(seed=5, max_steps=12)
    trl = KuramotoTorchEnv(num_envs=2, config=cfg)
    check_env_specs(trl)
    # the same initial conditions and actions give the same states in every front-end
    rng = np.random.default_rng(0)
    actions = rng.uniform(-2, 2, (12, 2, 10)).astype(np.float32)
    vec = gym.make_vec(
        "kuramoto/grid39-v0", num_envs=2, vectorization_mode="vector_entry_point", config=cfg
    )
    vec.reset(seed=5)
    start = vec.unwrapped.state()
    for a in actions:
        vec.step(a)
    par = kuramoto_env.parallel_env(config=cfg)
    n = 10
    par.reset(options={"theta": start[1, :n], "x": start[1, n:]})
    for a in actions:
        par.step({agent: a[1, i : i + 1] for i, agent in enumerate(par.possible_agents)})
    from tensordict import TensorDict

    td = trl.reset(TensorDict({"state": torch.as_tensor(start)}, [2]), set_state=True)
    for a in actions:
        td["agents", "action"] = torch.as_tensor(a).unsqueeze(-1)
        td = trl.step(td)["next"]
    assert np.allclose(vec.unwrapped.state(), td["state"].numpy(), atol=1e-5)
    assert np.allclose(vec.unwrapped.state()[1], par.state(), atol=1e-5)


def test_comm_threshold_sets_a_sparser_communication_graph():
    cfg = get_task("grid118-v0").env.replace(grid_params={"comm_threshold": 0.2})
    net = KuramotoProblem(cfg)
    assert net.graph.number_of_edges() == 54 * 53 // 2
    assert nx.is_connected(net.comm_graph)
    assert net.comm_graph.number_of_edges() < 200
    assert net.obs_dim == 2 * (1 + max(d for _, d in net.comm_graph.degree))


@pytest.mark.parametrize("event", ["trip", "load", "fluct"])
def test_env_events_follow_the_grid_tasks_law(event):
    """A reset of the TorchRL env seeded as a task's split draws exactly that split's conditions,
    and every step adds the event's disturbance of that period."""
    from kuramoto_env.torchrl import KuramotoTorchEnv

    task = get_task(f"grid39-{event}-v1").replace(n_train=6)
    cond = task.data(1).train
    env = KuramotoTorchEnv(task.n_train, task.env.replace(seed=task.split_seed("train", 1)))
    state = env.reset()["state"]
    n = env.n_agents
    assert torch.equal(state[:, :n], cond.theta0) and torch.equal(state[:, n:], cond.x0)
    # the event, held as a disturbance of the power balance; omega stays the injections P
    torch.testing.assert_close(env.core.event_w, cond.w, rtol=0, atol=0)
    power = torch.tensor(env.network.grid.power)
    torch.testing.assert_close(env.omega, power.expand_as(cond.w), rtol=0, atol=0)
    w = cond.disturbance(5, task.env.dt)
    for k in range(5):
        got = env.core.disturbance(torch.full((task.n_train,), k))
        torch.testing.assert_close(got, w if w.dim() == 2 else w[k], rtol=0, atol=0)
    # every reset draws a new event; the physics sees it: the mean frequency falls
    first = env.core.event_w.clone()
    td = env.reset()
    assert not torch.equal(env.core.event_w, first)
    if event == "fluct":
        return  # a zero-mean fluctuation does not move the mean frequency one way
    for _ in range(10):
        td["agents", "action"] = torch.zeros(task.n_train, n, 1, dtype=torch.float64)
        td = env.step(td)["next"]
    assert bool((td["state"][:, n:].mean(-1) < 0).all())


def test_every_task_is_registered_with_its_configuration():
    for task in TASKS.values():
        env = gym.make(task.env_id)
        assert env.unwrapped.config == task.env
        par = pettingzoo.make("parallel", task.env_id)
        assert par.unwrapped.config == task.env
    check_env(gym.make("kuramoto/grid39-trip-v1").unwrapped, skip_render_check=True)
    par = pettingzoo.make("parallel", "kuramoto/grid39-fluct-v1", max_steps=8)
    with pytest.warns(UserWarning, match="ignored"):
        parallel_api_test(par, num_cycles=8)
    # keyword arguments override the task's fields
    assert gym.make("kuramoto/effort-v1", n_agents=9).unwrapped.config.n_agents == 9


def test_grid_event_configuration_errors():
    with pytest.raises(ConfigError, match="needs a grid"):
        KuramotoConfig(grid_event="trip")
    with pytest.raises(ConfigError, match="grid_event must be one of"):
        KuramotoConfig(grid="case9", plant="swing", grid_event="blackout")
    with pytest.raises(ConfigError, match="load_step_low <= load_step_high"):
        KuramotoConfig(grid="case9", plant="swing", load_step_low=3.0, load_step_high=1.0)
    with pytest.raises(ConfigError, match="load_step_low <= load_step_high"):
        KuramotoConfig(grid="case9", plant="swing", load_step_low="1")


def test_published_machine_data_of_case39():
    from kuramoto_env.power_grid import PUBLISHED_MACHINES

    uniform = load_grid("case39")
    grid = load_grid("case39", machine_data="published")
    table = PUBLISHED_MACHINES["case39"]
    assert sorted(grid.gen_bus + 1) == sorted(table)  # pandapower bus k is bus number k + 1
    h = np.array([table[int(b) + 1][0] for b in grid.gen_bus])
    np.testing.assert_allclose(grid.inertia, 2 * h / (2 * np.pi * grid.f_hz), rtol=1e-15)
    np.testing.assert_array_equal(grid.damping, uniform.damping)  # damping_d still applies
    # theta* stays an equilibrium of the new reduction, whose couplings differ
    p = (grid.coupling * np.sin(grid.theta_star[:, None] - grid.theta_star[None, :])).sum(1)
    np.testing.assert_allclose(p, grid.power, atol=1e-12)
    assert not np.allclose(grid.coupling, uniform.coupling)
    cfg = GRID39.replace(grid_params={"machine_data": "published"})
    np.testing.assert_allclose(KuramotoProblem(cfg).inertia.numpy(), grid.inertia)


@pytest.mark.slow
def test_published_bundle_equals_pandapower():
    pytest.importorskip("pandapower.networks")
    a = load_grid("case39", source="bundled", machine_data="published")
    b = load_grid("case39", source="pandapower", machine_data="published")
    for key in ("coupling", "conductance", "theta_star", "power", "inertia", "emf"):
        np.testing.assert_allclose(getattr(a, key), getattr(b, key), rtol=1e-12, atol=1e-12)


def test_machine_data_errors():
    with pytest.raises(ValueError, match="no published machine data for 'case118'"):
        load_grid("case118", machine_data="published")
    with pytest.raises(ValueError, match="inertia_h cannot be combined"):
        load_grid("case39", machine_data="published", inertia_h=4.0)
    with pytest.raises(ValueError, match="machine_data must be 'uniform' or 'published'"):
        load_grid("case39", machine_data="athay")
    with pytest.raises(ConfigError, match="machine_data"):
        GRID39.replace(grid_params={"machine_data": 1})

import matplotlib

matplotlib.use("Agg")

import warnings  # noqa: E402

import numpy as np  # noqa: E402
import pettingzoo  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from pettingzoo.test import api_test, parallel_api_test, render_test  # noqa: E402

import kuramoto_env  # noqa: E402
from kuramoto_env import ConfigError, parallel_env  # noqa: E402

SMALL = {"n_agents": 6, "topology": "watts_strogatz", "graph_params": {"k": 2, "p": 0.0}}


def _run(env, actions_seq, seed=0, options=None):
    obs, _ = env.reset(seed=seed, options=options)
    out = [np.stack([obs[a] for a in env.possible_agents])]
    rewards = []
    for acts in actions_seq:
        if not env.agents:
            break
        obs, rew, term, trunc, info = env.step(acts)
        out.append(np.stack([obs[a] for a in env.possible_agents]))
        rewards.append([rew[a] for a in env.possible_agents])
    return np.stack(out), np.asarray(rewards)


def test_parallel_api_test():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(parallel_env(**SMALL, seed=0), num_cycles=60)


def test_parallel_api_with_relative_phases_and_first_order():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(
            parallel_env(n_agents=4, plant="first_order", relative_phases=True), num_cycles=40
        )


def test_aec_env_passes_api_test():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        api_test(kuramoto_env.env(**SMALL, max_steps=6, seed=0), num_cycles=10)


def test_aec_env_passes_render_test():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        render_test(
            lambda render_mode=None: kuramoto_env.env(
                n_agents=4, render_mode=render_mode, max_steps=6
            )
        )


def _play_aec(env, action):
    """Cycles of an AEC episode until every agent is done; the infos of the last agent."""
    env.reset(seed=0)
    acted, info = 0, None
    for _agent in env.agent_iter():
        _, _, term, trunc, info = env.last()
        env.step(None if term or trunc else action)
        acted += not (term or trunc)
    return acted // len(env.possible_agents), info


def test_aec_registry_steps_the_parallel_env():
    env = pettingzoo.make("aec", "kuramoto/sync-v0", n_agents=4, max_cycles=3)
    assert env.unwrapped.metadata["name"] == "kuramoto/sync-v0"
    cycles, info = _play_aec(env, np.ones(1, np.float32))
    assert cycles == 3 and 0 <= info["r_phase"] <= 1 and 0 <= info["r_frequency"] <= 1
    # the AEC env steps the network when the last agent has acted: the parallel env's numbers
    par = parallel_env(n_agents=4, max_steps=3)
    par.reset(seed=0)
    for _ in range(3):
        par.step(dict.fromkeys(par.agents, np.ones(1, np.float32)))
    np.testing.assert_array_equal(env.unwrapped.state(), par.state())
    # out-of-bounds Box actions are clipped (PettingZoo's ClipOutOfBoundsWrapper warns)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        clipped = kuramoto_env.env(n_agents=4, action_high=2.0, max_steps=3)
        _play_aec(clipped, np.full(1, 50.0, np.float32))
    bound = kuramoto_env.env(n_agents=4, action_high=2.0, max_steps=3)
    _play_aec(bound, np.full(1, 2.0, np.float32))
    np.testing.assert_array_equal(clipped.unwrapped.state(), bound.unwrapped.state())


def test_infos_hold_the_order_parameters():
    env = parallel_env(**SMALL, dtype="float64")
    _, infos = env.reset(seed=0)
    for _ in range(3):
        theta, x = env.core.theta, env.core.x
        for info in infos.values():
            assert info["r_phase"] == pytest.approx(float(kuramoto_env.order_parameter(theta)))
            assert info["r_frequency"] == pytest.approx(float(kuramoto_env.order_parameter(x)))
            assert "reason" not in info
        infos = env.step(dict.fromkeys(env.agents, 1.0))[4]


def test_rgb_array_frame():
    env = parallel_env(n_agents=5, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(dict.fromkeys(env.agents, 1.0))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0  # something is drawn
    env.close()


def test_multi_step_determinism():
    rng = np.random.default_rng(3)
    seq = [
        {f"oscillator_{i}": rng.uniform(-5, 20, size=(1,)).astype(np.float32) for i in range(6)}
        for _ in range(25)
    ]
    cfg = dict(SMALL, noise_std=0.01, max_steps=30)
    obs1, rew1 = _run(parallel_env(**cfg), seq, seed=7)
    obs2, rew2 = _run(parallel_env(**cfg), seq, seed=7)
    assert len(obs1) == 26
    np.testing.assert_array_equal(obs1, obs2)
    np.testing.assert_array_equal(rew1, rew2)
    obs3, _ = _run(parallel_env(**cfg), seq, seed=8)
    assert not np.array_equal(obs1, obs3)
    # reseeding the same env reproduces the run, and the constructor seed matches reset(seed)
    env = parallel_env(**cfg)
    _run(env, seq, seed=1)
    obs4, _ = _run(env, seq, seed=7)
    np.testing.assert_array_equal(obs1, obs4)


def test_seed_draws_omega_and_coupling():
    env_a, env_b = parallel_env(**SMALL, seed=5), parallel_env(**SMALL)
    env_b.reset(seed=5)
    assert torch.equal(env_a.core.omega, env_b.core.omega)
    k = float(env_a.core.coupling) * 6
    kc = kuramoto_env.critical_coupling(env_a.network.graph, env_a.core.omega.double())
    assert k == pytest.approx(0.1 * kc, rel=1e-5)


def test_reset_options_exact_initial_condition_and_state():
    env = parallel_env(**SMALL)
    theta = np.linspace(-0.3, 0.3, 6)
    x = np.linspace(0.1, -0.1, 6)
    obs, _ = env.reset(seed=0, options={"theta": theta, "x": x})
    state = env.state()
    assert state.dtype == np.float32 and state.shape == (12,)
    assert env.state_space.contains(state)
    np.testing.assert_allclose(state, np.concatenate([theta, x]), rtol=1e-6)
    # observation: own output first, then the two ring neighbours, then the mask
    np.testing.assert_allclose(obs["oscillator_0"][:3], [x[0], x[1], x[5]], rtol=1e-6)
    np.testing.assert_array_equal(obs["oscillator_0"][3:], [1, 1, 1])
    with pytest.raises(ValueError, match="theta"):
        env.reset(options={"theta": np.zeros(5)})
    with pytest.raises(ValueError, match="NaN"):
        env.reset(options={"x": np.full(6, np.nan)})
    with pytest.warns(UserWarning, match="ignored"):
        env.reset(options={"unknown": 1})
    with pytest.raises(ValueError, match="first-order"):
        parallel_env(n_agents=4, plant="first_order").reset(options={"x": np.zeros(4)})


def test_omega_option_sets_coupling():
    env = parallel_env(n_agents=4, plant="first_order")
    omega = np.array([0.3, -0.1, 0.2, -0.4])
    env.reset(seed=0, options={"omega": omega})
    kc = kuramoto_env.critical_coupling(env.network.graph, omega)
    assert float(env.core.coupling) * 4 == pytest.approx(0.1 * kc, rel=1e-6)
    np.testing.assert_allclose(env.state()[4:], omega, rtol=1e-6)  # x(0) = omega


def test_observation_padding_on_irregular_graph():
    import networkx as nx

    g = nx.star_graph(3)  # hub 0 with leaves 1..3: max degree 3, W = 4
    env = parallel_env(n_agents=4, topology=g)
    obs, _ = env.reset(seed=0, options={"x": np.array([1.0, 2.0, 3.0, 4.0])})
    assert env.observation_space("oscillator_1").shape == (8,)
    np.testing.assert_allclose(obs["oscillator_1"], [2, 1, 0, 0, 1, 1, 0, 0])
    np.testing.assert_allclose(obs["oscillator_0"], [1, 2, 3, 4, 1, 1, 1, 1])
    for a, o in obs.items():
        assert env.observation_space(a).contains(o)


def test_bad_actions_name_the_agent():
    env = parallel_env(**SMALL)
    env.reset(seed=0)
    good = dict.fromkeys(env.agents, 1.0)
    for acts, word in [
        ({k: v for k, v in good.items() if k != "oscillator_2"}, "oscillator_2"),
        ({**good, "oscillator_9": 1.0}, "oscillator_9"),
        ({**good, "oscillator_3": np.array([1.0, 2.0])}, "oscillator_3"),
        ({**good, "oscillator_4": float("nan")}, "oscillator_4"),
        ({**good, "oscillator_1": np.array([np.inf])}, "oscillator_1"),
        ({**good, "oscillator_5": "a"}, "oscillator_5"),
    ]:
        with pytest.raises(ValueError, match=word):
            env.step(acts)


def test_actions_are_clipped_to_bounds():
    cfg = dict(SMALL, action_low=-1.0, action_high=2.0)
    env1, env2 = parallel_env(**cfg), parallel_env(**cfg)
    env1.reset(seed=0)
    env2.reset(seed=0)
    o1 = env1.step(dict.fromkeys(env1.agents, 50.0))[0]
    o2 = env2.step(dict.fromkeys(env2.agents, 2.0))[0]
    for a in o1:
        np.testing.assert_array_equal(o1[a], o2[a])


def test_truncation_after_max_steps_and_agents_cleared():
    env = parallel_env(**SMALL, max_steps=3)
    env.reset(seed=0)
    for k in range(3):
        _, _, term, trunc, _ = env.step(dict.fromkeys(env.agents, 1.0))
        assert not any(term.values())
        assert all(trunc.values()) == (k == 2)
    assert env.agents == []
    assert env.step({}) == ({}, {}, {}, {}, {})


def test_divergence_terminates_with_reason_and_finite_outputs():
    # a strongly repulsive gain on the complete graph blows up exponentially
    env = parallel_env(
        n_agents=8, action_low=-1e4, divergence_threshold=10.0, coupling=5.0, max_steps=None
    )
    env.reset(seed=0)
    for _ in range(200):
        obs, rew, term, trunc, info = env.step(dict.fromkeys(env.agents, -1e4))
        if any(term.values()):
            break
    assert all(term.values()) and not any(trunc.values())
    assert (
        "divergence_threshold" in info["oscillator_0"]["reason"]
        or "non-finite" in (info["oscillator_0"]["reason"])
    )
    assert all(np.isfinite(o).all() for o in obs.values())
    assert all(np.isfinite(r) for r in rew.values())
    assert env.agents == []


def test_rewards_local_and_global_sum_to_minus_stage_cost():
    theta = np.array([0.0, 0.4, -0.2, 0.9, 0.1, -0.5])
    u = np.array([1.0, 2.0, 0.5, -1.0, 3.0, 1.5])
    totals = {}
    for mode in ("local", "global"):
        env = parallel_env(**SMALL, reward_mode=mode, beta=0.01, dtype="float64")
        env.reset(seed=0, options={"theta": theta})
        acts = {a: np.array([u[i]]) for i, a in enumerate(env.agents)}
        _, rew, *_ = env.step(acts)
        # the reward of a step is the stage cost at the state the step starts from
        cost = kuramoto_env.stage_cost(
            torch.as_tensor(theta),
            torch.as_tensor(u),
            env.network.edges.to(dtype=torch.float64),
            0.01,
        )
        totals[mode] = sum(rew.values())
        assert totals[mode] == pytest.approx(-float(cost), rel=1e-5)
        if mode == "global":
            assert len({round(v, 12) for v in rew.values()}) == 1
    assert totals["local"] == pytest.approx(totals["global"], rel=1e-9)


def test_registry_and_config_errors():
    env = pettingzoo.make("parallel", "kuramoto/sync-v0", n_agents=4)
    assert env.config.max_steps == 29 and env.config.n_agents == 4
    env = pettingzoo.make("parallel", "kuramoto/sync-v0", n_agents=4, max_cycles=5)
    assert env.config.max_steps == 5
    env = pettingzoo.make("parallel", "kuramoto/sync-v0", n_agents=4, max_steps=50)
    assert env.config.max_steps == 50
    with pytest.raises(ValueError, match="not both"):
        parallel_env(n_agents=4, max_steps=5, max_cycles=6)
    with pytest.raises(ConfigError, match="unknown configuration key"):
        parallel_env(n_agent=4)
    with pytest.raises(ValueError, match="plant"):
        parallel_env(n_agents=4, plant="third_order")
    with pytest.raises(ValueError, match="disconnected"):
        parallel_env(n_agents=4, topology=__import__("networkx").empty_graph(4))


def test_config_validation():
    cfg = kuramoto_env.KuramotoConfig(n_agents=np.int64(4), seed=np.int64(2), dtype=torch.float64)
    assert type(cfg.n_agents) is int and type(cfg.seed) is int and cfg.dtype == "float64"
    for bad, word in [
        ({"n_agents": 1}, "n_agents"),
        ({"dt": 0.0}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"action_low": 2.0, "action_high": 1.0}, "action_low"),
        ({"reward_mode": "team"}, "reward_mode"),
        ({"cost_on": "both"}, "cost_on"),
        ({"max_steps": 0}, "max_steps"),
        ({"dtype": "float16"}, "dtype"),
        ({"topology": "ring"}, "topology"),
        ({"omega_std": -1.0}, "omega_std"),
    ]:
        with pytest.raises(ValueError, match=word):
            kuramoto_env.KuramotoConfig.from_kwargs(**bad)
    with pytest.raises(TypeError, match="valid keys"):
        cfg.replace(n_agent=3)
    assert cfg.replace(n_agents=9).n_agents == 9


def test_communication_graph_may_differ_from_coupling_graph():
    env = parallel_env(
        n_agents=6,
        topology="complete",
        comm_topology="watts_strogatz",
        comm_graph_params={"k": 2, "p": 0.0},
    )
    assert env.network.graph.number_of_edges() == 15
    assert env.observation_space("oscillator_0").shape == (6,)  # W = 3: self + 2 ring neighbours
    x = np.arange(6, dtype=float) / 10
    obs, _ = env.reset(seed=0, options={"x": x})
    np.testing.assert_allclose(obs["oscillator_0"][:3], [0.0, 0.1, 0.5], rtol=1e-6)

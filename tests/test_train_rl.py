"""RL trainer (train.rl): the env is the direct trainer's problem, the pH actor's mean is the pH
controller's output, tiny MAPPO / IPPO runs complete with finite losses, resume is exact, bad
configurations fail clearly, and the same PPO runs on torchrl's PettingZooWrapper."""

import dataclasses
import json
import warnings

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type

import kuramoto_env
from ph_policy import plant_gain
from train.cli import main
from train.direct import (
    METRIC_FIELDS,
    build_problem,
    evaluate,
    make_policy,
    sample_initial_conditions,
)
from train.rl import (
    PPO,
    RLConfig,
    load_rl_run,
    make_actor,
    make_critic,
    make_env,
    rl_config_from_dict,
    train_config,
    train_rl,
    validate_rl,
)
from train.rollout import closed_loop_rollout

# N = 8, 8 networks x one 60-step episode = 480 frames per batch; a small held-out set.
TINY = dict(
    n_agents=8, num_envs=8, minibatch_envs=4, ppo_epochs=2, n_test=16, curve_ics=16,
    fine_check=False, eval_every=1,
)  # fmt: skip


@pytest.fixture(autouse=True)
def _one_thread():
    """One thread, as the trainer runs (small kernels; the 2-core machine is shared)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def tiny(**kw) -> RLConfig:
    return RLConfig(**{**TINY, "frames": 480, **kw})


def _problem(cfg):
    tcfg = train_config(cfg)
    return tcfg, build_problem(tcfg)


# --------------------------------------------------------------------------- the problem
def test_env_is_the_direct_trainers_problem():
    cfg = tiny(topology="watts_strogatz")
    tcfg, problem = _problem(cfg)
    assert tcfg.preset == "benchmark" and tcfg.theta0_dist == "uniform"
    env = make_env(cfg, tcfg, problem).base_env
    assert sorted(env.network.graph.edges) == sorted(problem.graph.edges)
    assert torch.equal(env.omega, problem.omega.expand(cfg.num_envs, -1))
    assert torch.equal(env.coupling, torch.full((cfg.num_envs, 1), problem.coupling))
    assert env.config.dt == tcfg.dt and env.config.max_steps == tcfg.n_steps
    assert env.config.plant == tcfg.plant and env.config.beta == tcfg.beta
    # a full reset draws with the direct trainer's law (uniform phases, x ~ N(0, x0_std^2))
    env.ic_generator.manual_seed(123)
    td = env.reset()
    theta, x = sample_initial_conditions(
        tcfg, cfg.num_envs, torch.Generator().manual_seed(123), problem.omega
    )
    torch.testing.assert_close(td["state"], torch.cat([theta, x], -1), rtol=0, atol=0)
    assert td["state"][:, : cfg.n_agents].abs().max() <= tcfg.theta0_scale
    torch.testing.assert_close(
        td["agents", "observation"][..., 0], x, rtol=0, atol=0
    )  # y_i = x_i first
    # a partial reset redraws only the flagged networks
    flag = torch.zeros(cfg.num_envs, 1, dtype=torch.bool)
    flag[2] = True
    td2 = env.reset(td.clone().set("_reset", flag), set_state=False)
    assert torch.equal(td2["state"][~flag[:, 0]], td["state"][~flag[:, 0]])
    assert not torch.equal(td2["state"][2], td["state"][2])


def test_ph_actor_mean_is_exactly_the_controller_output():
    cfg = tiny()
    tcfg, problem = _problem(cfg)
    policy = make_policy(tcfg, problem.graph)
    module, actor = make_actor(policy, tcfg.dt)
    env = make_env(cfg, tcfg, problem, module)
    gen = torch.Generator().manual_seed(0)
    state = torch.randn(cfg.num_envs, cfg.n_agents, policy.state_dim, generator=gen)
    td = env.reset()
    td.set(("agents", "ph_state"), state)
    td.set("is_init", torch.zeros(cfg.num_envs, 1, dtype=torch.bool))
    with set_interaction_type(InteractionType.DETERMINISTIC):
        out = actor(td.clone())
    y = td["agents", "observation"][..., :1]
    next_state, u = policy.step(state, y, tcfg.dt)
    gain = plant_gain(u).unsqueeze(-1)  # the plant's input, (B, N, 1) as the env's action
    assert torch.equal(out["agents", "loc"], gain)
    assert torch.equal(out["agents", "action"], gain)
    assert torch.equal(out["next", "agents", "ph_state"], next_state)
    with set_interaction_type(InteractionType.RANDOM):
        noisy = actor(td.clone())
    assert torch.equal(noisy["agents", "loc"], gain)
    assert not torch.equal(noisy["agents", "action"], noisy["agents", "loc"])


def test_deterministic_env_rollout_is_the_direct_closed_loop():
    cfg = tiny()
    tcfg, problem = _problem(cfg)
    policy = make_policy(tcfg, problem.graph)
    module, actor = make_actor(policy, tcfg.dt)
    env = make_env(cfg, tcfg, problem, module)
    theta0, x0 = problem.test_theta0[: cfg.num_envs], problem.test_x0[: cfg.num_envs]
    start = env.reset(
        TensorDict({"state": torch.cat([theta0, x0], -1)}, [cfg.num_envs]), set_state=True
    )
    with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
        td = env.rollout(tcfg.n_steps, actor, tensordict=start, auto_reset=False)
        ref = closed_loop_rollout(
            policy, tcfg.plant, theta0, x0, problem.omega, problem.edges, problem.coupling,
            tcfg.dt, tcfg.n_steps, record=True, fused=False,
        )  # fmt: skip
    torch.testing.assert_close(td["agents", "action"][..., 0], ref.u.transpose(0, 1))
    torch.testing.assert_close(td["next", "state"][:, -1, cfg.n_agents :], ref.x[-1])


@pytest.mark.parametrize("centralised", [True, False])
def test_critics_see_what_their_algorithm_says(centralised):
    """MAPPO: every agent's value moves with agent 0's observation; IPPO: only agent 0's."""
    n, obs_dim = 5, 4
    critic = make_critic(obs_dim, n, centralised=centralised, hidden=8)
    obs = torch.randn(3, n, obs_dim, generator=torch.Generator().manual_seed(0))
    v = critic(TensorDict({("agents", "observation"): obs}, [3]))["agents", "state_value"]
    assert v.shape == (3, n, 1)
    obs2 = obs.clone()
    obs2[:, 0] += 1.0
    v2 = critic(TensorDict({("agents", "observation"): obs2}, [3]))["agents", "state_value"]
    moved = (v2 - v).abs()[..., 0].amax(0) > 0
    assert moved[0]
    assert bool(moved[1:].all()) if centralised else not bool(moved[1:].any())
    if centralised:  # one value per agent, not the same number for all
        assert not torch.allclose(v[:, 0], v[:, 1])


# --------------------------------------------------------------------------- tiny runs
def _finite_losses(m):
    for k, v in m["final_losses"].items():
        assert v == v and abs(v) < float("inf"), k
    for k in ("loss_objective", "loss_critic", "loss_entropy"):
        assert all(torch.isfinite(torch.tensor(m["history"][k]))), k


@pytest.mark.parametrize("algo", ["mappo", "ippo"])
def test_tiny_run_writes_metrics(tmp_path, algo):
    cfg = tiny(algo=algo, frames=960)
    policy, m = train_rl(cfg, out=tmp_path, progress=False)
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    for k in (*METRIC_FIELDS, "frames", "curve"):
        assert k in on_disk, k
    assert on_disk["frames"] == 960 and on_disk["epochs"] == 2
    assert on_disk["curve"]["frames"] == [0, 480, 960]
    assert 0.0 <= on_disk["r_final_test_mean"] <= 1.0
    _finite_losses(on_disk)
    assert (tmp_path / "checkpoint.pt").exists() and (tmp_path / "config.json").exists()
    # the parameters moved
    fresh = make_policy(train_config(cfg), build_problem(train_config(cfg)).graph)
    moved = [
        not torch.equal(a, b) for a, b in zip(policy.parameters(), fresh.parameters(), strict=True)
    ]
    assert any(moved)
    # load_rl_run gives back the trained policy, and the direct trainer's evaluation of it
    loaded_cfg, tcfg, problem, loaded, metrics = load_rl_run(tmp_path)
    assert loaded_cfg == cfg and metrics["frames"] == 960
    for a, b in zip(policy.state_dict().values(), loaded.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert evaluate(tcfg, problem, loaded)["r_final_test_mean"] == m["r_final_test_mean"]


@pytest.mark.parametrize("name", ["mlp", "distributed_mlp", "gru"])
def test_tiny_run_baselines(name):
    _, m = train_rl(tiny(policy=name), progress=False)
    _finite_losses(m)
    assert m["frames"] == 480


def test_recomputed_states_equal_the_collected_ones():
    """Before any update the states PPO recomputes are the ones the collector recorded."""
    from torchrl.collectors import Collector

    cfg = tiny(policy="gru")
    tcfg, problem = _problem(cfg)
    policy = make_policy(tcfg, problem.graph)
    module, actor = make_actor(policy, tcfg.dt)
    env = make_env(cfg, tcfg, problem, module)
    critic = make_critic(env.base_env.network.obs_dim, cfg.n_agents, centralised=True)
    ppo = PPO(module, actor, critic, cfg)
    collector = Collector(env, actor, frames_per_batch=480, total_frames=480)
    data = ppo.prepare(next(iter(collector)))
    collector.shutdown()
    recorded = data.get(("agents", "ph_state")).clone()
    assert recorded.abs().sum() > 0
    with torch.no_grad():
        ppo.recompute_states(data)
    torch.testing.assert_close(data.get(("agents", "ph_state")), recorded)


def test_resume_gives_the_same_parameters(tmp_path, monkeypatch):
    cfg = tiny(frames=3 * 480, checkpoint_every=1)
    ref, _ = train_rl(cfg, out=tmp_path / "ref", progress=False)
    calls = {"n": 0}
    update = PPO.update

    def crash_on_third(self, data, gen):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return update(self, data, gen)

    monkeypatch.setattr(PPO, "update", crash_on_third)
    with pytest.raises(KeyboardInterrupt):
        train_rl(cfg, out=tmp_path / "cut", progress=False)
    monkeypatch.setattr(PPO, "update", update)
    assert not (tmp_path / "cut" / "metrics.json").exists()
    resumed, m = train_rl(cfg, out=tmp_path / "cut", resume=True, progress=False)
    for a, b in zip(ref.state_dict().values(), resumed.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert m["curve"]["frames"] == [0, 480, 960, 1440]
    # a finished run can be extended (batch k does not depend on the budget), not shortened
    longer, _ = train_rl(
        dataclasses.replace(cfg, frames=4 * 480), out=tmp_path / "ref", resume=True, progress=False
    )
    assert not torch.equal(next(longer.parameters()), next(ref.parameters()))
    with pytest.raises(ValueError, match="cannot be shortened"):
        train_rl(dataclasses.replace(cfg, frames=480), out=tmp_path / "ref", resume=True)


def test_out_folder_is_protected(tmp_path):
    train_rl(tiny(), out=tmp_path, progress=False)
    with pytest.raises(ValueError, match="already holds a run"):
        train_rl(tiny(), out=tmp_path, progress=False)
    with pytest.raises(ValueError, match="another configuration"):
        train_rl(tiny(lr=1e-3), out=tmp_path, resume=True, progress=False)


# --------------------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    "changes, match",
    [
        ({"algo": "sac"}, "algo"),
        ({"policy": "centralised_mlp"}, "policy"),
        ({"topology": "ring"}, "topology"),
        ({"preset": "nope"}, "preset"),
        ({"frames": 0}, "frames"),
        ({"lr": -1.0}, "lr"),
        ({"lr": "fast"}, "lr"),
        ({"gamma": 1.5}, "gamma"),
        ({"num_envs": 8, "minibatch_envs": 3}, "divide"),
        ({"reward_mode": "team"}, "reward_mode"),
        ({"init_log_std": float("nan")}, "init_log_std"),
        ({"topology": "square_lattice", "n_agents": 8}, "square"),
        ({"share_critic": 1}, "share_critic"),
    ],
)
def test_bad_config_errors(changes, match):
    with pytest.raises(ValueError, match=match):
        validate_rl(dataclasses.replace(RLConfig(), **changes))


def test_config_round_trip_and_unknown_keys():
    cfg = tiny(algo="ippo", reward_mode="local")
    assert rl_config_from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown RL config fields"):
        rl_config_from_dict({**cfg.to_dict(), "epochs": 3})


def test_cli(tmp_path, capsys):
    args = ["rl", "--algo", "ippo", "--policy", "distributed_mlp", "--frames", "240"]
    args += ["--n-agents", "9", "--topology", "square_lattice", "--num-envs", "4"]
    args += ["--minibatch-envs", "2", "--n-test", "8", "--fine-check", "false"]
    assert main([*args, "--out", str(tmp_path / "run"), "--no-progress"]) == 0
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["frames"] == 240
    assert main(["rl", "--algo", "ppo", "--out", str(tmp_path / "bad")]) == 2
    assert "algo" in capsys.readouterr().err


# --------------------------------------------------------------------------- PettingZoo
def test_same_ppo_on_the_pettingzoo_wrapper():
    """The path of a PettingZoo user: torchrl's PettingZooWrapper, group "oscillator"."""
    from torchrl.collectors import Collector
    from torchrl.envs import InitTracker, PettingZooWrapper, TransformedEnv

    from ph_policy import PortHamiltonianController

    n = 6
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        par = kuramoto_env.parallel_env(
            n_agents=n, topology="watts_strogatz", max_steps=20, reward_mode="global", seed=0
        )
        base = PettingZooWrapper(par, seed=0)
    graph = par.unwrapped.network.comm_graph if hasattr(par, "unwrapped") else par.network.graph
    policy = PortHamiltonianController(graph, seed=0)
    module, actor = make_actor(policy, par.config.dt, group="oscillator")
    env = TransformedEnv(base, InitTracker())
    env.append_transform(module.make_tensordict_primer(env))
    obs_dim = env.full_observation_spec["oscillator", "observation"].shape[-1]
    critic = make_critic(obs_dim, n, centralised=True, group="oscillator")
    ppo = PPO(module, actor, critic, tiny(num_envs=1, minibatch_envs=1), group="oscillator")
    before = [p.detach().clone() for p in policy.parameters()]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        collector = Collector(env, actor, frames_per_batch=40, total_frames=80)
        for data in collector:
            data = ppo.prepare(data)
            assert data.batch_size == (1, 40)
            assert data["is_init"][0, 20].all()  # the second episode starts a fresh state
            assert torch.equal(data["oscillator", "ph_state"][0, 20], torch.zeros(n, 2))
            losses = ppo.update(data, torch.Generator().manual_seed(0))
            assert all(v == v for v in losses.values())
        collector.shutdown()
    assert any(not torch.equal(a, p) for a, p in zip(before, policy.parameters(), strict=True))


# --------------------------------------------------------------------------- docs/rl.md
def test_rl_results_table_and_figure(tmp_path, monkeypatch):
    """The table shows a run's own numbers, "not run" for the others; prose is kept."""
    from train.rl_results import rl_run_dir, write_rl_results

    runs = tmp_path / "runs"
    _, m = train_rl(tiny(), out=rl_run_dir(runs, "watts_strogatz", "mappo", "ph"), progress=False)
    doc = tmp_path / "rl.md"
    doc.write_text("# RL\n\nprose kept\n\n<!-- BEGIN rl table -->\nold\n<!-- END rl table -->\n")
    out, fig = write_rl_results(
        runs, tmp_path / "no_direct", doc, tmp_path / "figs", train_missing=False
    )
    text = out.read_text()
    assert "prose kept" in text and "old" not in text
    row = next(line for line in text.splitlines() if "| pH (ours) | MAPPO |" in line)
    assert f"{m['r_final_test_mean']:.5f}" in row and f"{m['frames']:,}" in row
    assert "| square_lattice | pH (ours) | MAPPO | not run |" in text
    assert "| watts_strogatz | pH (ours) | direct | not run |" in text
    assert fig.exists() and fig.stat().st_size > 0
    # After a change of the preset's pH settings the run's numbers are no longer shown.
    from train import config as train_cfg

    bench = train_cfg.PRESETS["benchmark"]
    monkeypatch.setitem(train_cfg.PRESETS, "benchmark", dataclasses.replace(bench, epsilon=0.3))
    write_rl_results(runs, tmp_path / "no_direct", doc, tmp_path / "figs", train_missing=False)
    row = next(line for line in doc.read_text().splitlines() if "| pH (ours) | MAPPO |" in line)
    assert "stale" in row and f"{m['r_final_test_mean']:.5f}" not in row


@pytest.mark.parametrize("policy", ["ph", "distributed_mlp"])
def test_a_run_on_another_preset_is_stale(tmp_path, monkeypatch, policy):
    """A run is current while the preset's problem and policy settings stay; a run without
    problem.json (made before it existed) is current only if its checkpoint re-evaluates to
    its stored numbers bitwise."""
    from train import config as train_cfg
    from train.rl import PROBLEM_FILE
    from train.rl_results import _problem_is_current

    cfg = tiny(policy=policy)
    train_rl(cfg, out=tmp_path, progress=False)
    assert _problem_is_current(tmp_path)
    (tmp_path / PROBLEM_FILE).unlink()
    assert _problem_is_current(tmp_path)  # legacy run: re-evaluated, same numbers
    assert (tmp_path / PROBLEM_FILE).exists()  # ... and the file written for it
    # A field added after the run (so missing from its file) reads as its default, as it was then.
    stored = json.loads((tmp_path / PROBLEM_FILE).read_text())
    del stored["amplitude"]
    (tmp_path / PROBLEM_FILE).write_text(json.dumps(stored))
    assert _problem_is_current(tmp_path)
    # A pH-only setting of the preset changes: stale for pH, current for a baseline.
    bench = train_cfg.PRESETS["benchmark"]
    monkeypatch.setitem(train_cfg.PRESETS, "benchmark", dataclasses.replace(bench, epsilon=0.3))
    assert _problem_is_current(tmp_path) == (policy != "ph")
    (tmp_path / PROBLEM_FILE).unlink()
    assert _problem_is_current(tmp_path) == (policy != "ph")
    # A setting of the problem changes: stale for every policy.
    monkeypatch.setitem(train_cfg.PRESETS, "benchmark", dataclasses.replace(bench, x0_std=0.4))
    assert not _problem_is_current(tmp_path)
    # Direct-training settings do not enter an RL run.
    monkeypatch.setitem(train_cfg.PRESETS, "benchmark", dataclasses.replace(bench, epochs=3))
    assert _problem_is_current(tmp_path)

"""RL trainer (train.rl): the env is the direct trainer's problem, the pH actor's mean is the pH
controller's output, the loss's recurrent replay reproduces the collected batch, tiny MAPPO / IPPO
runs complete with finite losses, resume is exact, run folders are protected, bad configurations
fail at construction, and the same PPO runs on torchrl's PettingZooWrapper."""

import json
import os
import warnings

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type

import kuramoto_env
import ph_policy
from kuramoto_env import ConfigError, KuramotoConfig
from ph_policy import plant_gain
from train.cli import main
from train.config import (
    RLConfig,
    config_from_json,
    config_to_json,
    get_preset,
    get_rl_preset,
    run_env_config,
)
from train.direct import METRIC_FIELDS, build_problem, evaluate, make_policy, rollout
from train.evaluation import load_policy_and_config
from train.rl import (
    PPO,
    load_config,
    make_actor,
    make_critic,
    make_env,
    resolved_reward_scale,
    train_rl,
)
from train.runio import RunFileError

# N = 8, 8 networks x one 20-step episode = 160 frames per batch; a small held-out set.
TINY = dict(
    n_agents=8, max_steps=20, num_envs=8, minibatch_envs=4, ppo_epochs=2, n_test=16,
    curve_ics=16, fine_check=False, hold_factor=2, eval_every=1,
)  # fmt: skip
FPB = 8 * 20


@pytest.fixture(autouse=True)
def _one_thread():
    """One thread, as the trainer runs (small kernels; the 2-core machine is shared)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def tiny(**kw) -> RLConfig:
    return get_rl_preset("benchmark").replace(**{**TINY, "frames": FPB, **kw})


def _setup(cfg):
    """The direct view of ``cfg``, its problem, policy, PHPolicy module, actor and env."""
    tcfg = cfg.direct_config()
    problem = build_problem(tcfg)
    policy = make_policy(tcfg, problem.comm_graph)
    module, actor = make_actor(policy, cfg.env.dt, cfg.init_log_std, cfg.controller_step)
    return tcfg, problem, policy, module, actor, make_env(cfg, module)


def _same_parameters(a, b) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


# --------------------------------------------------------------------------- the problem
def test_env_is_the_direct_trainers_problem():
    cfg = tiny(topology="watts_strogatz", n_test=8)  # n_test = num_envs: one reset = held-out set
    tcfg = cfg.direct_config()
    problem = build_problem(tcfg)
    assert tcfg.env == cfg.env and tcfg.preset == "benchmark"
    env = make_env(cfg).base_env
    assert env.config == run_env_config(cfg) == problem.problem.config
    assert sorted(env.network.graph.edges) == sorted(problem.graph.edges)
    assert torch.equal(env.omega, problem.omega.expand(cfg.num_envs, -1))
    assert torch.equal(env.coupling, torch.full((cfg.num_envs, 1), problem.coupling))
    # the trainer reseeds the env every batch: fresh initial conditions, the same network
    env.set_seed(12345)
    assert torch.equal(env.omega, problem.omega.expand(cfg.num_envs, -1))
    assert torch.equal(env.coupling, torch.full((cfg.num_envs, 1), problem.coupling))
    # a reset draws with the direct trainer's law: seeded with the held-out seed, it is the
    # held-out set itself (uniform phases, x ~ N(0, x_std^2))
    env.set_seed(cfg.resolved_test_seed(cfg.env))
    td = env.reset()
    n = cfg.env.n_agents
    expected = torch.cat([problem.test.theta0, problem.test.x0], -1)
    torch.testing.assert_close(td["state"], expected, rtol=0, atol=0)
    assert td["state"][:, :n].abs().max() <= cfg.env.theta_scale
    obs = td["agents", "observation"]
    torch.testing.assert_close(obs[..., 0], problem.test.x0, rtol=0, atol=0)  # y_i = x_i first
    # a partial reset redraws only the flagged networks
    flag = torch.zeros(cfg.num_envs, 1, dtype=torch.bool)
    flag[2] = True
    td2 = env.reset(td.clone().set("_reset", flag), set_state=False)
    assert torch.equal(td2["state"][~flag[:, 0]], td["state"][~flag[:, 0]])
    assert not torch.equal(td2["state"][2], td["state"][2])


def test_ph_actor_mean_is_exactly_the_controller_output():
    cfg = tiny()
    _, _, policy, _, actor, env = _setup(cfg)
    gen = torch.Generator().manual_seed(0)
    state = torch.randn(cfg.num_envs, cfg.env.n_agents, policy.state_dim, generator=gen)
    td = env.reset()
    td.set(("agents", "ph_state"), state)
    td.set("is_init", torch.zeros(cfg.num_envs, 1, dtype=torch.bool))
    with set_interaction_type(InteractionType.DETERMINISTIC):
        out = actor(td.clone())
    y = td["agents", "observation"][..., :1]
    next_state, u = policy.step(state, y, cfg.env.dt)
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
    tcfg, problem, policy, _, actor, env = _setup(cfg)
    theta0, x0 = problem.test.theta0[: cfg.num_envs], problem.test.x0[: cfg.num_envs]
    start = env.reset(
        TensorDict({"state": torch.cat([theta0, x0], -1)}, [cfg.num_envs]), set_state=True
    )
    with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
        td = env.rollout(cfg.n_steps, actor, tensordict=start, auto_reset=False)
        ref = rollout(tcfg, problem, policy, problem.test.head(cfg.num_envs), record=True)
    assert td.batch_size == (cfg.num_envs, cfg.n_steps)
    torch.testing.assert_close(td["agents", "action"][..., 0], ref.u.transpose(0, 1))
    torch.testing.assert_close(td["next", "state"][:, -1, cfg.env.n_agents :], ref.x[-1])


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


@pytest.mark.parametrize("name", ["ph", "gru"])
def test_recurrent_replay_reproduces_the_collected_batch(name):
    """Before any update, PHPolicy in recurrent mode (as in the loss) replays each collected
    trajectory from its t = 0 state to the collected means, states and log-probabilities."""
    from torchrl.collectors import Collector
    from torchrl.modules import set_recurrent_mode

    cfg = tiny(policy=name, num_envs=4, max_steps=10, minibatch_envs=2)
    _, _, _, _, actor, env = _setup(cfg)
    with torch.random.fork_rng(), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        torch.manual_seed(0)
        # two episodes per trajectory: the replay must reset the state at the episode boundary
        collector = Collector(env, actor, frames_per_batch=4 * 20, total_frames=4 * 20)
        with set_interaction_type(InteractionType.RANDOM):
            data = next(iter(collector))
        collector.shutdown()
    assert data.batch_size == (4, 20) and data["is_init"][:, 10].all()
    recorded = data.get(("agents", "ph_state"))
    assert recorded[:, 1:].abs().sum() > 0
    scrambled = data.clone()  # the stored states after t = 0 are not read
    scrambled.get(("agents", "ph_state"))[:, 1:] = torch.randn_like(recorded[:, 1:])
    with torch.no_grad(), set_recurrent_mode(True):
        replay = actor(scrambled.clone())
        dist = actor.get_dist(scrambled.clone())
    torch.testing.assert_close(replay["agents", "loc"], data["agents", "loc"])
    torch.testing.assert_close(
        replay["next", "agents", "ph_state"], data["next", "agents", "ph_state"]
    )
    log_prob = dist.log_prob(data["agents", "action"])
    torch.testing.assert_close(log_prob, data["agents", "action_log_prob"].reshape(log_prob.shape))


# --------------------------------------------------------------------------- tiny runs
def _finite_losses(m):
    for k, v in m["final_losses"].items():
        assert v is not None and abs(v) < float("inf"), k
    for k in ("loss_objective", "loss_critic", "loss_entropy"):
        assert all(torch.isfinite(torch.tensor(m["history"][k]))), k


def _strict(text: str):
    def bad(token):
        raise AssertionError(f"not strict JSON: {token}")

    return json.loads(text, parse_constant=bad)


@pytest.mark.parametrize("algo", ["mappo", "ippo"])
def test_tiny_run_writes_the_run_folder(tmp_path, algo):
    cfg = tiny(algo=algo, frames=2 * FPB)
    rng = torch.get_rng_state()
    policy, m = train_rl(cfg, out=tmp_path, progress=False)
    assert torch.equal(torch.get_rng_state(), rng)  # the caller's global RNG is left alone
    on_disk = _strict((tmp_path / "metrics.json").read_text())
    assert "final_loss" not in m and "r_final_train" not in m  # RL has no fixed training set
    shared = (f for f in METRIC_FIELDS if f not in ("final_loss", "r_final_train"))
    for k in (*shared, "frames", "curve", "history"):
        assert k in on_disk, k
    assert on_disk["frames"] == 2 * FPB and on_disk["epochs"] == 2
    assert on_disk["curve"]["frames"] == [0, FPB, 2 * FPB]
    assert on_disk["r_final_test_mean_fine"] is None  # NaN (no fine check) is null in the file
    assert 0.0 <= on_disk["r_final_test_mean"] <= 1.0
    _finite_losses(on_disk)
    for name in ("config.json", "env.json", "policy.pt", "checkpoint.pt"):
        assert (tmp_path / name).exists(), name
    # every parameter moved, J (A) and Lambda (d) included: the loss replays the trajectories
    fresh = make_policy(cfg.direct_config(), build_problem(cfg.direct_config()).comm_graph)
    for (k, a), b in zip(policy.named_parameters(), fresh.parameters(), strict=True):
        assert not torch.equal(a, b), k
    # the folder gives back the configuration, the env and the trained policy
    assert load_config(tmp_path) == cfg
    env_json = _strict((tmp_path / "env.json").read_text())
    assert KuramotoConfig.from_json(env_json) == run_env_config(cfg)
    loaded = ph_policy.load_policy(tmp_path / "policy.pt")
    assert _same_parameters(policy, loaded)
    tcfg, again = load_policy_and_config(tmp_path)
    assert tcfg == cfg.direct_config() and _same_parameters(policy, again)
    # ... and the direct trainer's evaluation of it is the run's
    problem = build_problem(tcfg)
    assert evaluate(tcfg, problem, loaded)["r_final_test_mean"] == m["r_final_test_mean"]


def test_training_solves_are_counted_apart_from_the_evaluation():
    # the discrete-gradient solves of collection are training_dg_*, the final evaluation's dg_*
    cfg = tiny(controller_step="discrete_gradient")
    policy, m = train_rl(cfg, progress=False)
    assert m["training_dg_steps"] > 0 and m["training_dg_failed_steps"] == 0
    tcfg = cfg.direct_config()
    policy.solver_record.reset()
    again = evaluate(tcfg, build_problem(tcfg), policy)
    assert again["dg_steps"] == m["dg_steps"] > 0


@pytest.mark.parametrize("name", ["centralised_mlp", "distributed_mlp", "gru"])
def test_tiny_run_baselines(name):
    policy, m = train_rl(tiny(policy=name), progress=False)
    assert isinstance(policy, torch.nn.Module)
    _finite_losses(m)
    assert m["frames"] == FPB and m["policy"] == name


@pytest.mark.slow
def test_resume_gives_the_same_run(tmp_path, monkeypatch):
    cfg = tiny(frames=3 * FPB, checkpoint_every=1)
    ref, m_ref = train_rl(cfg, out=tmp_path / "ref", progress=False)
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
    cut = tmp_path / "cut"
    assert not (cut / "metrics.json").exists()
    # a damaged checkpoint: the run goes on from the previous one (batch 1) ...
    (cut / "checkpoint.pt").write_bytes(b"not a checkpoint")
    # ... to the uninterrupted run's parameters and numbers
    resumed, m = train_rl(cfg, out=cut, resume=True, progress=False)
    assert _same_parameters(ref, resumed)
    assert m["curve"] == m_ref["curve"] and m["history"] == m_ref["history"]
    assert m["curve"]["frames"] == [0, FPB, 2 * FPB, 3 * FPB]
    # a finished run can be extended (batch k does not depend on the budget), not shortened
    longer, _ = train_rl(
        cfg.replace(frames=4 * FPB), out=tmp_path / "ref", resume=True, progress=False
    )
    assert not _same_parameters(longer, ref)
    with pytest.raises(ValueError, match="cannot be shortened"):
        train_rl(cfg.replace(frames=FPB), out=tmp_path / "ref", resume=True, progress=False)


def test_out_folder_is_protected(tmp_path):
    out = tmp_path / "run"
    train_rl(tiny(), out=out, progress=False)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with pytest.raises(ValueError, match="already holds a run"):
        train_rl(tiny(), out=out, progress=False)
    with pytest.raises(ValueError, match="another configuration"):
        train_rl(tiny(lr=1e-3), out=out, resume=True, progress=False)
    with pytest.raises(ValueError, match="another configuration"):
        train_rl(tiny(n_agents=9, topology="square_lattice"), out=out, resume=True, progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before  # unchanged
    with pytest.raises(ValueError, match="no run there"):
        train_rl(tiny(), out=tmp_path / "empty", resume=True, progress=False)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        train_rl(tiny(), out=tmp_path / "file", progress=False)
    direct = tmp_path / "direct"
    direct.mkdir()
    (direct / "config.json").write_text(json.dumps(config_to_json(get_preset("paper"))))
    with pytest.raises(RunFileError, match="holds a TrainConfig run, not a RLConfig one"):
        train_rl(tiny(), out=direct, resume=True, progress=False)
    (direct / "config.json").write_text("{not json")
    with pytest.raises(RunFileError, match="config.json"):
        load_config(direct)
    with pytest.raises(TypeError, match="RLConfig"):
        train_rl(get_preset("paper"), progress=False)


# --------------------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    "changes, match",
    [
        ({"algo": "sac"}, "algo"),
        ({"policy": "mlp"}, "policy"),
        ({"topology": "ring"}, "topology"),
        ({"frames": 0}, "frames"),
        ({"lr": -1.0}, "lr"),
        ({"lr": "fast"}, "lr"),
        ({"gamma": 1.5}, "gamma"),
        ({"minibatch_envs": 5}, "divide"),
        ({"reward_mode": "team"}, "reward_mode"),
        ({"cost_on": "frequencies"}, "cost_on"),
        ({"init_log_std": float("nan")}, "init_log_std"),
        ({"topology": "square_lattice", "n_agents": 8}, "square"),
        ({"share_critic": 1}, "share_critic"),
        ({"max_steps": None}, "max_steps"),
        ({"resample_omega": True}, "resample_omega"),
        ({"epochs": 3}, "unknown"),
    ],
)
def test_bad_config_errors_at_construction(changes, match):
    with pytest.raises(ConfigError, match=match):
        get_rl_preset().replace(**changes)


def test_config_json_round_trip_and_bad_files():
    cfg = tiny(algo="ippo", reward_mode="global", policy="gru", share_critic=False)
    data = config_to_json(cfg)
    assert data["kind"] == "RLConfig"
    text = json.dumps(data, allow_nan=False)
    assert config_from_json(json.loads(text)) == cfg
    assert config_from_json(text) == cfg
    with pytest.raises(ConfigError, match="unknown field"):
        config_from_json({**data, "epochs": 3})
    with pytest.raises(ConfigError, match="run/config.json.*lr"):
        config_from_json({**data, "lr": -1.0}, source="run/config.json")
    with pytest.raises(ConfigError, match="kind"):
        config_from_json({k: v for k, v in data.items() if k != "kind"})


def _status(argv) -> int:
    """``main``'s exit status, returned or raised (an argument error exits through SystemExit)."""
    try:
        return main(argv)
    except SystemExit as err:
        return err.code


@pytest.mark.slow
def test_cli(tmp_path, capsys):
    run = tmp_path / "run"
    args = ["rl", "--algo", "ippo", "--policy", "distributed_mlp", "--frames", "80"]
    args += ["--n-agents", "9", "--topology", "square_lattice", "--num-envs", "4"]
    args += ["--max-steps", "20", "--minibatch-envs", "2", "--n-test", "8", "--no-fine-check"]
    assert _status([*args, "--out", str(run), "--no-progress"]) == 0
    m = json.loads((run / "metrics.json").read_text())
    assert m["frames"] == 80 and m["algo"] == "ippo" and m["policy"] == "distributed_mlp"
    cfg = load_config(run)
    assert cfg.env.n_agents == 9 and cfg.env.topology == "square_lattice" and not cfg.fine_check
    # --resume DIR needs no other flag; --frames extends the run
    assert _status(["rl", "--resume", str(run), "--frames", "160", "--no-progress"]) == 0
    assert json.loads((run / "metrics.json").read_text())["frames"] == 160
    capsys.readouterr()
    assert _status(["rl", "--resume", str(run), "--lr", "0.1"]) == 2
    assert "lr" in capsys.readouterr().err
    assert _status(["rl", "--algo", "ppo", "--out", str(tmp_path / "bad")]) == 2
    assert "algo" in capsys.readouterr().err
    assert _status(["rl", "--minibatch-envs", "5", "--out", str(tmp_path / "bad")]) == 2
    assert "minibatch_envs" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


# --------------------------------------------------------------------------- PettingZoo
def test_same_ppo_on_the_pettingzoo_wrapper():
    """The path of a PettingZoo user: the run's env through kuramoto_env.parallel_env and
    torchrl's PettingZooWrapper (all agents in one group), the trainer's actor, critic and PPO."""
    from torchrl.collectors import Collector
    from torchrl.envs import InitTracker, PettingZooWrapper, TransformedEnv
    from torchrl.envs.utils import MarlGroupMapType

    cfg = tiny(num_envs=1, minibatch_envs=1)
    tcfg = cfg.direct_config()
    problem = build_problem(tcfg)
    policy = make_policy(tcfg, problem.comm_graph)
    n, steps = cfg.env.n_agents, cfg.n_steps
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        par = kuramoto_env.parallel_env(config=run_env_config(cfg))
        base = PettingZooWrapper(par, group_map=MarlGroupMapType.ALL_IN_ONE_GROUP, seed=0)
    assert sorted(par.unwrapped.network.graph.edges) == sorted(problem.graph.edges)
    module, actor = make_actor(policy, cfg.env.dt, cfg.init_log_std)
    env = TransformedEnv(base, InitTracker())
    env.append_transform(module.make_tensordict_primer(env))
    obs_dim = env.full_observation_spec["agents", "observation"].shape[-1]
    critic = make_critic(obs_dim, n, centralised=True, seed=1)
    ppo = PPO(actor, critic, cfg, reward_scale=resolved_reward_scale(cfg))
    before = [p.detach().clone() for p in policy.parameters()]
    with torch.random.fork_rng(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.manual_seed(0)
        collector = Collector(env, actor, frames_per_batch=2 * steps, total_frames=4 * steps)
        for data in collector:
            data = ppo.prepare(data)
            assert data.batch_size == (1, 2 * steps)
            assert data["is_init"][0, steps].all()  # the second episode starts a fresh state
            assert torch.equal(data["agents", "ph_state"][0, steps], torch.zeros(n, 2))
            losses = ppo.update(data, torch.Generator().manual_seed(0))
            assert all(v == v and abs(v) < float("inf") for v in losses.values())
            collector.update_policy_weights_()
        collector.shutdown()
    assert any(not torch.equal(a, p) for a, p in zip(before, policy.parameters(), strict=True))


# --------------------------------------------------------------------------- docs/rl.md
@pytest.mark.slow
def test_rl_results_table_and_figure(tmp_path, monkeypatch):
    """The table shows each run's own numbers and "not run" for the others; prose is kept."""
    from experiments.paper import rl_results
    from experiments.paper.rl_results import rl_run_dir, write_rl_results

    # the constant-gain block: two gains on 4 held-out conditions (the N = 64 networks)
    monkeypatch.setattr(rl_results, "CONSTANT_GAINS", (0.0, 20.0))
    monkeypatch.setattr(rl_results, "CONSTANT_ICS", 4)

    runs, direct_runs = tmp_path / "runs", tmp_path / "direct"
    _, m = train_rl(tiny(), out=rl_run_dir(runs, "watts_strogatz", "mappo", "ph"), progress=False)
    # a direct run: its frames come from its own config.json (epochs x n_train x max_steps)
    d = direct_runs / "benchmark" / "ph" / "watts_strogatz"
    d.mkdir(parents=True)
    dcfg = get_preset("benchmark").replace(n_train=3, batch_size=0, epochs=7, max_steps=11)
    (d / "config.json").write_text(json.dumps(config_to_json(dcfg)))
    direct = {
        "epochs": 7, "r_final_test_mean": 0.99876, "r_final_test_min": 0.95,
        "r_hold_test_mean": 0.9991, "control_energy": 1234.5, "train_seconds": 3.25,
    }  # fmt: skip
    (d / "metrics.json").write_text(json.dumps(direct))
    doc = tmp_path / "rl.md"
    doc.write_text("# RL\n\nprose kept\n\n<!-- BEGIN rl table -->\nold\n<!-- END rl table -->\n")
    out, fig = write_rl_results(runs, direct_runs, doc, tmp_path / "figs", train_missing=False)
    text = out.read_text()
    assert "prose kept" in text and "\nold\n" not in text
    row = next(line for line in text.splitlines() if "| pH (ours) | MAPPO |" in line)
    assert f"{m['r_final_test_mean']:.5f}" in row and f"| {m['frames']:,} |" in row
    row = next(
        line for line in text.splitlines() if "| watts_strogatz | pH (ours) | direct" in line
    )
    assert "0.99876" in row and "0.95000" in row and f"| {7 * 3 * 11:,} |" in row
    assert "| square_lattice | pH (ours) | MAPPO | not run |" in text
    assert "| watts_strogatz | distributed GRU | direct | not run |" in text
    for topo in rl_results.RL_TOPOLOGIES:
        assert f"| {topo} | 0 |" in text and f"| {topo} | 20 |" in text
    assert fig.exists() and fig.stat().st_size > 0


def test_ctrl_c_writes_a_checkpoint_and_stops(tmp_path, monkeypatch):
    import signal

    from train import rl
    from train.runio import Interrupted

    real, calls = rl.PPO.update, []

    def update(self, data, generator):  # Ctrl-C while batch 2 is being learned from
        calls.append(1)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGINT)
        return real(self, data, generator)

    monkeypatch.setattr(rl.PPO, "update", update)
    with pytest.raises(Interrupted, match="after batch 2"):
        train_rl(tiny(frames=4 * FPB), out=tmp_path / "run", progress=False)
    assert torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)["epoch"] == 2
    assert not (tmp_path / "run" / "metrics.json").exists()

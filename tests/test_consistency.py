"""One source of truth: the PettingZoo, Gymnasium (single and vector) and TorchRL envs step the same
states to the same numbers (same seed or the same initial condition, same actions), through
divergence, truncation, noise, reset options and resampled ``omega``; and agree with the bare
physics."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

import kuramoto_env
from kuramoto_env.gym_env import KuramotoGymEnv, KuramotoVectorEnv
from kuramoto_env.torchrl import KuramotoTorchEnv

N = 6
STEPS = 12
BASE = dict(
    n_agents=N,
    topology="erdos_renyi",
    graph_params={"p": 0.6},
    graph_seed=2,
    dtype="float64",
    relative_phases=True,
    beta=1e-3,
    max_steps=50,
)


def _record():
    return {k: [] for k in ("state", "obs", "r", "reward", "terminated", "truncated", "reason")}


def _done(rec):
    return bool(rec["terminated"] and (rec["terminated"][-1] or rec["truncated"][-1]))


def _stack(rec):
    return {k: np.asarray(v) for k, v in rec.items()}


def run_pettingzoo(cfg, actions, seed, options):
    env = kuramoto_env.parallel_env(**cfg)
    agents = env.possible_agents
    obs, infos = env.reset(seed=seed, options=options)
    rec = _record()

    def add(obs, info):
        rec["state"].append(env.state())
        rec["obs"].append(np.stack([obs[a] for a in agents]))
        rec["r"].append([info["r_phase"], info["r_frequency"]])

    add(obs, infos[agents[0]])
    for u in actions:
        if not env.agents:
            break
        obs, rew, term, trunc, infos = env.step({a: u[i : i + 1] for i, a in enumerate(agents)})
        info = infos[agents[0]]
        assert all(infos[a] == info for a in agents)
        add(obs, info)
        rec["reward"].append([rew[a] for a in agents])
        rec["terminated"].append(term[agents[0]])
        rec["truncated"].append(trunc[agents[0]])
        rec["reason"].append("reason" in info)
    return _stack(rec), env.core


def run_gym(cfg, actions, seed, options):
    env = KuramotoGymEnv(**cfg)
    obs, info = env.reset(seed=seed, options=options)
    rec = _record()

    def add(obs, info):
        rec["state"].append(env.state())
        rec["obs"].append(obs)
        rec["r"].append([info["r_phase"], info["r_frequency"]])

    add(obs, info)
    for u in actions:
        if _done(rec):
            break
        obs, reward, term, trunc, info = env.step(u)
        assert reward == pytest.approx(info["agent_rewards"].sum(), rel=1e-12)
        add(obs, info)
        rec["reward"].append(info["agent_rewards"])
        rec["terminated"].append(term)
        rec["truncated"].append(trunc)
        rec["reason"].append("reason" in info)
    return _stack(rec), env.core


def run_vector(cfg, actions, seed, options, b=1, row=0):
    env = KuramotoVectorEnv(num_envs=b, **cfg)
    obs, infos = env.reset(seed=seed, options=options)
    rec = _record()

    def add(obs, infos):
        rec["state"].append(env.state()[row])
        rec["obs"].append(obs[row])
        rec["r"].append([infos["r_phase"][row], infos["r_frequency"][row]])

    add(obs, infos)
    for u in actions:
        if _done(rec):
            break
        obs, reward, term, trunc, infos = env.step(np.stack([u] * b))
        add(obs, infos)
        rec["reward"].append(infos["agent_rewards"][row])
        rec["terminated"].append(term[row])
        rec["truncated"].append(trunc[row])
        rec["reason"].append(bool(infos.get("_reason", np.zeros(b, bool))[row]))
    return _stack(rec), env.core


def run_torchrl(cfg, actions, seed, options, b=1, row=0):
    env = KuramotoTorchEnv(num_envs=b, **cfg)
    env.set_seed(seed)
    entries = {k: torch.as_tensor(np.asarray(v)).expand(b, N) for k, v in (options or {}).items()}
    td = env.reset(TensorDict(entries, [b]) if entries else None)
    rec = _record()

    def add(td):
        rec["state"].append(td["state"][row].numpy())
        rec["obs"].append(td["agents", "observation"][row].numpy())
        rec["r"].append([float(td["r_phase"][row, 0]), float(td["r_frequency"][row, 0])])

    add(td)
    for u in actions:
        if _done(rec):
            break
        td.set(("agents", "action"), torch.as_tensor(np.stack([u] * b))[..., None])
        nxt = env.step(td)["next"]
        add(nxt)
        rec["reward"].append(nxt["agents", "reward"][row, :, 0].numpy())
        rec["terminated"].append(bool(nxt["terminated"][row, 0]))
        rec["truncated"].append(bool(nxt["truncated"][row, 0]))
        rec["reason"].append(bool(nxt["terminated"][row, 0]))  # no strings in a tensordict
        td = nxt
    return _stack(rec), env.core


RUNNERS = {"gym": run_gym, "vector": run_vector, "torchrl": run_torchrl}


def assert_same(ref, other, name):
    assert set(ref) == set(other)
    for key in ref:
        assert ref[key].shape == other[key].shape, f"{name}: {key} {other[key].shape}"
    np.testing.assert_array_equal(other["terminated"], ref["terminated"], err_msg=name)
    np.testing.assert_array_equal(other["truncated"], ref["truncated"], err_msg=name)
    np.testing.assert_array_equal(other["reason"], ref["reason"], err_msg=name)
    # float64 physics everywhere; PettingZoo / Gymnasium outputs are float32
    for key in ("state", "obs"):
        np.testing.assert_allclose(other[key], ref[key], rtol=1e-6, atol=1e-6, err_msg=name)
    for key in ("r", "reward"):
        np.testing.assert_allclose(other[key], ref[key], rtol=1e-12, atol=1e-12, err_msg=name)


def _actions(low=-2.0, high=30.0, steps=STEPS, seed=0):
    return np.random.default_rng(seed).uniform(low, high, size=(steps, N))


def _options(plant, keys=("theta", "x", "omega")):
    rng = np.random.default_rng(1)
    ic = {
        "theta": rng.normal(0, 0.5, N),
        "omega": rng.normal(0, 0.2, N),
        "x": rng.normal(0, 0.3, N),
    }
    if plant == "first_order":
        keys = [k for k in keys if k != "x"]
    return {k: ic[k] for k in keys}


SCENARIOS = {
    # name: (config changes, actions, reset options)
    "options": ({}, _actions(), ("theta", "x", "omega")),
    "seed only": ({}, _actions(), ()),
    "theta option": ({}, _actions(), ("theta",)),
    "noise": ({"noise_std": 0.05}, _actions(), ()),
    "truncation": ({"max_steps": 5}, _actions(), ()),
    "divergence": (
        {"action_low": -1e4, "coupling": 5.0, "divergence_threshold": 10.0, "max_steps": None},
        np.full((300, N), -1e4),
        (),
    ),
    "resample omega": ({"resample_omega": True}, _actions(steps=4), ()),
    "resample omega, omega given": ({"resample_omega": True}, _actions(steps=4), ("omega",)),
    "fixed omega": ({"omega_seed": 3, "theta_dist": "uniform", "theta_scale": 2.0}, _actions(), ()),
}


@pytest.mark.parametrize("plant", ["second_order", "first_order"])
@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_front_ends_agree(scenario, plant):
    changes, actions, keys = SCENARIOS[scenario]
    cfg = dict(BASE, plant=plant, **changes)
    options = _options(plant, keys) if keys else None
    ref, ref_core = run_pettingzoo(cfg, actions, 7, options)
    assert np.ptp(ref["state"][-1]) > 0  # something moved
    assert ((ref["r"] >= 0) & (ref["r"] <= 1 + 1e-12)).all()
    for name, run in RUNNERS.items():
        out, core = run(cfg, actions, 7, options)
        assert_same(ref, out, name)
        # the same network: omega and K (given, resampled or drawn from the seed)
        torch.testing.assert_close(core.omega.reshape(N), ref_core.omega, rtol=0, atol=0)
        torch.testing.assert_close(core.coupling.reshape(1), ref_core.coupling, rtol=0, atol=0)
    if keys and "omega" in keys:
        np.testing.assert_allclose(ref_core.omega.numpy(), options["omega"], rtol=0, atol=0)
    if scenario == "truncation":
        assert ref["truncated"].tolist() == [False] * 4 + [True]
    if scenario == "divergence":
        assert ref["terminated"][-1] and ref["reason"][-1] and len(ref["terminated"]) < 300
        assert np.isfinite(ref["state"]).all() and np.isfinite(ref["reward"]).all()


def test_batched_front_ends_agree_with_each_other():
    """B = 3, noise and resampled omega: the native vector env and the TorchRL env draw alike."""
    cfg = dict(BASE, noise_std=0.05, resample_omega=True, max_steps=4)
    actions = _actions(steps=4)
    for row in range(3):
        vec, vec_core = run_vector(cfg, actions, 5, None, b=3, row=row)
        trl, trl_core = run_torchrl(cfg, actions, 5, None, b=3, row=row)
        assert_same(vec, trl, f"torchrl, network {row}")
    torch.testing.assert_close(vec_core.omega, trl_core.omega, rtol=0, atol=0)
    assert not torch.equal(vec_core.omega[0], vec_core.omega[1])


def test_partial_resets_draw_alike():
    """A partial reset draws the same numbers in the vector env and in the TorchRL env."""
    cfg = dict(BASE, resample_omega=True)
    vec = KuramotoVectorEnv(num_envs=3, **cfg, seed=2)
    trl = KuramotoTorchEnv(num_envs=3, **cfg, seed=2)
    vec.reset()
    td = trl.reset()
    np.testing.assert_allclose(vec.state(), td["state"].numpy(), rtol=1e-6)
    mask = np.array([True, False, True])
    vec.reset(options={"reset_mask": mask})
    td.set("_reset", torch.as_tensor(mask)[:, None])
    td = trl.reset(td, set_state=False)
    np.testing.assert_allclose(vec.state(), td["state"].numpy(), rtol=1e-6)
    torch.testing.assert_close(vec.core.omega, trl.omega, rtol=0, atol=0)


def test_vector_env_and_torchrl_step_and_maybe_reset_agree_over_autoresets():
    """Next-step autoreset (vector) and step_and_maybe_reset (TorchRL) make the same episodes."""
    cfg = dict(BASE, noise_std=0.02, max_steps=3)
    vec = KuramotoVectorEnv(num_envs=2, **cfg, seed=4)
    trl = KuramotoTorchEnv(num_envs=2, **cfg, seed=4)
    vec.reset()
    td = trl.reset()
    action = torch.full((2, N, 1), 3.0, dtype=torch.float64)
    vec_states, trl_states = [vec.state()], [td["state"].numpy()]
    for k in range(8):
        obs, _, term, trunc, _ = vec.step(np.full((2, N), 3.0))
        vec_states.append(vec.state())
        if k % 4 == 3:
            continue  # the vector env's autoreset step: TorchRL resets inside its step
        td.set(("agents", "action"), action)
        _, td = trl.step_and_maybe_reset(td)
        trl_states.append(td["state"].numpy())
    # TorchRL's root after a truncation is already the reset state, the vector env shows the
    # final state first: drop those from the vector env's record
    vec_states = [s for k, s in enumerate(vec_states) if k % 4 != 3]
    np.testing.assert_allclose(np.stack(vec_states), np.stack(trl_states), rtol=1e-6, atol=1e-7)


def test_front_ends_agree_with_the_bare_physics():
    for plant in ("second_order", "first_order"):
        for integrator in ("euler", "rk4"):
            cfg = dict(BASE, plant=plant, integrator=integrator)
            options = _options(plant)
            actions = _actions()
            ref, _ = run_pettingzoo(cfg, actions, 0, options)
            net = kuramoto_env.KuramotoProblem(**cfg)
            theta = torch.as_tensor(options["theta"])
            x = torch.as_tensor(options.get("x", options["omega"]))
            omega = torch.as_tensor(options["omega"])
            coupling = net.coupling_over_n(omega)
            for u in actions:
                theta, x = kuramoto_env.plant_step(
                    plant,
                    theta,
                    x,
                    torch.as_tensor(u),
                    omega,
                    net.edges,
                    coupling,
                    net.config.dt,
                    integrator,
                )
            final = np.concatenate([theta.numpy(), x.numpy()]).astype(np.float32)
            np.testing.assert_allclose(final, ref["state"][-1], rtol=1e-6)


def test_same_seed_same_sampled_network_across_front_ends():
    cfg = dict(n_agents=N, seed=11)
    pz = kuramoto_env.parallel_env(**cfg)
    pz.reset(seed=11)
    g = KuramotoGymEnv(**cfg)
    g.reset(seed=11)
    t = KuramotoTorchEnv(num_envs=1, **cfg)
    td = t.reset()
    np.testing.assert_array_equal(pz.state(), g.state())
    np.testing.assert_array_equal(pz.state(), td["state"][0].numpy())
    assert torch.equal(pz.core.omega, t.omega[0])

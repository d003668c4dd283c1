"""One source of truth: the PettingZoo, Gymnasium (single and vector) and TorchRL envs step the same
initial condition under the same actions to the same states, observations and rewards."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

import kuramoto_env
from kuramoto_env.gym_env import KuramotoGymEnv, KuramotoVectorEnv
from kuramoto_env.torchrl import KuramotoTorchEnv

N = 6
STEPS = 12


def _scenario(plant):
    rng = np.random.default_rng(0)
    ic = {"theta": rng.normal(0, 0.5, N), "omega": rng.normal(0, 0.2, N)}
    if plant == "second_order":
        ic["x"] = rng.normal(0, 0.3, N)
    actions = rng.uniform(-2.0, 30.0, size=(STEPS, N))
    return ic, actions


@pytest.mark.parametrize("plant", ["second_order", "first_order"])
@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_front_ends_agree(plant, integrator):
    cfg = dict(
        n_agents=N,
        topology="erdos_renyi",
        graph_params={"p": 0.6},
        plant=plant,
        integrator=integrator,
        dtype="float64",
        relative_phases=True,
        beta=1e-3,
        max_steps=50,
        graph_seed=2,
    )
    ic, actions = _scenario(plant)

    pz = kuramoto_env.parallel_env(**cfg)
    obs, _ = pz.reset(seed=0, options=ic)
    pz_states, pz_obs, pz_rew = [pz.state()], [np.stack(list(obs.values()))], []
    for u in actions:
        obs, rew, *_ = pz.step({a: u[i : i + 1] for i, a in enumerate(pz.possible_agents)})
        pz_states.append(pz.state())
        pz_obs.append(np.stack([obs[a] for a in pz.possible_agents]))
        pz_rew.append([rew[a] for a in pz.possible_agents])

    g = KuramotoGymEnv(**cfg)
    o, _ = g.reset(seed=0, options=ic)
    g_states, g_obs, g_rew = [g.state()], [o], []
    for u in actions:
        o, _, _, _, info = g.step(u)
        g_states.append(g.state())
        g_obs.append(o)
        g_rew.append(info["agent_rewards"])

    v = KuramotoVectorEnv(num_envs=2, **cfg)
    o, _ = v.reset(seed=0, options=ic)
    v_states, v_obs, v_rew = [v.state()[1]], [o[1]], []
    for u in actions:
        o, _, _, _, info = v.step(np.stack([u, u]))
        v_states.append(v.state()[1])
        v_obs.append(o[1])
        v_rew.append(info["agent_rewards"][1])

    t = KuramotoTorchEnv(num_envs=2, **cfg)
    state0 = np.concatenate([ic["theta"], ic.get("x", ic["omega"])])
    td = TensorDict(
        {
            "state": torch.as_tensor(np.stack([state0, state0])),
            "omega": torch.as_tensor(np.stack([ic["omega"], ic["omega"]])),
        },
        [2],
    )
    td = t.reset(td, set_state=True)
    t_states, t_obs, t_rew = [td["state"][1]], [td["agents", "observation"][1]], []
    for u in actions:
        td.set(("agents", "action"), torch.as_tensor(np.stack([u, u]))[..., None])
        td = t.step(td)
        t_rew.append(td["next", "agents", "reward"][1, :, 0])
        td = td["next"]
        t_states.append(td["state"][1])
        t_obs.append(td["agents", "observation"][1])

    ref_states = np.stack(pz_states)
    assert np.ptp(ref_states[-1]) > 0  # something moved
    for states in (g_states, v_states, [s.numpy().astype(np.float32) for s in t_states]):
        np.testing.assert_allclose(np.stack(states), ref_states, rtol=1e-6, atol=1e-7)
    # observations and rewards in float64 (Gym vs TorchRL), float32 (PettingZoo)
    np.testing.assert_allclose(np.stack(g_obs), np.stack(pz_obs), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.stack(v_obs), np.stack(g_obs), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(torch.stack(t_obs).numpy(), np.stack(g_obs), rtol=1e-6, atol=1e-7)
    for rew in (g_rew, v_rew, [r.numpy() for r in t_rew]):
        np.testing.assert_allclose(np.stack(rew), np.asarray(pz_rew), rtol=1e-12, atol=1e-12)
    # and the same as the bare physics with the initial condition
    net = pz.network
    theta = torch.as_tensor(ic["theta"])
    x = torch.as_tensor(ic.get("x", ic["omega"]))
    omega = torch.as_tensor(ic["omega"])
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
    np.testing.assert_allclose(
        np.concatenate([theta.numpy(), x.numpy()]).astype(np.float32), ref_states[-1], rtol=1e-6
    )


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

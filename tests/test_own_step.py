"""A pH controller carries its step: saved with it, run by every consumer unless told otherwise."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv

import kuramoto_env
import ph_policy
from kuramoto_env import order_parameter
from kuramoto_env.torchrl import KuramotoTorchEnv
from ph_policy import PortHamiltonianController, plant_gain
from ph_policy.torchrl import PHPolicy
from train.closed_loop import closed_loop_rollout
from train.config import TrainConfig
from train.direct import build_problem, make_policy
from train.evaluation import simulate

CFG = TrainConfig().replace(
    n_agents=8,
    topology="watts_strogatz",
    n_train=3,
    n_test=4,
    max_steps=12,
    dt=0.5,
    dtype="float64",
    controller_step="discrete_gradient",
)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A DG controller with weights far from their seeded values, saved and loaded."""
    data = build_problem(CFG)
    policy = make_policy(CFG, data.comm_graph)
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(2.0 * torch.randn(p.shape, generator=gen).to(p.dtype))
    path = ph_policy.save_policy(policy, tmp_path_factory.mktemp("own") / "policy.pt")
    return ph_policy.load_policy(path), data


def test_the_step_is_saved_and_loaded_with_the_controller(saved):
    loaded, _ = saved
    assert loaded.step_method == "discrete_gradient"
    assert loaded.constructor_args()["step_method"] == "discrete_gradient"
    assert PortHamiltonianController(np.ones((3, 3))).step_method == "discrete_gradient"
    with pytest.raises(ValueError, match="unknown step_method 'rk45'"):
        PortHamiltonianController(np.ones((3, 3)), step_method="rk45")


def test_a_file_without_a_step_loads_with_euler(tmp_path):
    # files written before the step was stored ran with the Euler step
    policy = PortHamiltonianController(np.ones((3, 3)), seed=1)
    path = ph_policy.save_policy(policy, tmp_path / "old.pt")
    payload = torch.load(path, weights_only=True)
    del payload["kwargs"]["step_method"]
    torch.save(payload, path)
    assert ph_policy.load_policy(path).step_method == "euler"


def test_every_front_end_runs_the_saved_step_with_the_trainers_numbers(saved):
    policy, data = saved
    env_cfg, dt, steps, n = CFG.env, CFG.env.dt, CFG.n_steps, CFG.env.n_agents
    cond = data.test
    theta0, x0 = cond.theta0.numpy(), cond.x0.numpy()
    with torch.no_grad():
        r_trainer = simulate(CFG, policy, hold_factor=1)["r_frequency"].numpy()  # (T+1, 4)
        own = closed_loop_rollout(policy, data.plant, cond.theta0, cond.x0, dt, steps)
        with pytest.warns(UserWarning, match="built with the 'discrete_gradient' step"):
            euler = closed_loop_rollout(
                policy, data.plant, cond.theta0, cond.x0, dt, steps, controller_step="euler"
            )
        # the test can fail: this controller's Euler loop ends elsewhere
        assert (own.x - euler.x).abs().max() > 1e-2
        np.testing.assert_allclose(order_parameter(own.x).numpy(), r_trainer[-1], atol=1e-12)

        par = kuramoto_env.parallel_env(config=env_cfg)
        r_pz = np.zeros_like(r_trainer)
        for s in range(len(cond)):
            obs, _ = par.reset(options={"theta": theta0[s], "x": x0[s]})
            xi, t = policy.initial_state(), 0
            r_pz[0, s] = order_parameter(torch.as_tensor(par.state()[n:]))
            while par.agents:
                y = torch.as_tensor(np.stack([obs[a][:1] for a in par.agents]))
                xi, u = policy.step(xi, y.to(xi.dtype), dt)
                gains = plant_gain(u).numpy()
                obs, _, _, _, _ = par.step({a: gains[i] for i, a in enumerate(par.agents)})
                t += 1
                r_pz[t, s] = order_parameter(torch.as_tensor(par.state()[n:]))

        vec = gym.make_vec(
            "kuramoto/sync-v0",
            num_envs=len(cond),
            vectorization_mode="vector_entry_point",
            config=env_cfg,
        )
        obs, _ = vec.reset(options={"theta": theta0, "x": x0})
        xi = policy.initial_state((len(cond),))
        r_vec = [order_parameter(torch.as_tensor(vec.unwrapped.state()[:, n:]))]
        for _ in range(steps):
            xi, u = policy.step(xi, torch.as_tensor(obs[..., :1]).to(xi.dtype), dt)
            obs, *_ = vec.step(plant_gain(u).squeeze(-1).numpy())
            r_vec.append(order_parameter(torch.as_tensor(vec.unwrapped.state()[:, n:])))
        r_vec_np = torch.stack(r_vec).numpy()

        base = KuramotoTorchEnv(num_envs=len(cond), config=env_cfg)
        module = PHPolicy(policy, dt=dt)
        assert module.method == "discrete_gradient"
        env = TransformedEnv(base, module.make_tensordict_primer(base))
        start = TensorDict({"state": torch.cat([cond.theta0, cond.x0], -1)}, [len(cond)])
        td = env.rollout(
            steps, module, tensordict=env.reset(start, set_state=True), auto_reset=False
        )
        states = torch.cat([td["state"][:, :1], td["next", "state"]], dim=1)
        r_trl = order_parameter(states[..., n:]).T.numpy()
    r_euler = order_parameter(euler.x).numpy()
    assert np.abs(r_euler - r_trainer).max() > 1e-2
    for r in (r_pz, r_vec_np, r_trl):  # the envs observe in float32
        np.testing.assert_allclose(r, r_trainer, atol=1e-4)


def test_told_otherwise_the_consumers_say_so(saved):
    policy, _ = saved
    with pytest.warns(UserWarning, match="running it with 'euler' as told"):
        PHPolicy(policy, dt=0.5, method="euler")
    with pytest.warns(UserWarning, match="running it with 'rk4' as told"):
        ph_policy.l2_gain(policy, 4, 0.5, method="rk4", restarts=1, iterations=0)
    with pytest.raises(ValueError, match="unknown step method 'rk45'"):
        PHPolicy(policy, dt=0.5, method="rk45")

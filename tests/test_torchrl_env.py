import warnings

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

import kuramoto_env
from kuramoto_env.torchrl import KuramotoTorchEnv

SMALL = {"n_agents": 6, "topology": "watts_strogatz", "graph_params": {"k": 2, "p": 0.0}}


def _const_policy(env, value=1.0):
    def policy(td):
        td.set(("agents", "action"), torch.full((env.num_envs, env.n_agents, 1), value))
        return td

    return policy


@pytest.mark.parametrize(
    "extra",
    [
        {},
        {"plant": "first_order", "relative_phases": True},
        {"dtype": "float64", "integrator": "rk4"},
    ],
)
def test_check_env_specs(extra):
    env = KuramotoTorchEnv(num_envs=3, **SMALL, **extra, seed=0)
    check_env_specs(env)


def test_keys_and_shapes():
    env = KuramotoTorchEnv(num_envs=4, **SMALL, seed=0)
    assert env.batch_size == torch.Size([4])
    td = env.rollout(5, _const_policy(env))
    assert td["agents", "observation"].shape == (4, 5, 6, env.network.obs_dim)
    assert td["agents", "action"].shape == (4, 5, 6, 1)
    assert td["next", "agents", "reward"].shape == (4, 5, 6, 1)
    assert td["next", "state"].shape == (4, 5, 12)
    for key in ("done", "terminated", "truncated"):
        assert td["next", key].shape == (4, 5, 1) and td["next", key].dtype == torch.bool
    assert env.reward_keys == [("agents", "reward")]
    assert env.action_keys == [("agents", "action")]


def test_truncation_and_partial_reset():
    env = KuramotoTorchEnv(num_envs=3, **SMALL, max_steps=4, seed=1)
    td = env.reset()
    policy = _const_policy(env)
    for _ in range(3):
        _, td = env.step_and_maybe_reset(policy(td))
    assert (td["step_count"] == 3).all()
    # partial reset of network 1 only
    td.set("_reset", torch.tensor([[False], [True], [False]]))
    before = td["state"].clone()
    out = env.reset(td, set_state=False)
    assert out["step_count"].squeeze(-1).tolist() == [3, 0, 3]
    torch.testing.assert_close(out["state"][[0, 2]], before[[0, 2]])
    assert not torch.equal(out["state"][1], before[1])
    r = env.rollout(10, policy, break_when_any_done=False)
    trunc = r["next", "truncated"].squeeze(-1)
    assert trunc.any() and not r["next", "terminated"].any()
    # after a truncation, the next step starts a fresh episode
    counts = r["next", "step_count"].squeeze(-1)
    assert counts.max() <= 4


def test_set_state_and_omega_reset():
    env = KuramotoTorchEnv(num_envs=2, n_agents=4, plant="first_order", seed=0)
    theta = torch.tensor([[0.1, -0.2, 0.3, 0.0], [0.5, 0.4, -0.1, 0.2]])
    omega = torch.tensor([[0.3, -0.1, 0.2, -0.4], [0.0, 0.1, -0.1, 0.0]])
    td = TensorDict({"state": torch.cat([theta, theta], -1), "omega": omega}, [2])
    out = env.reset(td, set_state=True)
    torch.testing.assert_close(out["state"][:, :4], theta)
    torch.testing.assert_close(out["state"][:, 4:], omega)  # first-order x(0) = omega
    kc = kuramoto_env.critical_coupling(env.network.graph, omega[1].double())
    assert float(env.coupling[1]) * 4 == pytest.approx(0.1 * kc, rel=1e-5)


def test_seeding_is_deterministic_and_local():
    torch.manual_seed(0)
    a = KuramotoTorchEnv(num_envs=2, **SMALL, noise_std=0.01, seed=3)
    torch.manual_seed(1)
    b = KuramotoTorchEnv(num_envs=2, **SMALL, noise_std=0.01, seed=3)
    ra = a.rollout(12, _const_policy(a, 2.0))
    rb = b.rollout(12, _const_policy(b, 2.0))
    assert torch.equal(ra["next", "state"], rb["next", "state"])
    a.set_seed(4)
    rc = a.rollout(12, _const_policy(a, 2.0))
    assert not torch.equal(ra["next", "state"], rc["next", "state"])
    # the global RNG is untouched
    g = torch.random.get_rng_state()
    KuramotoTorchEnv(num_envs=2, **SMALL, seed=5).rollout(3, _const_policy(b))
    assert torch.equal(g, torch.random.get_rng_state())


def test_rollout_is_differentiable():
    env = KuramotoTorchEnv(num_envs=3, **SMALL, dtype="float64", seed=0)
    obs_dim = env.network.obs_dim
    net = torch.nn.Linear(obs_dim, 1, dtype=torch.float64)
    with torch.no_grad():
        net.bias.fill_(2.0)
    policy = TensorDictModule(
        net, in_keys=[("agents", "observation")], out_keys=[("agents", "action")]
    )
    td = env.rollout(8, policy)
    ret = td["next", "agents", "reward"].sum()
    ret.backward()
    assert net.weight.grad is not None and net.weight.grad.abs().sum() > 0
    assert net.bias.grad is not None and net.bias.grad.abs() > 0
    assert torch.isfinite(net.weight.grad).all()


def test_divergence_terminates():
    env = KuramotoTorchEnv(
        num_envs=2,
        n_agents=8,
        action_low=-1e4,
        coupling=5.0,
        divergence_threshold=10.0,
        max_steps=None,
        seed=0,
    )
    r = env.rollout(300, _const_policy(env, -1e4))
    assert r["next", "terminated"][:, -1].all()
    assert torch.isfinite(r["next", "agents", "reward"]).all()
    assert torch.isfinite(r["next", "agents", "observation"]).all()


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_action_names_network_and_agent(bad):
    env = KuramotoTorchEnv(num_envs=3, **SMALL, seed=0)
    td = env.reset()
    action = torch.ones(3, env.n_agents, 1)
    action[2, 4, 0] = bad
    td["agents", "action"] = action
    with pytest.raises(ValueError, match=r"agent 'oscillator_4' \(network 2\)"):
        env.step(td)
    action[2, 4, 0] = 1e9  # finite and out of bounds: clamped, not an error
    env.step(td)


def test_pettingzoo_wrapper_rollout():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = PettingZooWrapper(
            kuramoto_env.parallel_env(**SMALL, max_steps=5), return_state=True, seed=0
        )
        check_env_specs(env)
        td = env.rollout(8, break_when_any_done=False)
    assert td["oscillator", "observation"].shape[:2] == (8, 6)
    assert td["next", "state"].shape == (8, 12)
    assert td["next", "done"][4].all()  # truncated after max_steps


def test_bad_num_envs():
    with pytest.raises(ValueError, match="num_envs"):
        KuramotoTorchEnv(num_envs=0, n_agents=4)
    assert np.isfinite(KuramotoTorchEnv(num_envs=1, n_agents=4).reset()["state"].numpy()).all()


def _cross_device(device):
    cfg = dict(SMALL, dtype="float64", seed=0)
    cpu = KuramotoTorchEnv(num_envs=2, **cfg)
    other = KuramotoTorchEnv(num_envs=2, **cfg, device=device)
    check_env_specs(other)
    s0 = cpu.reset()["state"]

    def run(env):
        dev = env.device
        start = TensorDict({"state": s0.to(dev), "omega": cpu.omega.to(dev)}, [2], device=dev)

        def policy(td):
            td.set(
                ("agents", "action"), torch.full((2, 6, 1), 3.0, dtype=torch.float64, device=dev)
            )
            return td

        td = env.reset(start, set_state=True)
        return env.rollout(6, policy, tensordict=td, auto_reset=False)["next", "state"].cpu()

    torch.testing.assert_close(run(other), run(cpu))


def test_explicit_cpu_device():
    _cross_device("cpu")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    _cross_device("cuda")


def test_order_parameters_are_outputs():
    env = KuramotoTorchEnv(num_envs=3, **SMALL, dtype="float64", seed=0)
    assert env.observation_spec["r_phase"].shape == (3, 1)
    assert env.observation_spec["r_frequency"].shape == (3, 1)
    td = env.rollout(4, _const_policy(env, 2.0))
    for root in (td, td["next"]):
        theta, x = env.theta_x(root)
        torch.testing.assert_close(root["r_phase"][..., 0], kuramoto_env.order_parameter(theta))
        torch.testing.assert_close(root["r_frequency"][..., 0], kuramoto_env.order_parameter(x))
        assert ((root["r_phase"] >= 0) & (root["r_phase"] <= 1 + 1e-12)).all()


def test_reset_entries_theta_x_omega():
    env = KuramotoTorchEnv(num_envs=2, n_agents=4, seed=0)
    theta = torch.tensor([0.1, -0.2, 0.3, 0.0])
    x = torch.tensor([[0.5, 0.4, -0.1, 0.2], [0.0, 0.1, 0.0, -0.1]])
    out = env.reset(TensorDict({"theta": theta.expand(2, 4), "x": x}, [2]))
    torch.testing.assert_close(out["state"], torch.cat([theta.expand(2, 4), x], -1))
    with pytest.raises(ValueError, match="NaN"):
        env.reset(TensorDict({"theta": torch.full((2, 4), float("nan"))}, [2]))
    with pytest.raises(ValueError, match="shape"):
        env.reset(TensorDict({"omega": torch.zeros(2, 3)}, [2]))
    first = KuramotoTorchEnv(num_envs=2, n_agents=4, plant="first_order", seed=0)
    with pytest.raises(ValueError, match="first-order"):
        first.reset(TensorDict({"x": x}, [2]))

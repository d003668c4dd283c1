import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import kuramoto_env  # noqa: F401  (registers KuramotoSync-v0)
from kuramoto_env.gym_env import KuramotoGymEnv, KuramotoVectorEnv

SMALL = {"n_agents": 6, "topology": "watts_strogatz", "graph_params": {"k": 2, "p": 0.0}}


def test_check_env_passes():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(KuramotoGymEnv(**SMALL), skip_render_check=True)
        check_env(KuramotoGymEnv(n_agents=4, plant="first_order", relative_phases=True))


def _episode_length(env, action, limit=200):
    env.reset(seed=0)
    for k in range(1, limit + 1):
        _, reward, term, trunc, info = env.step(action)
        assert np.isfinite(reward) and not term
        assert reward == pytest.approx(info["agent_rewards"].sum())
        if trunc:
            return k
    return None


def test_registry_make_and_episode_limit():
    env = gym.make("kuramoto_env:KuramotoSync-v0", n_agents=4)
    # the env truncates itself after max_steps (29 by default): no TimeLimit from the registry
    assert env.spec.max_episode_steps is None and env.unwrapped.config.max_steps == 29
    assert env.action_space.shape == (4,)
    assert env.observation_space.shape == (4, env.unwrapped.network.obs_dim)
    assert _episode_length(env, np.ones(4, np.float32)) == 29


def test_make_max_steps_sets_the_episode_length():
    env = gym.make("KuramotoSync-v0", n_agents=4, max_steps=50)
    assert _episode_length(env, np.ones(4, np.float32)) == 50
    for kwargs in ({"max_steps": 50}, {"max_episode_steps": 50}):
        venv = gym.make_vec(
            "KuramotoSync-v0",
            num_envs=2,
            vectorization_mode="vector_entry_point",
            n_agents=4,
            **kwargs,
        )
        venv.reset(seed=0)
        flags = [venv.step(np.ones((2, 4)))[3].copy() for _ in range(50)]
        assert [f.all() for f in flags] == [False] * 49 + [True]
    with pytest.raises(ValueError, match="not both"):
        KuramotoVectorEnv(num_envs=2, n_agents=4, max_steps=5, max_episode_steps=6)


def test_bad_actions():
    env = KuramotoGymEnv(n_agents=4)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.ones(3))
    with pytest.raises(ValueError, match="oscillator_2"):
        env.step(np.array([1.0, 1.0, np.nan, 1.0]))


def test_make_vec_is_native_and_batched():
    venv = gym.make_vec(
        "KuramotoSync-v0", num_envs=3, vectorization_mode="vector_entry_point", n_agents=4
    )
    assert isinstance(venv, KuramotoVectorEnv)
    assert venv.observation_space.shape == (3, 4, venv.network.obs_dim)
    assert venv.action_space.shape == (3, 4)
    obs, _ = venv.reset(seed=0)
    assert venv.observation_space.contains(obs)
    flags = []
    for _ in range(31):
        obs, rew, term, trunc, info = venv.step(np.ones((3, 4), np.float32))
        flags.append(trunc.copy())
        assert rew.shape == (3,) and info["agent_rewards"].shape == (3, 4)
    # truncation after the default max_steps, then a next-step autoreset with reward 0
    assert flags[28].all() and not flags[29].any()


def test_vector_env_seeding_and_reset_mask():
    a = KuramotoVectorEnv(num_envs=2, **SMALL)
    b = KuramotoVectorEnv(num_envs=2, **SMALL)
    oa, _ = a.reset(seed=4)
    ob, _ = b.reset(seed=4)
    np.testing.assert_array_equal(oa, ob)
    for _ in range(5):
        oa = a.step(np.full((2, 6), 3.0))[0]
        ob = b.step(np.full((2, 6), 3.0))[0]
    np.testing.assert_array_equal(oa, ob)
    before = a.state()
    a.reset(options={"reset_mask": np.array([False, True])})
    after = a.state()
    np.testing.assert_array_equal(before[0], after[0])
    assert not np.array_equal(before[1], after[1])


def test_vector_divergence_flags():
    venv = KuramotoVectorEnv(
        num_envs=2,
        n_agents=8,
        action_low=-1e4,
        coupling=5.0,
        divergence_threshold=10.0,
        max_steps=None,
    )
    venv.reset(seed=0)
    u = np.array([[-1e4] * 8, [1.0] * 8])
    for _ in range(300):
        obs, rew, term, trunc, info = venv.step(u)
        if term.any():
            break
    assert term.tolist() == [True, False]
    assert info["diverged"][0] and info["_diverged"][0]
    assert np.isfinite(obs).all() and np.isfinite(rew).all()


def test_rgb_render():
    env = KuramotoGymEnv(n_agents=4, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.ones(4))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape[2] == 3
    env.close()


def test_make_without_import_registers_through_module_prefix():
    import subprocess
    import sys

    code = (
        "import gymnasium as gym, sys; "
        "env = gym.make('kuramoto_env:KuramotoSync-v0', n_agents=4); "
        "assert env.unwrapped.config.max_steps == 29; "
        "assert 'kuramoto_env' in sys.modules; print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"

import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import kuramoto_env  # registers kuramoto/sync-v0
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
    env = gym.make("kuramoto_env:kuramoto/sync-v0", n_agents=4)
    # the env truncates itself after max_steps (29 by default): no TimeLimit from the registry
    assert env.spec.max_episode_steps is None and env.unwrapped.config.max_steps == 29
    assert env.action_space.shape == (4,)
    assert env.observation_space.shape == (4, env.unwrapped.network.obs_dim)
    assert _episode_length(env, np.ones(4, np.float32)) == 29


def test_make_max_steps_sets_the_episode_length():
    env = gym.make("kuramoto/sync-v0", n_agents=4, max_steps=50)
    assert _episode_length(env, np.ones(4, np.float32)) == 50
    for kwargs in ({"max_steps": 50}, {"max_episode_steps": 50}):
        venv = gym.make_vec(
            "kuramoto/sync-v0",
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
        "kuramoto/sync-v0", num_envs=3, vectorization_mode="vector_entry_point", n_agents=4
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


def test_make_without_import_registers_through_module_prefix(monkeypatch):
    # as in a fresh process: the package not imported yet and the id not registered
    for name in [m for m in sys.modules if m == "kuramoto_env" or m.startswith("kuramoto_env.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.delitem(gym.registry, "kuramoto/sync-v0")
    env = gym.make("kuramoto_env:kuramoto/sync-v0", n_agents=4)
    assert "kuramoto_env" in sys.modules and "kuramoto/sync-v0" in gym.registry
    assert env.unwrapped.config.max_steps == 29


def test_vector_env_seeding_against_sync_mode():
    """Documented: one generator for the batch (sync mode seeds sub-env i with seed + i)."""
    cfg = dict(SMALL, noise_std=0.01, max_steps=3)
    native = gym.make_vec("kuramoto/sync-v0", 3, vectorization_mode="vector_entry_point", **cfg)
    sync = gym.make_vec("kuramoto/sync-v0", 3, vectorization_mode="sync", **cfg)
    native.reset(seed=5)
    sync.reset(seed=5)
    # sync: sub-env i is the single env seeded 5 + i
    for i, sub in enumerate(sync.envs):
        single = KuramotoGymEnv(**cfg)
        single.reset(seed=5 + i)
        np.testing.assert_array_equal(sub.unwrapped.state(), single.state())
    # native: the whole batch from one generator seeded 5 (omega, then theta(0), then x(0))
    net = native.network
    gen = kuramoto_env.new_generator(5)
    omega = net.sample_omega((3,), gen)
    theta, x = net.sample_initial_state((3,), gen, omega)
    np.testing.assert_array_equal(native.state(), torch.cat([theta, x], -1).numpy())
    assert not np.array_equal(native.state(), np.stack([s.unwrapped.state() for s in sync.envs]))


def test_one_network_vector_env_is_the_sync_vector_env():
    """B = 1: the same numbers as a sync vector env, autoresets, noise and infos included."""
    cfg = dict(SMALL, noise_std=0.01, max_steps=3)
    native = gym.make_vec("kuramoto/sync-v0", 1, vectorization_mode="vector_entry_point", **cfg)
    sync = gym.make_vec("kuramoto/sync-v0", 1, vectorization_mode="sync", **cfg)
    outs = [env.reset(seed=2) for env in (native, sync)]
    rng = np.random.default_rng(0)
    for _ in range(8):
        u = rng.uniform(0, 5, (1, 6)).astype(np.float32)
        outs = [env.step(u) for env in (native, sync)]
        (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) = outs
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        assert te1.tolist() == te2.tolist() and tr1.tolist() == tr2.tolist()
        for key in ("r_phase", "r_frequency", "agent_rewards"):
            # a key no sub-env reported is missing in sync mode, masked out here
            mask = i2.get(f"_{key}", np.zeros(1, bool))
            np.testing.assert_array_equal(i1[f"_{key}"], mask)
            if mask.any():
                np.testing.assert_allclose(i1[key][mask], i2[key][mask])


def test_infos_hold_the_order_parameters():
    env = KuramotoGymEnv(**SMALL, dtype="float64")
    _, info = env.reset(seed=0)
    venv = KuramotoVectorEnv(num_envs=2, **SMALL, dtype="float64")
    _, infos = venv.reset(seed=0)
    for _ in range(3):
        core = env.core
        assert info["r_phase"] == pytest.approx(float(kuramoto_env.order_parameter(core.theta)))
        assert info["r_frequency"] == pytest.approx(float(kuramoto_env.order_parameter(core.x)))
        np.testing.assert_allclose(
            infos["r_phase"], kuramoto_env.order_parameter(venv.core.theta).numpy()
        )
        assert infos["r_frequency"].shape == (2,) and infos["_r_frequency"].all()
        info = env.step(np.ones(6))[4]
        infos = venv.step(np.ones((2, 6)))[4]


def test_vector_render_returns_one_frame_per_network():
    venv = KuramotoVectorEnv(num_envs=3, n_agents=4, render_mode="rgb_array")
    venv.reset(seed=0)
    venv.step(np.ones((3, 4)))
    frames = venv.render()
    assert isinstance(frames, tuple) and len(frames) == 3
    for frame in frames:
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert not np.array_equal(frames[0], frames[1])  # different networks, different pictures
    venv.close()
    assert KuramotoVectorEnv(num_envs=2, n_agents=4).render() is None


ASYNC_AFTER_STEPS = """
import gymnasium as gym
import kuramoto_env

env = gym.make("kuramoto/sync-v0", n_agents=256)  # large enough for torch's thread pool
env.reset(seed=0)
for _ in range(3):
    env.step(env.action_space.sample())
vec = gym.make_vec("kuramoto/sync-v0", num_envs=2, vectorization_mode="async", n_agents=256)
vec.reset(seed=0)
for _ in range(3):
    vec.step(vec.action_space.sample())
vec.close()
print("stepped")
"""


@pytest.mark.slow
def test_async_vector_env_after_stepping_an_env_in_the_parent():
    """Forked workers must not inherit torch's started thread pool (they used to hang)."""
    import subprocess
    import sys

    env = {"OMP_NUM_THREADS": "2", "PATH": ""}  # a pool of two threads, as on this machine
    out = subprocess.run(
        [sys.executable, "-c", ASYNC_AFTER_STEPS], capture_output=True, text=True, timeout=120,
        env=env,
    )  # fmt: skip
    assert out.returncode == 0 and "stepped" in out.stdout, out.stderr[-2000:]

"""The episode core (kuramoto_env.episode.EpisodeCore): the documented order of random draws,
partial resets, reset options, the episode end and the next-step autoreset."""

import numpy as np
import pytest
import torch

from kuramoto_env import EpisodeCore, KuramotoProblem, new_generator

N, B = 5, 4
CFG = dict(n_agents=N, topology="complete", dtype="float64")


def _core(batch_shape=(B,), **changes):
    return EpisodeCore(KuramotoProblem(**CFG, **changes), batch_shape)


@pytest.mark.parametrize("theta_dist", ["normal", "uniform"])
def test_draw_order(theta_dist):
    """seed: omega (B, N); a reset of k networks: [omega (k, N)], theta (k, N), x (k, N); a
    step: w (B, N)."""
    core = _core(resample_omega=True, noise_std=0.1, theta_dist=theta_dist, seed=3)
    net, gen = core.net, new_generator(3)
    torch.testing.assert_close(core.omega, net.sample_omega((B,), gen), rtol=0, atol=0)
    core.reset()
    omega = net.sample_omega((B,), gen)
    theta, x = net.draw_initial_state((B,), gen)
    torch.testing.assert_close(core.omega, omega, rtol=0, atol=0)
    torch.testing.assert_close(core.theta, theta, rtol=0, atol=0)
    torch.testing.assert_close(core.x, x, rtol=0, atol=0)
    mask = torch.tensor([False, True, False, True])
    core.reset(mask=mask)
    omega[mask] = net.sample_omega((2,), gen)
    theta[mask], x[mask] = net.draw_initial_state((2,), gen)
    torch.testing.assert_close(core.omega, omega, rtol=0, atol=0)
    torch.testing.assert_close(core.theta, theta, rtol=0, atol=0)
    torch.testing.assert_close(core.x, x, rtol=0, atol=0)
    u = torch.full((B, N), 2.0, dtype=torch.float64)
    out = core.step(u)
    w = net.draw_disturbance((B,), gen)
    expected = net.step(theta, x, u, omega, net.coupling_over_n(omega), w=w)
    torch.testing.assert_close((out.theta, out.x), expected, rtol=0, atol=0)
    # the same law as KuramotoProblem.sample_initial_state of a whole batch
    one = _core(theta_dist=theta_dist, seed=9)
    one.reset()
    gen = new_generator(9)
    omega = one.net.sample_omega((B,), gen)
    ref = one.net.sample_initial_state((B,), gen, omega)
    torch.testing.assert_close((one.theta, one.x), ref, rtol=0, atol=0)


def test_one_network_is_a_batch_of_one():
    single, batch = _core((), seed=4, noise_std=0.1), _core((1,), seed=4, noise_std=0.1)
    for core in (single, batch):
        core.reset()
        core.step(torch.ones(core.batch_shape + (N,), dtype=torch.float64))
    assert single.theta.shape == (N,) and single.coupling.shape == (1,)
    torch.testing.assert_close(single.theta, batch.theta[0], rtol=0, atol=0)
    torch.testing.assert_close(single.x, batch.x[0], rtol=0, atol=0)


def test_fixed_omega_ignores_the_seed():
    a, b = _core(omega_seed=1, seed=2), _core(omega_seed=1, seed=3)
    torch.testing.assert_close(a.omega, b.omega, rtol=0, atol=0)
    assert torch.equal(a.omega[0], a.omega[1])  # one omega for every network
    a.reset()
    b.reset()
    assert not torch.equal(a.theta, b.theta)  # the initial conditions still follow the seed


def test_reset_options():
    core = _core(resample_omega=True, seed=0)
    w = np.linspace(-0.3, 0.3, N)
    theta = np.arange(B * N, dtype=float).reshape(B, N) / 10
    core.reset(options={"omega": w, "theta": theta})
    np.testing.assert_array_equal(core.omega.numpy(), np.broadcast_to(w, (B, N)))
    np.testing.assert_array_equal(core.theta.numpy(), theta)
    k = core.net.coupling(torch.as_tensor(w)) / N
    torch.testing.assert_close(core.coupling, k.expand(B, 1), rtol=0, atol=0)
    # options only for the reset networks; omega stays as given with resample_omega
    mask = np.array([True, False, False, False])
    core.reset(options={"theta": np.zeros(N)}, mask=mask)
    assert (core.theta[0] == 0).all() and torch.equal(core.theta[1:], torch.as_tensor(theta[1:]))
    assert torch.equal(core.omega[1:], torch.as_tensor(w).expand(B - 1, N))
    for bad, word in [
        ({"theta": np.zeros(N + 1)}, "shape"),
        ({"x": np.full(N, np.inf)}, "NaN or inf"),
        ({"omega": "abc"}, "numbers"),
    ]:
        with pytest.raises(ValueError, match=word):
            core.reset(options=bad)
    with pytest.warns(UserWarning, match="ignored"):
        core.reset(options={"thetas": np.zeros(N)})
    with pytest.raises(ValueError, match="first-order"):
        _core(plant="first_order").reset(options={"x": np.zeros(N)})
    with pytest.raises(ValueError, match="mask"):
        core.reset(mask=np.ones(B + 1, bool))
    with pytest.raises(ValueError, match="seed"):
        core.seed(1.5)


def test_divergence_and_truncation():
    core = _core(coupling=5.0, action_low=-1e4, divergence_threshold=10.0, max_steps=3, seed=0)
    core.reset()
    u = torch.ones(B, N, dtype=torch.float64)
    u[0] = -1e4  # network 0 blows up
    out = core.step(u)
    assert out.terminated.tolist() == [True, False, False, False]
    assert out.any_terminated and out.reasons[0] and out.reasons[1:] == [None] * 3
    assert torch.isfinite(out.reward).all() and (out.x.abs() <= 10.0).all()
    out = core.advance(core.theta, core.x, u, torch.full((B,), 2))
    assert out.truncated.tolist() == [False, True, True, True]  # network 0 diverged instead


def test_next_step_autoreset():
    core = EpisodeCore(KuramotoProblem(**CFG, max_steps=2, seed=1), (B,), autoreset=True)
    core.reset()
    u = torch.ones(B, N, dtype=torch.float64)
    core.step(u)
    mask = torch.tensor([True, False, False, False])
    core.reset(mask=mask)  # network 0 restarts: its episode ends one step later
    out = core.step(u)
    assert out.truncated.tolist() == [False, True, True, True] and out.reset is None
    out = core.step(u)  # networks 1..3 are reset instead of stepped, network 0 truncates
    assert out.reset.tolist() == [False, True, True, True]
    assert out.truncated.tolist() == [True, False, False, False]
    assert (out.reward[1:] == 0).all() and out.steps.tolist() == [2, 0, 0, 0]

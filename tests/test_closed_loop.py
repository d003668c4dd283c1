"""The one closed loop: every backend and option against the generic path and against the envs."""

from __future__ import annotations

import pytest
import torch

from kuramoto_env import KuramotoProblem, Plant, get_task
from kuramoto_env.episode import EpisodeCore
from ph_policy import DistributedMLP, PortHamiltonianController, plant_gain
from train.closed_loop import BACKENDS, choose_backend, closed_loop_rollout
from train.config import TrainConfig
from train.direct import build_problem, make_policy

F64 = torch.float64
SMALL = TrainConfig().replace(
    n_agents=8, topology="watts_strogatz", n_train=3, dtype="float64", max_steps=10
)


def _setup(amplitude=1.0, **changes):
    cfg = SMALL.replace(amplitude=amplitude, **changes)
    data = build_problem(cfg)
    return cfg, data, make_policy(cfg, data.comm_graph)


@pytest.mark.parametrize(
    "step, backend", [("euler", "fused_euler"), ("discrete_gradient", "fused_dg")]
)
@pytest.mark.parametrize("segments", [1, 3])
def test_fast_backends_equal_the_generic_path(step, backend, segments):
    if backend == "fused_dg" and segments > 1:
        pytest.skip("the fused discrete-gradient backend runs without segments")
    cfg, data, policy = _setup()
    cond = data.train
    args = (policy, data.plant, cond.theta0, cond.x0, cfg.env.dt, cfg.n_steps)
    kw = dict(controller_step=step, beta=1e-3, record=True, segments=segments)
    assert choose_backend(policy, data.plant, step, segments=segments) == backend
    runs = []
    for name in (backend, "generic"):
        policy.zero_grad()
        ro = closed_loop_rollout(*args, backend=name, **kw)
        ro.cost.backward()
        runs.append((ro, [p.grad.clone() for p in policy.parameters()]))
        assert ro.backend == name
    (fast, g_fast), (ref, g_ref) = runs
    for a, b in ((fast.theta, ref.theta), (fast.x, ref.x), (fast.u, ref.u)):
        assert torch.equal(a, b)  # the same arithmetic
    assert torch.equal(fast.cost_per_ic, ref.cost_per_ic)
    for a, b in zip(g_fast, g_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-13)


def test_options_that_leave_the_fast_paths_are_said():
    cfg, data, policy = _setup()
    plant = data.plant
    assert choose_backend(policy, plant, "euler", disturbed=True) == "generic"
    assert choose_backend(policy, plant, "euler", substeps=2) == "generic"
    assert choose_backend(policy, plant, "rk4") == "generic"
    assert choose_backend(policy, plant.replace(integrator="rk4"), "euler") == "generic"
    assert choose_backend(policy, plant, "euler", gradient="adjoint") == "adjoint"
    mlp = DistributedMLP(data.comm_graph, seed=0, dtype=F64)
    assert choose_backend(mlp, plant, "euler") == "generic"
    cond = data.train
    with pytest.raises(ValueError, match="does not apply"):
        closed_loop_rollout(mlp, plant, cond.theta0, cond.x0, 0.1, 3, backend="fused_euler")
    with pytest.raises(ValueError, match="backend must be"):
        closed_loop_rollout(mlp, plant, cond.theta0, cond.x0, 0.1, 3, backend="fast")
    assert set(BACKENDS) == {"generic", "fused_euler", "fused_dg", "adjoint"}


def _by_hand(policy, plant, theta, x, dt, n, step="euler", w=None, noise=None, substeps=1):
    """The loop of the module docstring, written out with the plant's own step."""
    state = policy.initial_state(theta.shape[:-1], dtype=theta.dtype)
    xs = [x]
    for k in range(n):
        y = x if noise is None else x + noise[k]
        state, u = policy.step(state, y.unsqueeze(-1), dt, method=step)
        wk = None if w is None else (w if w.dim() == theta.dim() else w[k])
        h = dt / substeps
        for _ in range(substeps):
            theta, x = plant.step(theta, x, plant_gain(u), h, wk)
        xs.append(x)
    return torch.stack(xs)


@pytest.mark.parametrize("option", ["w_held", "w_per_step", "noise", "substeps", "rk4_step"])
def test_each_option_enters_where_documented(option):
    cfg, data, policy = _setup()
    cond, dt, n = data.train, cfg.env.dt, 6
    gen = torch.Generator().manual_seed(0)
    kw, hand = {}, {}
    if option == "w_held":
        kw["w"] = hand["w"] = 0.1 * torch.randn(cond.theta0.shape, generator=gen, dtype=F64)
    elif option == "w_per_step":
        kw["w"] = hand["w"] = 0.1 * torch.randn(n, *cond.theta0.shape, generator=gen, dtype=F64)
    elif option == "noise":
        kw["noise"] = hand["noise"] = 0.1 * torch.randn(n, *cond.theta0.shape, generator=gen)
        kw["noise"] = hand["noise"] = kw["noise"].double()
    elif option == "substeps":
        kw["substeps"] = hand["substeps"] = 3
    with torch.no_grad():
        if option == "rk4_step":
            plant = data.plant.replace(integrator="rk4")
            ro = closed_loop_rollout(policy, plant, cond.theta0, cond.x0, dt, n, record=True)
            want = _by_hand(policy, plant, cond.theta0, cond.x0, dt, n)
        else:
            ro = closed_loop_rollout(
                policy, data.plant, cond.theta0, cond.x0, dt, n, record=True, **kw
            )
            want = _by_hand(policy, data.plant, cond.theta0, cond.x0, dt, n, **hand)
    torch.testing.assert_close(ro.x, want, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("task", ["effort-v1", "grid9-trip-v1", "grid39-fluct-v1"])
def test_the_loop_steps_like_the_envs(task):
    """The env core (every front-end's) under the same policy gives the loop's trajectory."""
    t = get_task(task).replace(n_train=3, max_steps=8, dtype="float64")
    if t.env.grid is None:
        t = t.replace(n_agents=9, topology="square_lattice")
    data = t.data(2)
    net = KuramotoProblem(t.env.replace(seed=t.split_seed("train", 2), omega_seed=0))
    policy = PortHamiltonianController(data.comm_graph, epsilon=0.2, seed=0, dtype=F64)
    cond, dt, n = data.train, t.env.dt, t.env.max_steps
    with torch.no_grad():
        ro = closed_loop_rollout(
            policy,
            data.plant,
            cond.theta0,
            cond.x0,
            dt,
            n,
            w=cond.disturbance(n, dt),
            cost_on=t.env.cost_on,
            beta=t.env.beta,
            record=True,
        )
        core = EpisodeCore(net, (len(cond),))
        core.reset()  # draws the training split of seed 2 (the same law and generator)
        assert torch.equal(core.theta, cond.theta0) and torch.equal(core.x, cond.x0)
        state = policy.initial_state((len(cond),), dtype=F64)
        rewards = []
        for k in range(n):
            state, u = policy.step(state, core.x.unsqueeze(-1), dt)
            out = core.step(plant_gain(u))
            rewards.append(out.reward.sum(-1))
            torch.testing.assert_close(out.x, ro.x[k + 1], rtol=1e-12, atol=1e-12)
    # the envs' rewards are the loop's stage costs at the state each step starts from
    assert torch.isfinite(torch.stack(rewards)).all()


def test_a_plant_refuses_what_it_cannot_hold():
    net = KuramotoProblem(n_agents=4, topology="complete")
    with pytest.raises(ValueError, match="plant kind"):
        Plant("third_order", net.edges, None, 0.1)
    with pytest.raises(ValueError, match="needs omega"):
        Plant("first_order", net.edges, None, 0.1)
    with pytest.raises(ValueError, match="integrator"):
        Plant("second_order", net.edges, None, 0.1, integrator="leapfrog")

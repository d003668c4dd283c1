"""Gradients: BPTT through the discretised closed loop agrees with the adjoint method, and
checkpointing over time segments gives plain backpropagation's gradients."""

import pytest
import torch

from ph_policy import DistributedGRU
from train.closed_loop import closed_loop_rollout
from train.config import ConfigError, TrainConfig
from train.direct import build_problem, make_policy, rollout
from train.loop_adjoint import segment_bounds

SMALL = TrainConfig().replace(
    topology="complete",
    n_agents=5,
    n_train=3,
    dtype="float64",
    dt=0.05,
    max_steps=20,  # T = 1
    x_std=0.3,
    theta_scale=0.3,
    init_scale=0.2,  # moderate damping: the adjoint's backward state reconstruction stays accurate
)


def _grads(policy, cfg, problem, gradient):
    policy.zero_grad()
    ro = rollout(cfg, problem, policy, problem.train, gradient=gradient)
    ro.cost.backward()
    return ro.cost.detach(), torch.cat([p.grad.flatten() for p in policy.parameters()])


def test_bptt_and_adjoint_gradients_agree_and_converge():
    problem = build_problem(SMALL)
    policy = make_policy(SMALL, problem.problem.graph)
    cost_adj, g_adj = _grads(policy, SMALL, problem, "adjoint")
    errors = {}
    for dt in (0.05, 0.005):
        cfg = SMALL.replace(dt=dt, max_steps=round(1 / dt), integrator="rk4", controller_step="rk4")
        cost, g = _grads(policy, cfg, problem, "bptt")
        errors[dt] = float((g - g_adj).norm() / g_adj.norm())
        assert torch.isclose(cost, cost_adj, rtol=0.05)
    assert errors[0.005] < 2e-2, errors
    # The discretisation error (zero-order hold, Riemann sum) shrinks with dt: same gradient.
    assert errors[0.005] < errors[0.05] / 4, errors


def test_every_trainable_parameter_receives_a_gradient():
    problem = build_problem(SMALL)
    policy = make_policy(SMALL, problem.problem.graph)
    _grads(policy, SMALL, problem, "bptt")
    for name, p in policy.named_parameters():
        assert p.grad is not None and torch.count_nonzero(p.grad) > 0, name


def test_adjoint_refuses_the_discrete_time_gru():
    problem = build_problem(SMALL)
    gru = DistributedGRU(problem.problem.graph, hidden=4, dtype=torch.float64)
    with pytest.raises(ValueError, match="discrete-time"):
        closed_loop_rollout(gru, problem.plant, *_start(problem), 0.05, 20, gradient="adjoint")


def test_rollout_shapes_and_cost_definition():
    problem = build_problem(SMALL)
    policy = make_policy(SMALL, problem.problem.graph)
    n = SMALL.n_steps
    with torch.no_grad():
        ro = closed_loop_rollout(
            policy, problem.plant, *_start(problem), SMALL.env.dt, n, record=True
        )
    assert ro.theta.shape == ro.x.shape == (n + 1, 3, 5)
    assert ro.u.shape == (n, 3, 5)
    # Cost: mean over the grid t_1..t_n of (1/N) sum_ij sin^2(x_j - x_i) on the frequencies.
    diff = ro.x[1:, :, :, None] - ro.x[1:, :, None, :]
    sin2 = torch.sin(diff).pow(2).sum(dim=(-1, -2)) / 5
    assert torch.allclose(ro.cost_per_ic, sin2.mean(0))
    assert torch.allclose(ro.energy, SMALL.env.dt * (ro.u**2).sum(-1).sum(0))


# ------------------------------------------------------------------ checkpointing over time
def _start(problem):
    return problem.train.theta0, problem.train.x0


def _loop_grads(policy, problem, segments, fused=True, policy_method="euler", method="euler"):
    """Cost and gradients of one rollout of SMALL's 20 steps (beta > 0: the gains enter too)."""
    policy.zero_grad()
    ro = closed_loop_rollout(
        policy,
        problem.plant.replace(integrator=method),
        *_start(problem),
        SMALL.env.dt,
        SMALL.n_steps,
        beta=1e-3,
        controller_step=policy_method,
        backend="auto" if fused else "generic",
        segments=segments,
    )
    ro.cost.backward()
    return ro.cost.detach(), [p.grad.clone() for p in policy.parameters()]


def _assert_same_gradients(got, want):
    (cost, grads), (cost_ref, grads_ref) = got, want
    assert torch.equal(cost, cost_ref)  # the forward pass is the same arithmetic
    assert len(grads) == len(grads_ref)
    for g, ref in zip(grads, grads_ref, strict=True):
        # the same gradient; only the order of the sums over the steps differs
        torch.testing.assert_close(g, ref, rtol=1e-12, atol=1e-15)


def test_segment_bounds():
    assert segment_bounds(20, 1) == [0, 20]
    assert segment_bounds(20, 3) == [0, 6, 13, 20]  # 20 steps are not divisible by 3
    assert segment_bounds(3, 5) == [0, 1, 2, 3]  # at most one segment per step
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="segments must be an integer >= 1"):
            segment_bounds(20, bad)


@pytest.mark.parametrize("segments", [3, 20])
def test_fused_checkpointed_gradients_equal_plain_backprop(segments):
    problem = build_problem(SMALL)
    policy = make_policy(
        SMALL.replace(amplitude=1.0), problem.problem.graph
    )  # every fused parameter
    _assert_same_gradients(_loop_grads(policy, problem, segments), _loop_grads(policy, problem, 1))


@pytest.mark.parametrize(
    "name, step",
    [
        ("ph", "discrete_gradient"),
        ("ph", "rk4"),
        ("ph", "euler"),
        ("distributed_mlp", "euler"),
        ("gru", "euler"),
    ],
)
def test_generic_checkpointed_gradients_equal_plain_backprop(name, step):
    problem = build_problem(SMALL)
    policy = make_policy(SMALL.replace(policy=name, hidden=4), problem.problem.graph)
    kw = {"fused": False, "policy_method": step}
    if step == "rk4":
        kw["method"] = "rk4"  # and the plant's rk4 step
    _assert_same_gradients(
        _loop_grads(policy, problem, 3, **kw), _loop_grads(policy, problem, 1, **kw)
    )


def test_direct_rollout_passes_segments_and_config_checks():
    problem = build_problem(SMALL)
    policy = make_policy(SMALL, problem.problem.graph)
    want = _grads(policy, SMALL, problem, "bptt")
    got = _grads(policy, SMALL.replace(segments=4), problem, "bptt")
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-15)
    with pytest.raises(ConfigError, match="segments must be > 0"):
        SMALL.replace(segments=0)
    with pytest.raises(ConfigError, match="at most max_steps=20"):
        SMALL.replace(segments=21)
    with pytest.raises(ConfigError, match="gradient='bptt' only"):
        SMALL.replace(segments=2, gradient="adjoint")


@pytest.mark.parametrize("amplitude", [0.0, 1.0])
def test_fused_discrete_gradient_rollout_equals_the_step_by_step_loop(amplitude):
    """The discrete-gradient loop as one node: the same trajectory (bitwise) and gradients."""
    cfg = SMALL.replace(
        controller_step="discrete_gradient", amplitude=amplitude, topology="watts_strogatz"
    )
    cfg = cfg.replace(n_agents=8)
    problem = build_problem(cfg)
    policy = make_policy(cfg, problem.problem.comm_graph)
    outs = []
    for fused in (True, False):
        policy.zero_grad()
        ro = closed_loop_rollout(
            policy, problem.plant, *_start(problem), cfg.env.dt, cfg.n_steps, beta=0.1,
            controller_step="discrete_gradient", record=True,
            backend="fused_dg" if fused else "generic",
        )  # fmt: skip
        (ro.cost + (ro.u * ro.u).mean()).backward()
        grads = torch.cat([p.grad.flatten() for p in policy.parameters()])
        outs.append((ro.theta, ro.x, ro.u, grads, policy.step_info))
    (th_f, x_f, u_f, g_f, info_f), (th_g, x_g, u_g, g_g, info_g) = outs
    assert torch.equal(th_f, th_g) and torch.equal(x_f, x_g) and torch.equal(u_f, u_g)
    torch.testing.assert_close(g_f, g_g, rtol=1e-10, atol=1e-13)
    assert info_f["converged"] and info_f["iterations"] == info_g["iterations"]
    torch.testing.assert_close(info_f["residual"], info_g["residual"], rtol=0, atol=0)


def test_fused_discrete_gradient_rollout_falls_back_when_a_solve_fails(monkeypatch):
    """A step whose Newton solve fails sends the rollout to the step-by-step path (which halves
    the period); a failure is simulated on the fused path's solver only."""
    import train.loop_adjoint as fr

    cfg = SMALL.replace(controller_step="discrete_gradient")
    problem = build_problem(cfg)
    policy = make_policy(cfg, problem.problem.comm_graph)
    args = (policy, problem.plant, *_start(problem), cfg.env.dt, cfg.n_steps)
    kw = {"controller_step": "discrete_gradient", "record": True}
    reference = closed_loop_rollout(*args, backend="generic", **kw)
    calls = []

    def failing(*a, **k):  # the 5th solve fails, once
        it, thr, iters, ok = solve(*a, **k)
        calls.append(1)
        return it, thr, iters, ok and len(calls) != 5

    solve = fr.policy_dg.solve_step
    monkeypatch.setattr(fr.policy_dg, "solve_step", failing)
    with pytest.raises(fr.NotConverged):
        fr.ph_dg_rollout(policy, *args[2:4], problem.plant.edges, problem.coupling, cfg.env.dt, 10)
    calls[:] = [1] * 4
    out = closed_loop_rollout(*args, **kw)  # fails in its 1st step; the loop runs all of them
    assert len(calls) == 5 + cfg.n_steps and torch.equal(out.x, reference.x)
    assert out.backend == "generic"

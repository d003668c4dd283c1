"""The swing plant in the trainers' closed loop and the grid tasks of train.grid."""

from __future__ import annotations

import math

import pytest
import torch

import ph_policy
from kuramoto_env import KuramotoConfig, KuramotoProblem, Plant
from kuramoto_env.physics import plant_step
from train import direct
from train import grid as G
from train.closed_loop import closed_loop_rollout
from train.config import TrainConfig
from train.study.tasks import TEST_SEED, VALIDATION_SEED

TINY = G.get_task("grid9-trip-v1").replace(
    n_steps=12, n_train=4, n_validation=6, n_test=5, epochs=4
)


@pytest.fixture(scope="module")
def case9():
    return G.build(TINY)


def _hand_cost(problem, gains, cond, beta, n_steps):
    """The cost J of droop ``u = -k x`` computed step by step from the physics."""
    net, dt = problem.network, problem.task.dt
    theta, x = cond.theta0, cond.x0
    total = torch.zeros(len(cond), dtype=torch.float64)
    for _ in range(n_steps):
        u = -gains * x
        theta, x = plant_step(
            "swing",
            theta,
            x,
            u,
            problem.power,
            net.edges,
            1.0,
            dt,
            "rk4",
            cond.w,
            inertia=net.inertia,
            damping=net.damping,
        )
        total = total + ((x * x).sum(-1) + beta * (u * u).sum(-1)) / problem.n_agents
    return total / n_steps


def test_swing_cost_equals_hand_computation(case9):
    cond = G.draw_conditions(case9, "train", 0)
    droop = G.Droop.from_kappa(case9.grid, 20.0)
    ro = G.grid_rollout(case9, droop, cond, n_steps=5)
    want = _hand_cost(case9, droop.gains, cond, TINY.beta, 5)
    torch.testing.assert_close(ro.cost_per_ic, want, rtol=1e-13, atol=0)
    # a positive droop gain lowers the deviation that no control leaves
    none = G.grid_rollout(case9, ph_policy.ZeroGain(3), cond, n_steps=5)
    assert float(ro.cost) < float(none.cost)


def test_swing_gradients_reach_the_ph_parameters(case9):
    cond = G.draw_conditions(case9, "train", 0)
    policy = G.make_policy(case9, "ph", seed=0)
    G.grid_rollout(case9, policy, cond).cost.backward()
    for name, p in policy.named_parameters():
        assert p.grad is not None and bool(torch.isfinite(p.grad).all()), name
    assert float(policy.G.grad.abs().sum()) > 0


def test_plant_keywords_belong_to_their_plant(case9):
    net = case9.network
    with pytest.raises(ValueError, match="only it, needs inertia and damping"):
        Plant("swing", net.edges, case9.power, 1.0)
    with pytest.raises(ValueError, match="only it, needs inertia and damping"):
        Plant("second_order", net.edges, None, 1.0, inertia=net.inertia, damping=net.damping)


def test_splits_have_their_own_seeds(case9):
    assert G.split_seed("validation") == VALIDATION_SEED
    assert G.split_seed("test") == TEST_SEED
    assert G.TRAIN_SEEDS == (0, 1, 2)
    with pytest.raises(ValueError, match="validation or test seed"):
        G.split_seed("train", TEST_SEED)
    a = G.draw_conditions(case9, "validation")
    b = G.draw_conditions(case9, "test")
    assert not torch.equal(a.theta0[:5], b.theta0)
    # a trip takes the machine's own dispatch: w_i = -P_g,i at the drawn machine only
    p_g = torch.tensor(case9.grid.machine_power)
    torch.testing.assert_close(-b.w.sum(-1), p_g[b.machine])


def _forbid_test_split(monkeypatch, what: str):
    """Make ``train.grid.draw_conditions`` fail on the test split; return the real function."""
    real = G.draw_conditions

    def guarded(problem, split, seed=0):
        if split == "test":
            raise AssertionError(f"the {what} read the test set")
        return real(problem, split, seed)

    monkeypatch.setattr(G, "draw_conditions", guarded)
    return real


def test_droop_is_chosen_on_validation_without_reading_test(case9, monkeypatch):
    real = _forbid_test_split(monkeypatch, "droop choice")
    kappa, costs = G.choose_droop(case9, kappas=(0.0, 5.0, 50.0))
    assert kappa == min(costs, key=costs.get)
    val = real(case9, "validation")
    want = float(G.metrics(case9, G.Droop.from_kappa(case9.grid, kappa), val)["cost"].mean())
    assert costs[kappa] == pytest.approx(want, rel=1e-12)


def test_direct_trainer_on_the_swing_plant_decreases_the_cost():
    env = KuramotoConfig(
        plant="swing",
        grid="case9",
        cost_on="deviation",
        integrator="rk4",
        dt=0.05,
        max_steps=12,
        theta_scale=0.05,
        x_std=0.5,
        beta=0.1,
        seed=0,
    )
    cfg = TrainConfig(
        env=env,
        policy="ph",
        epsilon=0.1,
        n_train=4,
        n_test=4,
        epochs=4,
        lr=2e-2,
        hold_factor=1,
        fine_check=False,
    )
    problem = direct.build_problem(cfg)
    net = KuramotoProblem(env)
    torch.testing.assert_close(problem.omega, torch.tensor(net.grid.power, dtype=torch.float32))
    assert problem.coupling == 1.0 and math.isnan(problem.k_c)
    _, metrics = direct.train(cfg, progress=False)
    assert metrics["losses"][-1] < metrics["losses"][0]


def test_grid_training_decreases_the_cost(case9):
    _, info = G.train_policy(case9, "ph", seed=0)
    assert info["losses"][-1] < info["losses"][0]
    assert set(info["validation"]) == {0, 1, 2, 3, 4}


def test_closed_loop_gain_of_a_ph_loop_is_below_the_passivity_bound(case9):
    policy = G.make_policy(case9, "ph", seed=1)
    out = G.closed_loop_gain(case9, policy, amplitude=0.5, n_steps=20, restarts=1, iterations=3)
    assert 0 < out["gain"] <= out["bound"]
    assert out["bound_zero_drop"] == pytest.approx(1 / float(case9.network.damping.min()))


def test_bad_task_and_policy_names():
    with pytest.raises(ValueError, match="unknown grid task"):
        G.get_task("grid39-nope")
    with pytest.raises(ValueError, match="event must be"):
        TINY.replace(event="storm")
    with pytest.raises(ValueError, match="droop gains"):
        G.Droop(torch.tensor([1.0, -1.0]))


def test_a_fluctuating_load_enters_period_by_period(case9):
    task = TINY.replace(event="fluctuation", name="grid9-fluct-test")
    problem = G.build(task)
    cond = G.draw_conditions(problem, "test")
    assert bool(((cond.freq_hz >= task.freq_low) & (cond.freq_hz <= task.freq_high)).all())
    amplitude = -cond.w.sum(-1)  # one bus per condition
    assert bool(((amplitude >= task.load_low) & (amplitude <= task.load_high)).all())
    w = cond.disturbance(task.n_steps, task.dt)  # (n, S, N)
    k = 7
    want = cond.w * torch.sin(2 * math.pi * cond.freq_hz * k * task.dt + cond.phase)[:, None]
    torch.testing.assert_close(w[k], want, rtol=1e-14, atol=0)
    # the trainer's loop and the closed-loop system see the same disturbance at every period
    policy = G.make_policy(problem, "ph", seed=0)
    ro = G.grid_rollout(problem, policy, cond, record=True)
    sim = G.simulate(problem, policy, cond, task.n_steps)
    torch.testing.assert_close(sim["x"], ro.x, rtol=1e-10, atol=1e-12)
    # a zero-mean fluctuation differs from holding its first value
    first = G.Conditions(cond.theta0, cond.x0, w[0], cond.machine)
    held = G.grid_rollout(problem, policy, first, record=True)
    assert not torch.allclose(held.x, ro.x)


def test_a_constant_sequence_equals_the_held_disturbance(case9):
    cond = G.draw_conditions(case9, "train", 0)
    policy = G.make_policy(case9, "distributed_mlp", seed=0)
    n = 6
    args = (policy, case9.plant, cond.theta0, cond.x0, 0.05, n)
    kw = dict(cost_on="deviation")
    held = closed_loop_rollout(*args, w=cond.w, **kw)
    seq = closed_loop_rollout(*args, w=cond.w.expand(n, *cond.w.shape), **kw)
    assert torch.equal(held.x, seq.x) and torch.equal(held.cost_per_ic, seq.cost_per_ic)
    with pytest.raises(ValueError, match=r"shape \(n_steps, \*B, N\)"):
        closed_loop_rollout(*args, w=cond.w.expand(n + 1, *cond.w.shape), **kw)
    # checkpointing over time slices a per-period disturbance with its segments
    seg = closed_loop_rollout(*args, w=cond.w.expand(n, *cond.w.shape), segments=2, **kw)
    assert torch.equal(seg.cost_per_ic, held.cost_per_ic)


def test_only_producing_machines_trip():
    problem = G.build(G.get_task("grid118-trip-v1").replace(n_test=64))
    cond = G.draw_conditions(problem, "test")
    power = torch.tensor(problem.grid.machine_power)
    assert bool((power == 0).any())  # case118 has synchronous condensers
    assert bool((power[cond.machine] > 0).all())
    torch.testing.assert_close(-cond.w.sum(-1), power[cond.machine].double())


def test_the_learning_rate_is_chosen_on_validation(case9, monkeypatch):
    _forbid_test_split(monkeypatch, "learning-rate choice")
    lr, costs, (policy, info) = G.choose_lr(case9, "ph", lrs=(1e-3, 3e-2), epochs=3)
    assert set(costs) == {1e-3, 3e-2} and lr == min(costs, key=costs.get)
    assert costs[lr] == info["best_validation"] == min(info["validation"].values())
    again, _ = G.train_policy(case9, "ph", 0, epochs=3, lr=lr)  # the chosen run is seed 0's
    for p, q in zip(policy.parameters(), again.parameters(), strict=True):
        assert torch.equal(p, q)
    with pytest.raises(ValueError, match="lr must be"):
        G.train_policy(case9, "ph", 0, epochs=1, lr=0.0)


def test_the_published_data_task_uses_the_published_machines():
    from kuramoto_env.power_grid import load_grid

    problem = G.build(G.get_task("grid39pub-trip-v1").replace(n_test=4))
    want = load_grid("case39", machine_data="published").inertia
    torch.testing.assert_close(problem.network.inertia, torch.tensor(want), rtol=0, atol=0)
    with pytest.raises(ValueError, match="machine_data must be"):
        G.get_task("grid39-trip-v1").replace(machine_data="athay")

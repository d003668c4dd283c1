"""The swing plant in the closed loop, the grid tasks trained by the direct trainer, the grid study."""

from __future__ import annotations

import pytest
import torch
from conftest import tiny_grid_task

import ph_policy
from experiments.grid.common import GridStudy, perturbed
from kuramoto_env import Plant
from kuramoto_env import tasks as registry
from kuramoto_env.physics import plant_step
from train.closed_loop import closed_loop_rollout

TINY = "grid9-tiny-v1"


@pytest.fixture
def case9(monkeypatch):
    return GridStudy.of(tiny_grid_task(monkeypatch, TINY), epochs=4)


def _hand_cost(study, gains, cond, beta, n_steps):
    """The cost J of droop ``u = -k x`` computed step by step from the physics."""
    net, dt = study.data.problem, study.dt
    theta, x = cond.theta0, cond.x0
    power = torch.tensor(net.grid.power)
    total = torch.zeros(len(cond), dtype=torch.float64)
    for _ in range(n_steps):
        u = -gains * x
        theta, x = plant_step(
            "swing", theta, x, u, power, net.edges, 1.0, dt, "rk4", cond.w,
            inertia=net.inertia, damping=net.damping,
        )  # fmt: skip
        total = total + ((x * x).sum(-1) + beta * (u * u).sum(-1)) / study.n_agents
    return total / n_steps


def test_swing_cost_equals_hand_computation(case9):
    cond = case9.data.train
    droop = ph_policy.Droop.from_kappa(case9.grid, 20.0)
    ro = case9.rollout(droop, cond, n_steps=5)
    want = _hand_cost(case9, droop.gains, cond, case9.task.env.beta, 5)
    torch.testing.assert_close(ro.cost_per_ic, want, rtol=1e-13, atol=0)
    # a positive droop gain lowers the deviation that no control leaves
    none = case9.rollout(ph_policy.ZeroGain(3), cond, n_steps=5)
    assert float(ro.cost) < float(none.cost)


def test_swing_gradients_reach_the_ph_parameters(case9):
    policy = case9.policy("ph", seed=0)
    case9.rollout(policy, case9.data.train).cost.backward()
    for name, p in policy.named_parameters():
        assert p.grad is not None and bool(torch.isfinite(p.grad).all()), name
    assert float(policy.G.grad.abs().sum()) > 0


def test_plant_keywords_belong_to_their_plant(case9):
    net = case9.data.problem
    with pytest.raises(ValueError, match="only it, needs inertia and damping"):
        Plant("swing", net.edges, case9.data.omega, 1.0)
    with pytest.raises(ValueError, match="only it, needs inertia and damping"):
        Plant("second_order", net.edges, None, 1.0, inertia=net.inertia, damping=net.damping)


def test_splits_have_their_own_seeds(case9):
    task = case9.task
    assert task.split_seed("validation") == registry.VALIDATION_SEED
    assert task.split_seed("test") == registry.TEST_SEED
    a, b = case9.data.validation, case9.data.test
    assert not torch.equal(a.theta0[:5], b.theta0)
    # a trip takes the machine's own dispatch: w_i = -P_g,i at the drawn machine only
    p_g = torch.tensor(case9.grid.machine_power)
    torch.testing.assert_close(-b.w.sum(-1), p_g[b.machine])


def _forbid_test_split(monkeypatch, study, what: str):
    """Make the study's test conditions unreadable (any attribute access fails)."""

    class Forbidden:
        def __getattr__(self, name):
            raise AssertionError(f"the {what} read the test set")

    monkeypatch.setattr(study.data, "test", Forbidden())


def test_droop_is_chosen_on_validation_without_reading_test(case9, monkeypatch):
    _forbid_test_split(monkeypatch, case9, "droop choice")
    kappa, costs = case9.choose_droop(kappas=(0.0, 5.0, 50.0))
    assert kappa == min(costs, key=costs.get)
    droop = ph_policy.Droop.from_kappa(case9.grid, kappa)
    want = float(case9.metrics(droop, case9.data.validation)["cost"].mean())
    assert costs[kappa] == pytest.approx(want, rel=1e-12)


def test_grid_training_decreases_the_cost_and_chooses_on_validation(case9):
    policy, info = case9.train("ph", seed=0)
    assert info["losses"][-1] < info["losses"][0]
    assert set(info["validation"]) == {0, 1, 2, 3, 4}  # every epoch of 4, and the end
    assert info["best_validation"] == min(info["validation"].values())
    v = float(case9.metrics(policy, case9.data.validation)["cost"].mean())
    assert v == pytest.approx(info["best_validation"], rel=1e-12)  # the kept parameters


@pytest.mark.slow
def test_the_learning_rate_is_chosen_on_validation(case9, monkeypatch):
    import train.direct

    _forbid_test_split(monkeypatch, case9, "learning-rate choice")
    seeds, real = [], train.direct.draw_splits

    def spy(env, seed, n_train, n_val, n_test, val_seed, test_seed):
        seeds.append(test_seed)
        return real(env, seed, n_train, n_val, n_test, val_seed, test_seed)

    monkeypatch.setattr(train.direct, "draw_splits", spy)
    lr, costs, (policy, info) = case9.choose_lr("ph", lrs=(1e-3, 3e-2), epochs=3)
    assert seeds and registry.TEST_SEED not in seeds  # the runs' held-out set is validation
    assert set(costs) == {1e-3, 3e-2} and lr == min(costs, key=costs.get)
    assert costs[lr] == info["best_validation"] == min(info["validation"].values())
    again, _ = case9.train("ph", 0, epochs=3, lr=lr)  # the chosen run is seed 0's
    for p, q in zip(policy.parameters(), again.parameters(), strict=True):
        assert torch.equal(p, q)


@pytest.mark.slow
def test_closed_loop_gain_of_a_ph_loop_is_below_the_passivity_bound(case9):
    policy = case9.policy("ph", seed=1)
    out = case9.gain(policy, n_steps=20, amplitude=0.5, restarts=1, iterations=3)
    assert 0 < out["gain"] <= out["bound"]
    assert out["bound_zero_drop"] == pytest.approx(1 / float(case9.damping.min()))
    # any weights in continuous time: at a fine sampling period the loop with 10x the weights
    # stays below the bound too (at the task's 0.05 s the sampled loop of such stiff weights
    # does not: the bound is a continuous-time one)
    big = perturbed(policy, 10.0)
    kw = dict(n_steps=200, dt=0.005, amplitude=0.5, restarts=1, iterations=3)
    out = case9.gain(big, "discrete_gradient", **kw)
    assert 0 < out["gain"] <= out["bound"]


def test_bad_names_are_refused():
    with pytest.raises(ValueError, match="unknown task"):
        GridStudy.of("grid39-nope")
    with pytest.raises(ValueError, match="not a grid task"):
        GridStudy.of("effort-v1")
    with pytest.raises(ValueError, match="droop gains must be >= 0"):
        ph_policy.Droop(torch.tensor([1.0, -1.0]))


def test_a_fluctuating_load_enters_period_by_period(monkeypatch):
    name = "grid9-fluct-tiny-v1"
    task = registry.get_task("grid39-fluct-v1").replace(
        name=name, grid="case9", n_agents=64, n_train=4, n_val=6, n_test=5, max_steps=12
    )
    monkeypatch.setitem(registry.TASKS, name, task)
    study = GridStudy.of(name)
    cond = study.data.test
    env = task.env
    assert bool(((cond.freq_hz >= env.fluctuation_hz_low) & (cond.freq_hz <= 2.0)).all())
    amplitude = -cond.w.sum(-1)  # one bus per condition
    assert bool(((amplitude >= env.load_step_low) & (amplitude <= env.load_step_high)).all())
    w = cond.disturbance(study.n_steps, study.dt)  # (n, S, N)
    k = 7
    want = cond.w * torch.sin(2 * torch.pi * cond.freq_hz * k * study.dt + cond.phase)[:, None]
    torch.testing.assert_close(w[k], want, rtol=1e-14, atol=0)
    # the trainer's loop and the recorded simulation see the same disturbance at every period
    policy = study.policy("ph", seed=0)
    ro = study.rollout(policy, cond, record=True)
    sim = study.simulate(policy, cond, study.n_steps)
    torch.testing.assert_close(sim["x"], ro.x, rtol=1e-10, atol=1e-12)
    # a zero-mean fluctuation differs from holding its first value
    first = type(cond)(cond.theta0, cond.x0, w[0], cond.machine)
    held = study.rollout(policy, first, record=True)
    assert not torch.allclose(held.x, ro.x)


def test_a_constant_sequence_equals_the_held_disturbance(case9):
    cond = case9.data.train
    policy = case9.policy("distributed_mlp", seed=0)
    n = 6
    args = (policy, case9.data.plant, cond.theta0, cond.x0, 0.05, n)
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
    task = registry.get_task("grid118-trip-v1").replace(n_train=1, n_val=1, n_test=64)
    cond = task.data(0).test
    power = torch.tensor(task.data(0).problem.grid.machine_power)
    assert bool((power == 0).any())  # case118 has synchronous condensers
    assert bool((power[cond.machine] > 0).all())
    torch.testing.assert_close(-cond.w.sum(-1), power[cond.machine].double())


def test_the_published_data_task_uses_the_published_machines():
    from kuramoto_env.power_grid import load_grid

    data = registry.get_task("grid39pub-trip-v1").replace(n_test=4).data(0)
    want = load_grid("case39", machine_data="published").inertia
    torch.testing.assert_close(data.problem.inertia, torch.tensor(want), rtol=0, atol=0)

"""The benchmark (experiments.study): disjoint splits, selection that never reads test, the accurate-plant
check against a reference ODE solution, the row's cost equal to the trainer's, solver failures
recorded and reported, and a tiny plan end to end."""

import functools
import json
import math

import numpy as np
import pytest
import torch
from conftest import tiny_study_task, with_tasks
from scipy.integrate import solve_ivp

import train.direct as direct
from experiments.study import metrics as study_measure
from experiments.study import plan as study_plan
from experiments.study.tasks import TASKS, TEST_SEED, VALIDATION_SEED, StudyTask
from kuramoto_env import ConfigError
from kuramoto_env.physics import order_parameter
from kuramoto_env.tasks import get_task as registered
from ph_policy import ConstantGain, DistributedMLP, plant_gain
from ph_policy import discrete as ph_discrete
from train.closed_loop import closed_loop_rollout


@pytest.fixture(autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


TINY_TRAIN = dict(n_train=4, batch_size=2, epochs=2, hold_factor=2)


def _tiny(monkeypatch, base="effort-v1", **changes) -> StudyTask:
    return tiny_study_task(monkeypatch, base=base, train=TINY_TRAIN, **changes)


@pytest.fixture
def tiny(monkeypatch):
    return _tiny(monkeypatch)


def test_split_seeds_are_disjoint_and_draw_different_conditions(monkeypatch):
    for task in TASKS.values():
        held_out = {VALIDATION_SEED, TEST_SEED}
        assert len(held_out) == 2 and not set(task.seeds) & held_out
        # no trainer default reaches the test seed (the default held-out seed is seed + 10000)
        assert all(s + 10_000 != TEST_SEED for s in task.seeds)
        cfg = task.run_config(task.topologies[0], "ph", task.seeds[0])
        assert cfg.resolved_test_seed(cfg.env) == VALIDATION_SEED
        reg = registered(task.registered)
        assert reg.split_seed("test", 3) == TEST_SEED
        assert reg.split_seed("validation", 3) == VALIDATION_SEED
    with pytest.raises(ValueError, match="unknown split"):
        registered("effort-v1").split_seed("dev")
    task = _tiny(monkeypatch)
    cfg = task.run_config("watts_strogatz", "ph", 0)
    train = direct.build_problem(cfg).train.theta0
    val = study_measure.split_problem(cfg, VALIDATION_SEED, 4).test.theta0
    test = study_measure.split_problem(cfg, TEST_SEED, 4).test.theta0
    for a, b in ((train, val), (train, test), (val, test)):
        assert not torch.isclose(a[:, None], b[None]).all(-1).any()
    with pytest.raises(Exception, match="overlap the held-out seeds"):
        _tiny(monkeypatch, seeds=(0, TEST_SEED))


@pytest.mark.slow
def test_selection_and_training_never_read_the_test_split(tiny, tmp_path, monkeypatch):
    seen = []
    real = direct.build_problem

    def spy(cfg, n_test=None, test_seed=None):
        seen.append(cfg.resolved_test_seed(cfg.env) if test_seed is None else test_seed)
        if cfg.n_val:  # the validation set of keep_best
            seen.append(cfg.resolved_val_seed())
        return real(cfg, n_test=n_test, test_seed=test_seed)

    monkeypatch.setattr(direct, "build_problem", spy)
    monkeypatch.setattr(study_measure, "build_problem", spy)
    # the choices: the constant gain, the runs (keep_best on validation), the best baseline
    sel = study_plan.choose_constant_gain(tiny, "watts_strogatz")
    sched = study_plan.choose_schedule(tiny, "watts_strogatz", sel)
    for e in study_plan.plan_entries([tiny.name]):
        study_plan.ensure(tmp_path, e, progress=False)
        study_plan.validation_cost(tmp_path, e)
    assert seen and TEST_SEED not in seen and VALIDATION_SEED in seen
    run = json.loads((study_plan.run_dir(tmp_path, e) / "metrics.json").read_text())
    assert "best_validation_cost" in run  # keep_best chose on the validation split
    assert float(sel["gain"]) in tiny.gains
    costs = sel["validation_cost"]
    assert costs[f"{sel['gain']:g}"] == min(costs.values())
    # the schedule: the constant gains are among its candidates, so it is never worse on validation
    tau = "inf" if sched["tau"] is None else f"{sched['tau']:g}"
    sched_costs = sched["validation_cost"]
    assert (
        sched_costs[f"{sched['gain']:g}/{tau}"] == min(sched_costs.values()) <= min(costs.values())
    )
    assert len(sched_costs) == len(tiny.gains) + (len(tiny.gains) - 1) * len(
        study_plan.SCHEDULE_TAUS
    )
    # reading the tables is what touches test, once per policy (then cached in test.json)
    seen.clear()
    study_plan.verdict_table(tmp_path, [tiny])
    assert TEST_SEED in seen
    n = len(seen)
    study_plan.verdict_table(tmp_path, [tiny])
    assert len(seen) == n


def test_row_cost_is_the_trainers_cost_and_metrics_are_consistent(tiny):
    cfg = tiny.run_config("watts_strogatz", "distributed_mlp", 0)
    problem = study_measure.split_problem(cfg, TEST_SEED, tiny.n_test)
    policy = direct.make_policy(cfg, problem.comm_graph)
    with torch.no_grad():
        ro = direct.rollout(cfg, problem, policy, problem.test)
    m = study_measure.measure(cfg, policy, TEST_SEED, tiny.n_test)
    assert m["cost"] == pytest.approx(float(ro.cost), rel=1e-12)
    assert m["control_energy"] == pytest.approx(float(ro.energy.mean()), rel=1e-12)
    assert m["r_frequency_T_mean"] == pytest.approx(float(order_parameter(ro.x).mean()), rel=1e-12)
    assert 0 <= m["effort"] <= m["cost"] and m["diverged"] == 0.0
    assert m["r_phase_T_min"] <= m["r_phase_T_mean"] <= 1.0
    assert {"accurate_cost", "first_order_r_phase_hold_mean", "dg_failed_steps"} <= set(m)
    # a zero gain leaves the second-order plant's frequencies where they are
    z = study_measure.measure(cfg, ConstantGain(8, 0.0), TEST_SEED, tiny.n_test)
    assert z["control_energy"] == 0.0 and z["effort"] == 0.0
    assert z["u_max_abs"] == 0.0 and math.isnan(z["u_sign_flip_rate"]) is False


@pytest.mark.parametrize("plant", ["second_order", "first_order"])
def test_accurate_plant_check_matches_a_reference_ode_solution(plant, monkeypatch):
    """Sampled-data loop, gain held over each period, plant by RK4 sub-steps against solve_ivp."""
    task = _tiny(monkeypatch, base="effort-v1" if plant == "second_order" else "phase-v1")
    cfg = task.run_config("watts_strogatz", "distributed_mlp", 0)
    problem = study_measure.split_problem(cfg, TEST_SEED, 2)
    policy = DistributedMLP(problem.comm_graph, hidden=8, seed=3, dtype=torch.float64)
    with torch.no_grad():
        for p in policy.parameters():
            p.mul_(3.0)  # gains of a few units: a loop that moves
    dt, n_steps = cfg.env.dt, 6
    with torch.no_grad():
        ro = closed_loop_rollout(
            policy,
            problem.plant.replace(integrator="rk4"),
            problem.test.theta0,
            problem.test.x0,
            dt,
            n_steps,
            record=True,
            substeps=study_measure.SUBSTEPS,
        )
    adj = torch.zeros(8, 8, dtype=torch.float64)
    adj[problem.edges.src, problem.edges.dst] = problem.edges.weight
    kappa, omega = problem.coupling, problem.omega.double()

    def rhs(u):
        def f(_, s):
            th = torch.as_tensor(s[:8])
            diff = th[None, :] - th[:, None]  # theta_j - theta_i
            if plant == "first_order":
                return (omega + kappa * u * (adj * torch.sin(diff)).sum(1)).numpy()
            x = torch.as_tensor(s[8:])
            dx = x[None, :] - x[:, None]
            return np.concatenate(
                [x.numpy(), (kappa * u * (adj * torch.cos(diff) * dx).sum(1)).numpy()]
            )

        return f

    for b in range(2):
        theta, x = problem.test.theta0[b].clone(), problem.test.x0[b].clone()
        state = policy.initial_state((), dtype=torch.float64)
        for k in range(n_steps):
            with torch.no_grad():
                state, u = policy.step(state, x[:, None], dt)
            gain = plant_gain(u).reshape(8)
            assert torch.allclose(gain, ro.u[k, b])
            s0 = theta.numpy() if plant == "first_order" else np.concatenate([theta, x])
            sol = solve_ivp(rhs(gain), (0, dt), s0, rtol=1e-11, atol=1e-12)
            end = torch.as_tensor(sol.y[:, -1])
            theta = end[:8]
            if plant == "first_order":
                x = torch.as_tensor(rhs(gain)(0, end.numpy()))
            else:
                x = end[8:]
            assert torch.allclose(ro.theta[k + 1, b], theta, atol=1e-8)
            if plant == "second_order":
                assert torch.allclose(ro.x[k + 1, b], x, atol=1e-8)


def test_a_failed_discrete_gradient_solve_is_recorded_and_reported(
    tiny, tmp_path, monkeypatch, capsys
):
    real = ph_discrete._dg_step

    def failing(*args, **kwargs):
        xi_next, u, info = real(*args, **kwargs)
        return xi_next, u, {**info, "converged": False, "max_residual": 0.5}

    def no_fused(*args, **kwargs):
        raise direct_fused.NotConverged("forced")

    import train.closed_loop as rollout_module
    import train.loop_adjoint as direct_fused

    monkeypatch.setattr(ph_discrete, "_dg_step", failing)
    monkeypatch.setattr(rollout_module, "ph_dg_rollout", no_fused)
    cfg = tiny.run_config("watts_strogatz", "ph", 0).replace(epochs=1)
    assert cfg.controller_step == "discrete_gradient"
    with pytest.warns(RuntimeWarning, match="did not converge"):
        direct.train(cfg, out=tmp_path / "run", progress=False)
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["training_dg_failed_steps"] == metrics["training_dg_steps"] > 0
    assert metrics["dg_failed_steps"] > 0 and metrics["dg_max_residual"] == 0.5
    assert "discrete-gradient solves of training did not converge" in capsys.readouterr().err
    # the row's own evaluation counts them too
    _, policy = direct.load_run(tmp_path / "run").config, direct.load_run(tmp_path / "run").policy
    with pytest.warns(RuntimeWarning):
        m = study_measure.measure(cfg, policy, TEST_SEED, 3)
    assert m["dg_failed_steps"] == m["dg_steps"] > 0 and m["dg_max_residual"] == 0.5


@pytest.mark.slow
def test_tiny_plan_writes_the_page_with_every_row_and_keeps_the_prose(tiny, tmp_path, monkeypatch):
    runs, out, figs = tmp_path / "runs", tmp_path / "results.md", tmp_path / "figs"
    tables = study_plan.tables_page(out, tiny.name)
    out.write_text(
        "# Title\n\nHand-written prose.\n\n<!-- BEGIN verdict tiny-v1 -->\nstale\n"
        "<!-- END verdict tiny-v1 -->\n"
    )
    study_plan.write_study(runs, out, figs, tasks=[tiny.name], train_missing=False)
    text, full = out.read_text(), tables.read_text()
    assert "Hand-written prose." in text and "stale" not in text and "| incomplete |" in text
    summary = full.split("<!-- BEGIN summary tiny-v1 -->")[1].split("<!-- END summary")[0]
    assert "| pH | not run |" in summary and "| zero gain | " in summary
    assert "<!-- BEGIN task tiny-v1 -->" not in text  # the tables are on the task's page
    assert full.index("BEGIN summary tiny-v1") < full.index("BEGIN task tiny-v1")
    assert "Not run yet (0 of 2 seeds): pH, distributed MLP." in full
    assert "| zero gain | 1 |" in full and "| best schedule" in full
    written = study_plan.write_study(runs, out, figs, tasks=[tiny.name], max_runs=2)
    assert all(p.exists() for p in written) and tables in written
    full = tables.read_text()
    assert "| pH, DG step, certified | 1 of 2 |" in full and "| distributed MLP | 1 of 2 |" in full
    study_plan.write_study(runs, out, figs, tasks=[tiny.name])
    text, full = out.read_text(), tables.read_text()
    assert "| pH, DG step, certified | 2 of 2 |" in full and "| incomplete |" not in text
    assert "not run" not in full.split("<!-- BEGIN summary tiny-v1 -->")[1].split("<!-- END")[0]
    assert study_plan.write_study(runs, out, figs, tasks=[tiny.name], train_missing=False)
    assert out.read_text() == text and tables.read_text() == full  # idempotent
    with pytest.raises(Exception, match="unknown study task"):
        study_plan.write_study(runs, out, figs, tasks=["nope-v0"])
    # a run of other settings (an older plan's) is refused by name, never read or reused
    e = study_plan.plan_entries([tiny.name])[0]
    _tiny(monkeypatch, n_val=7)
    with pytest.raises(ConfigError, match=r"other settings than the plan's.*'n_val'"):
        study_plan.test_metrics(runs, e)
    with pytest.raises(ConfigError, match="move the folder away"):
        study_plan.ensure(runs, e, progress=False)


def test_effort_sweep_table_has_each_weights_own_constant_gain(tmp_path, monkeypatch):
    base = registered("effort-v1").env.beta
    task = _tiny(monkeypatch, name="tiny-sweep-v1", betas=(1e-4, base), pareto_policies=("ph",))
    sweep = [e for e in study_plan.plan_entries([task.name]) if e.beta is not None]
    assert [(e.policy, e.beta, e.seed) for e in sweep] == [("ph", 1e-4, 0), ("ph", 1e-4, 1)]
    assert study_plan.sweep_table(tmp_path, task).count("not run") == 2
    for e in sweep:
        study_plan.ensure(tmp_path, e, progress=False)
    table = study_plan.sweep_table(tmp_path, task)
    low, high = table.splitlines()[2:]
    assert low.startswith("| 0.0001 |") and "not run" not in low and "not run" in high
    for beta in (1e-4, None):  # each weight's gain is the validation minimum at that weight
        sel = study_plan._selection(tmp_path, task, "watts_strogatz", beta)
        costs = sel["validation_cost"]
        assert costs[f"{sel['gain']:g}"] == min(costs.values())
        assert f"u = {sel['gain']:g}: " in (low if beta else high)
    low_costs = study_plan._selection(tmp_path, task, "watts_strogatz", 1e-4)["validation_cost"]
    base_costs = study_plan._selection(tmp_path, task, "watts_strogatz")["validation_cost"]
    assert low_costs["0"] == base_costs["0"] and low_costs["20"] < base_costs["20"]  # effort term


def test_a_twin_task_trains_its_own_rows_and_reads_the_others_baselines(tmp_path, monkeypatch):
    """A study task on another's problem (another controller step, a variant row) trains only its
    own rows, reads the other's baselines, and reports Theorem 2's bound per pH controller."""
    base = _tiny(monkeypatch)
    twin = StudyTask(
        config=base.config.replace(controller_step="euler"),
        key="tiny-v1-euler",
        topologies=base.topologies,
        policies=("ph", "ph_rest"),
        variants={"ph_rest": {"policy": "ph", "bias": False}},
        baselines_from=base.name,
        seeds=base.seeds,
        gains=base.gains,
    )
    monkeypatch.setitem(TASKS, twin.name, twin)
    assert twin.registered == base.name and twin.summary == base.summary
    plan = study_plan.plan_entries([twin.name])
    assert {(e.task, e.policy) for e in plan} == {
        (twin.name, "ph"),
        (twin.name, "ph_rest"),
        (base.name, "distributed_mlp"),
    }
    assert len(plan) == len(set(plan))
    assert len(study_plan.plan_entries([base.name, twin.name])) == 8  # the baselines once
    rest = twin.run_config("watts_strogatz", "ph_rest", 0)
    assert rest.policy == "ph" and rest.bias is False and rest.controller_step == "euler"
    with pytest.raises(ConfigError, match="variant"):
        StudyTask(config=base.config, key="bad", variants={"ph": {"policy": "ph"}})
    runs, out, figs = tmp_path / "runs", tmp_path / "results.md", tmp_path / "figs"
    study_plan.write_study(runs, out, figs, tasks=[twin.name])
    assert not (runs / base.name / "watts_strogatz" / "ph").exists()  # not the other's pH
    full = study_plan.tables_page(out, twin.name).read_text()
    # these small Euler controllers lie inside the Euler step's certified region (theta < 1)
    assert "| pH, Euler step, certified | 2 of 2 |" in full
    assert "| pH from rest, Euler step, certified | 2 of 2 |" in full
    assert "| distributed MLP | 2 of 2 |" in full
    verdict = out.read_text().split(f"<!-- BEGIN verdict {twin.name} -->")[1]
    assert "distributed MLP: " in verdict.split("<!-- END")[0]
    for pol in ("ph", "ph_rest"):
        for seed in twin.seeds:
            e = study_plan.Entry(twin.name, "watts_strogatz", pol, seed)
            cert = study_plan.test_metrics(runs, e)["certificate"]
            assert cert["step"] == "euler" and cert["covered"] == (cert["euler_theta"] < 1)
            assert cert["covered"]
            assert cert["plain_bound"] == pytest.approx(1 / twin.config.epsilon)
            # the region's bound: above 1/epsilon by the step's delta and the stored energy
            assert cert["bound"] >= cert["plain_bound"] and cert["dt_stiffness"] > 0
            assert cert["gain"] <= cert["bound"]
            if pol == "ph_rest":  # no bias: xi(0) = 0 is the minimum, no stored energy
                assert cert["stored_energy"] == 0
    assert "Theorem 2 per pH controller" in full and "gain <= bound" in full


@pytest.mark.slow
def test_a_tiny_plan_on_a_local_ray_instance_trains_what_processes_train(
    tiny, tmp_path, monkeypatch
):
    """The runs dispatched as Ray tasks (two CPUs) are bitwise the runs trained one after the
    other in this process; a second dispatch finds them finished and trains nothing."""
    pytest.importorskip("ray")
    from experiments.common import dispatch
    from kuramoto_env import tasks as registry

    monkeypatch.setenv("PYTHONPATH", str(__import__("pathlib").Path(__file__).parent))
    entries = study_plan.plan_entries([tiny.name])
    for e in entries:
        study_plan.ensure(tmp_path / "local", e, progress=False)
    ensure = functools.partial(study_plan.ensure, tmp_path / "ray", progress=False)
    job = functools.partial(
        with_tasks, {tiny.name: tiny}, {tiny.name: registry.get_task(tiny.name)}, ensure
    )
    done = []
    dispatch(job, entries, 2, engine="ray", on_done=done.append)
    assert sorted(done, key=str) == sorted(entries, key=str)  # each reported once
    for e in entries:
        a = torch.load(study_plan.run_dir(tmp_path / "local", e) / "policy.pt", weights_only=False)
        b = torch.load(study_plan.run_dir(tmp_path / "ray", e) / "policy.pt", weights_only=False)
        for key, value in a["state_dict"].items():
            assert torch.equal(value, b["state_dict"][key]), (e, key)
    stamp = {
        e: (study_plan.run_dir(tmp_path / "ray", e) / "metrics.json").stat().st_mtime_ns
        for e in entries
    }
    dispatch(job, entries, 2, engine="ray")  # resumable: finished runs are skipped
    assert all(
        (study_plan.run_dir(tmp_path / "ray", e) / "metrics.json").stat().st_mtime_ns == t
        for e, t in stamp.items()
    )
    with pytest.raises(ValueError, match="unknown engine"):
        dispatch(job, entries, 2, engine="dask")


@pytest.mark.slow
def test_committed_results_regenerate_the_tables_on_a_fresh_clone(tiny, tmp_path):
    """``--commit``: each run's small outputs are committed as they finish (checkpoints and logs
    stay out); a fresh clone rewrites the same pages from them and has nothing to train."""
    import shutil
    import subprocess
    from pathlib import Path

    def git(*args, cwd=tmp_path / "repo"):
        out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True)
        return out.stdout

    repo = tmp_path / "repo"
    (repo / "results").mkdir(parents=True)
    git("init", "--quiet")
    git("config", "user.email", "study@example.org")
    git("config", "user.name", "study")
    root = Path(__file__).resolve().parents[1]
    shutil.copy(root / "results" / ".gitignore", repo / "results" / ".gitignore")
    (repo / "notes.txt").write_text("staged, not part of a result\n")
    git("add", "notes.txt")
    runs = repo / "results" / "study"
    out, figs = tmp_path / "a" / "results.md", tmp_path / "a" / "figs"
    study_plan.write_study(runs, out, figs, tasks=[tiny.name], commit=True)
    entries = study_plan.plan_entries([tiny.name])
    log = git("log", "--format=%s")
    for e in entries:
        name = str(study_plan.run_dir(Path(), e))
        assert f"Results: {name} trained" in log and f"Results: {name} tested" in log
    tracked = git("ls-tree", "-r", "--name-only", "HEAD").split()
    assert "notes.txt" not in tracked  # what else was staged stays staged, uncommitted
    for e in entries:
        leaf = study_plan.run_dir(Path("results/study"), e)
        for f in ("config.json", "metrics.json", "policy.pt", "test.json"):
            assert str(leaf / f) in tracked
    assert not [t for t in tracked if "checkpoint" in t or "/logs/" in t]
    # a new machine: a clone, the tables from the committed results alone, nothing trained
    git("clone", "--quiet", str(repo), str(tmp_path / "clone"), cwd=tmp_path)
    runs2 = tmp_path / "clone" / "results" / "study"
    out2, figs2 = tmp_path / "b" / "results.md", tmp_path / "b" / "figs"
    study_plan.write_study(runs2, out2, figs2, tasks=[tiny.name], train_missing=False)
    assert out2.read_text() == out.read_text()
    page = study_plan.tables_page(out, tiny.name).read_text()
    assert study_plan.tables_page(out2, tiny.name).read_text() == page
    assert not list(runs2.rglob("checkpoint*.pt"))
    study_plan.write_study(runs2, out2, figs2, tasks=[tiny.name], commit=True)
    assert not list(runs2.rglob("checkpoint*.pt"))  # nothing was trained again
    assert git("status", "--porcelain", cwd=tmp_path / "clone") == ""
    with pytest.raises(ValueError, match="inside a git work tree"):
        study_plan.write_study(tmp_path / "elsewhere", out, figs, tasks=[tiny.name], commit=True)

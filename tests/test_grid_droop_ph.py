"""pH beside a droop channel: passive for any weights and any channel gain, the bound with the
droop's damping, the stress scenarios' scaled events, and one tiny task end to end."""

from __future__ import annotations

import json

import networkx as nx
import pytest
import torch
from conftest import tiny_grid_task

import ph_policy
from experiments.grid import droop_ph as dp
from experiments.grid import references as refs
from kuramoto_env import tasks as registry

TINY = "grid9-tiny-dph-v1"


@pytest.fixture
def tiny(monkeypatch):
    tiny_grid_task(monkeypatch, TINY)
    monkeypatch.setattr(dp, "WIDE_KAPPAS", (0.0, 5.0, 50.0))
    monkeypatch.setattr(dp, "LRS", (0.01, 0.1))
    monkeypatch.setattr(dp, "GRID_TASKS", (*dp.GRID_TASKS, TINY))
    return TINY


def _controller(scale: float):
    ph = ph_policy.PortHamiltonianController(
        nx.cycle_graph(4), epsilon=0.1, dtype=torch.float64, seed=1
    )
    with torch.no_grad():
        for p in ph.parameters():
            p.mul_(scale)
    return ph


@pytest.mark.parametrize("floor", [False, True])
@pytest.mark.parametrize("scale", [1.0, 5.0])
def test_droop_channel_keeps_the_loop_passive(scale, floor):
    """With the discrete-gradient step, every period: ``dt y.u >= H' - H + dt min k |y|^2``; with
    the floor, ``k >= k^0`` whatever the learned factors."""
    ph = _controller(scale)
    k0 = torch.tensor([0.5, 1.0, 2.0, 0.1], dtype=torch.float64)
    policy = dp.DroopPH(ph, k0, floor=floor)
    with torch.no_grad():
        policy.log_k.copy_(torch.tensor([-30.0, 0.5, 1.0, 2.0]))
    k_min = float(policy.gains().min())
    assert k_min > 0
    assert bool((policy.gains() >= k0).all()) == floor
    gen = torch.Generator().manual_seed(0)
    xi = policy.initial_state((8,), dtype=torch.float64)
    dt = 0.5
    with torch.no_grad():
        for _ in range(20):
            y = 3 * torch.randn(8, 4, 1, generator=gen, dtype=torch.float64)
            nxt, u = policy.step(xi, y, dt, method="discrete_gradient")
            supplied = dt * (y * u).sum((-1, -2))
            stored = policy.hamiltonian(nxt) - policy.hamiltonian(xi)
            assert torch.all(supplied >= stored + dt * k_min * (y * y).sum((-1, -2)) - 1e-9)
            xi = nxt


def test_scaled_events_scale_only_the_event():
    cond = registry.get_task("grid9-trip-v1").data(0).test
    twice = dp.scaled(cond, 2.0)
    assert torch.equal(twice.w, 2 * cond.w) and torch.equal(twice.theta0, cond.theta0)
    assert torch.equal(twice.machine, cond.machine)


def test_a_delayed_event_is_off_then_the_held_event(tiny):
    study = refs.GridStudy.of(tiny)
    cond = study.data.test
    w = dp.delayed_event(study, cond)
    assert w.shape == (study.n_steps, len(cond), study.n_agents)
    on = (w != 0).any(-1)  # (n, S)
    starts = on.double().argmax(0)
    assert bool((starts <= study.n_steps // 2).all()) and bool(on[-1].all())
    for s in range(len(cond)):
        k = int(starts[s])
        assert not bool(on[:k, s].any())
        assert torch.equal(w[k:, s], cond.w[s].expand(study.n_steps - k, -1))
    assert torch.equal(dp.delayed_event(study, cond), w)  # the same starts for every policy


def test_one_tiny_task_end_to_end(tiny, tmp_path, monkeypatch):
    r = dp.run_task(tiny, epochs=2, iterations=1, results_dir=tmp_path)
    study = refs.GridStudy.of(tiny)
    k0 = ph_policy.Droop.from_kappa(study.grid, r["kappa"]).gains
    for label in dp.POLICIES:  # every trained policy is kept and evaluates as it was tested
        for seed, sc in zip(dp.TRAIN_SEEDS, r["policies"][label]["scenarios"], strict=True):
            path = dp.policy_path(tmp_path, tiny, label, seed)
            kept = dp.load_policy(study, label, seed, k0, path)
            assert refs.cost(study, kept, "test") == sc["nominal"]["cost"]
    for label in ("per-machine droop", "pH", "pH + droop channel"):
        p = r["policies"][label]
        assert p["lr"] == min(dp.LRS, key=lambda v: p["validation_by_lr"][str(v)])
        assert len(p["scenarios"]) == 3  # one per seed
        assert set(p["scenarios"][0]) == {*dp.SCENARIOS, dp.RANDOM_TIME}
        g = p["gain"]
        assert g["gain"] <= g["bound"] + 1e-9 and g["bound_with_droop"] <= g["bound"] + 1e-12
    droop = r["policies"]["droop"]
    assert droop["scenarios"][0]["nominal"]["cost"] == pytest.approx(
        refs.cost(
            refs.GridStudy.of(tiny),
            ph_policy.Droop.from_kappa(refs.GridStudy.of(tiny).grid, r["kappa"]),
            "test",
        )
    )
    (tmp_path / f"{tiny}.json").write_text(json.dumps(r))
    page = tmp_path / "page.md"
    monkeypatch.setattr("sys.argv", ["droop_ph", "--render", str(page), "--results", str(tmp_path)])
    dp.main()
    assert f"**{tiny}**" in page.read_text()


@pytest.mark.parametrize(
    ("flag", "name"), [("--render", "grid_references.md"), ("--render-stress", "grid_stress.md")]
)
def test_the_pages_are_rendered_from_the_committed_results(tmp_path, monkeypatch, flag, name):
    """docs/grid_references.md's and docs/grid_stress.md's tables are what --render and
    --render-stress make of results/grid/."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    page = root / "docs" / name
    copy = tmp_path / "page.md"
    copy.write_text(page.read_text())
    monkeypatch.chdir(root)
    target = f"docs/{name}"
    monkeypatch.setattr("sys.argv", ["droop_ph", flag, target, "--results", "results/grid"])
    monkeypatch.setattr(dp, "Path", lambda p: copy if p == target else Path(p))
    dp.main()
    assert copy.read_text() == page.read_text()


@pytest.mark.slow
def test_restored_policies_are_the_kept_ones(tiny, tmp_path):
    r = dp.run_task(tiny, epochs=2, iterations=1, results_dir=tmp_path, policies=("pH",))
    (tmp_path / f"{tiny}.json").write_text(json.dumps(r))
    path = dp.policy_path(tmp_path, tiny, "pH", 1)
    kept = torch.load(path, weights_only=True)
    path.unlink()
    dp.restore_policies(tiny, tmp_path, ["pH"])
    restored = torch.load(path, weights_only=True)
    assert all(torch.equal(kept[k], restored[k]) for k in kept)
    r["policies"]["pH"]["scenarios"][0]["nominal"]["cost"] += 1e-12  # a file that disagrees
    (tmp_path / f"{tiny}.json").write_text(json.dumps(r))
    with pytest.raises(RuntimeError, match="pH seed 0 retrained gives"):
        dp.restore_policies(tiny, tmp_path, ["pH"])


def test_stress_refuses_a_policy_file_of_another_run(tiny, tmp_path, monkeypatch):
    r = dp.run_task(tiny, epochs=2, iterations=1, results_dir=tmp_path, policies=("pH",))
    r["policies"]["pH"]["scenarios"][1]["nominal"]["cost"] *= 1.5
    (tmp_path / f"{tiny}.json").write_text(json.dumps(r))
    monkeypatch.setattr(dp.GridStudy, "tripped_plant", lambda self: (self.data.plant, "line 1-2"))
    with pytest.raises(RuntimeError, match="pH of seed 1 gives test J"):
        dp.stress_task(tiny, tmp_path)


def test_weight_noise_perturbs_the_trained_numbers_only():
    ph = _controller(1.0)
    k0 = torch.tensor([0.5, 1.0, 2.0, 0.1], dtype=torch.float64)
    policy = dp.DroopPH(ph, k0)
    same = dp.noisy(policy, 0.0)
    for (name, a), b in zip(policy.state_dict().items(), same.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    moved = dp.noisy(policy, 0.3)
    before, after = policy.state_dict(), moved.state_dict()
    for name in ("ph.A", "ph.G", "k0"):
        assert not torch.equal(before[name], after[name]), name
    for name in ("log_k", "ph.row", "ph.col"):
        assert torch.equal(before[name], after[name]), name
    assert torch.equal(dp.noisy(policy, 0.3).k0, moved.k0)  # one seeded generator
    assert torch.equal(policy.k0, k0)  # the original is untouched


@pytest.mark.slow
def test_the_kept_policies_run_the_extra_scenarios(tiny, tmp_path, monkeypatch):
    pytest.importorskip("pandapower.networks")
    r = dp.run_task(tiny, epochs=2, iterations=1, results_dir=tmp_path)
    (tmp_path / f"{tiny}.json").write_text(json.dumps(r))
    s = dp.stress_task(tiny, tmp_path)
    assert s["tripped_line"].startswith("line ")
    study = refs.GridStudy.of(tiny)
    for p in s["policies"].values():
        assert len(p["extra"]) == len(p["scenarios"])
        assert set(p["extra"][0]) == set(dp.EXTRA)
    # the lossy column of the uniform droop is that droop's cost on the lossy plant
    droop = ph_policy.Droop.from_kappa(study.grid, r["kappa"])
    lossy = study.metrics(droop, study.data.test, plant=study.lossy_plant())["cost"].mean()
    assert s["policies"]["droop"]["extra"][0]["lossy"]["cost"] == float(lossy)
    assert "line trip: J" in dp.render_stress([s]) and "line trip" not in dp.render([s])
    with pytest.raises(FileNotFoundError, match="run --task"):
        dp.stress_task(tiny, tmp_path / "nothing")
    # a second call computes only the scenarios the file lacks, and gives the same numbers
    full = json.loads(json.dumps(s))
    for p in s["policies"].values():
        for e in p["extra"]:
            del e["line trip"]
    (tmp_path / f"{tiny}.json").write_text(json.dumps(s))
    asked = []
    real = dp.extra_metrics

    def spy(*args):
        asked.append(tuple(args[4]))
        return real(*args)

    monkeypatch.setattr(dp, "extra_metrics", spy)
    assert dp.stress_task(tiny, tmp_path) == full
    assert set(asked) == {("line trip",)}


@pytest.mark.parametrize("kind", ["ph", "mlp"])
def test_a_link_down_cuts_that_neighbour_only(kind):
    """After :func:`links_down` of link {0, 1} on a 4-cycle, ``u_0`` no longer reads ``y_1`` and
    still reads ``y_3``; the faulted pH controller is still passive per period."""
    graph = nx.cycle_graph(4)
    if kind == "ph":
        policy = _controller(1.0)
    else:
        policy = ph_policy.DistributedMLP(graph, dtype=torch.float64, seed=0)
    faulted = dp.links_down(policy, graph, [(0, 1)])
    gen = torch.Generator().manual_seed(3)
    xi = (
        torch.randn(4, policy.state_dim, generator=gen, dtype=torch.float64)
        if kind == "ph"
        else None
    )
    y = torch.randn(4, 1, generator=gen, dtype=torch.float64, requires_grad=True)

    def out(p):
        if kind == "ph":
            return p.step(xi, y, 0.1, method="discrete_gradient")[1]
        return p.policy(y)

    for p, reads_1 in ((policy, True), (faulted, False)):
        (grad,) = torch.autograd.grad(out(p)[0, 0], y)
        assert (float(grad[1].abs()) > 0) == reads_1
        assert float(grad[3].abs()) > 0
    if kind == "ph":
        with torch.no_grad():
            yy = 3 * torch.randn(8, 4, 1, generator=gen, dtype=torch.float64)
            x0 = faulted.initial_state((8,), dtype=torch.float64) + 0.5
            nxt, u = faulted.step(x0, yy, 0.5, method="discrete_gradient")
            stored = faulted.hamiltonian(nxt) - faulted.hamiltonian(x0)
            assert torch.all(0.5 * (yy * u).sum((-1, -2)) >= stored - 1e-9)


def test_failed_links_are_a_seeded_share():
    graph = nx.complete_graph(10)
    a = dp.failed_links(graph, 0.2)
    assert len(a) == 9 and a == dp.failed_links(graph, 0.2) and set(a) <= set(graph.edges())
    assert len(dp.failed_links(graph, 1.0)) == 45

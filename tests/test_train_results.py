"""Results tables and figures: generated from runs' metrics, markers rewritten in place."""

import json

import pytest

from train.figures import ConstantGain, ensure_run, fig_uncontrolled, run_dir
from train.results import PLAN, write_results

FAKE = {
    "r_final_train": 0.99999,
    "r_final_test_mean": 0.99876,
    "r_final_test_min": 0.95,
    "r_hold_test_mean": 0.9991,
    "control_energy": 1234.5,
    "train_seconds": 3.25,
}


def test_results_tables_come_from_metrics_and_keep_the_prose(tmp_path):
    runs = tmp_path / "runs"
    d = run_dir(runs, "paper", "ph", "watts_strogatz")
    d.mkdir(parents=True)
    (d / "metrics.json").write_text(json.dumps(FAKE))
    out = tmp_path / "results.md"
    out.write_text(
        "# Title\n\nHand-written prose.\n\n"
        "<!-- BEGIN table paper second_order -->\nstale\n<!-- END table paper second_order -->\n"
        "\nMore prose.\n"
    )
    write_results(runs, out, train_missing=False)
    text = out.read_text()
    assert "Hand-written prose." in text and "More prose." in text and "stale" not in text
    row = next(line for line in text.splitlines() if line.startswith("| watts_strogatz | pH"))
    assert "0.99999" in row and "0.99876" in row and "0.95000" in row and "1.23e+03" in row
    assert "| complete | pH (ours) | not run |" in text
    assert "<!-- BEGIN one-ic finding -->" in text
    # Idempotent: a second pass leaves the file unchanged.
    write_results(runs, out, train_missing=False)
    assert out.read_text() == text


def test_plan_covers_every_preset_topology_and_policy():
    assert len(PLAN) == len(set(PLAN)) == 4 * 4 * (1 + 1 + 2)
    assert PLAN[0] == ("paper", "second_order", "complete", "ph")


def test_a_run_made_with_other_settings_is_kept_aside_and_retrained(tmp_path):
    tiny = dict(n_agents=8, n_train=1, n_test=4, fine_check=False, hold_factor=1)
    out = ensure_run(tmp_path, "paper", "ph", "watts_strogatz", progress=False, epochs=2, **tiny)
    first = json.loads((out / "metrics.json").read_text())
    # Same settings (a resumable field aside): the finished run is reused as it is.
    ensure_run(
        tmp_path, "paper", "ph", "watts_strogatz", progress=False, epochs=2, threads=0, **tiny
    )
    assert json.loads((out / "metrics.json").read_text()) == first
    # Other settings: the old folder is kept under another name and the run is trained anew.
    ensure_run(tmp_path, "paper", "ph", "watts_strogatz", progress=False, epochs=3, **tiny)
    assert json.loads((out / "metrics.json").read_text())["epochs"] == 3
    stale = out.with_name(out.name + ".stale-0")
    assert json.loads((stale / "metrics.json").read_text()) == first


@pytest.mark.parametrize("policy", ["ph", "distributed_mlp"])
def test_fields_a_policy_does_not_read_do_not_change_its_run(tmp_path, policy):
    import dataclasses

    from train.config import PH_FIELDS, get_preset, unused_fields
    from train.direct import train

    tiny = dict(n_agents=8, n_train=2, n_test=4, fine_check=False, hold_factor=1, epochs=2)
    base = dataclasses.replace(get_preset("paper"), policy=policy, **tiny)
    other = {
        "epsilon": 0.3,
        "state_dim": 3,
        "init_scale": 0.5,
        "hamiltonian": "quadratic",
        "bias": False,
        "amplitude": 2.0,
        "alpha_bound": "collatz",
        "controller_step": "discrete_gradient",
        "hidden": 7,
    }
    changed = dataclasses.replace(base, **{k: other[k] for k in unused_fields(policy)})
    _, a = train(base, progress=False)
    _, b = train(changed, progress=False)
    assert a["losses"] == b["losses"] and a["r_final_test_mean"] == b["r_final_test_mean"]
    # A run started before such a change resumes after it.
    train(base, out=tmp_path / "r", progress=False)
    _, resumed = train(changed, out=tmp_path / "r", resume=True, progress=False)
    assert resumed["losses"] == a["losses"]
    assert set(unused_fields(policy)) <= set(other) and set(PH_FIELDS) <= set(other)
    # ...and the staleness check of the results plan ignores them: the run is reused.
    out = ensure_run(tmp_path, "paper", policy, "watts_strogatz", progress=False, **tiny)
    first = json.loads((out / "metrics.json").read_text())
    ensure_run(
        tmp_path,
        "paper",
        policy,
        "watts_strogatz",
        progress=False,
        **tiny,
        **{k: other[k] for k in unused_fields(policy)},
    )
    assert json.loads((out / "metrics.json").read_text()) == first
    assert not out.with_name(out.name + ".stale-0").exists()


def test_uncontrolled_figure_is_written(tmp_path):
    path = fig_uncontrolled(tmp_path / "u.png", n_agents=8, n_test=16)
    assert path.exists() and path.stat().st_size > 1000


def test_constant_gain_gives_the_plant_gain_through_plant_gain():
    import torch

    from ph_policy import plant_gain

    pol = ConstantGain(4, gain=2.0)
    state = pol.initial_state((3,), dtype=torch.float64)
    _, u = pol.step(state, torch.zeros(3, 4, 1, dtype=torch.float64), 0.1)
    assert torch.equal(plant_gain(u), torch.full((3, 4), 2.0, dtype=torch.float64))

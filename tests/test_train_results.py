"""The paper-reproduction pipeline (experiments.paper): runs trained only when missing (an interrupted one
resumed), fields a policy does not read, the figures."""

import json

import pytest
import torch

from experiments.paper.figures import ensure_run, fig_uncontrolled, run_dir
from ph_policy import ConstantGain, plant_gain
from train.config import get_preset
from train.direct import train

TINY = dict(n_agents=8, n_train=1, n_test=4, fine_check=False, hold_factor=1)


@pytest.fixture(autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def test_a_finished_run_is_reused_and_an_interrupted_one_resumed(tmp_path):
    out = ensure_run(tmp_path, "paper", "ph", "watts_strogatz", progress=False, epochs=2, **TINY)
    assert out == run_dir(tmp_path, "paper", "ph", "watts_strogatz")
    first = (out / "metrics.json").read_bytes()
    # a finished run is reused as it is
    ensure_run(tmp_path, "paper", "ph", "watts_strogatz", progress=False, epochs=2, **TINY)
    assert (out / "metrics.json").read_bytes() == first
    # a run without metrics.json resumes from its checkpoint: the same as an uninterrupted one
    (out / "metrics.json").unlink()
    ensure_run(tmp_path, "paper", "ph", "watts_strogatz", progress=False, epochs=3, **TINY)
    resumed = json.loads((out / "metrics.json").read_text())
    cfg = get_preset("paper").replace(topology="watts_strogatz", policy="ph", epochs=3, **TINY)
    _, ref = train(cfg, progress=False)
    assert resumed["epochs"] == 3 and resumed["losses"] == ref["losses"]
    assert resumed["r_final_test_mean"] == ref["r_final_test_mean"]


@pytest.mark.parametrize("policy", ["ph", "distributed_mlp"])
def test_fields_a_policy_does_not_read_do_not_change_its_run(tmp_path, policy):
    base = get_preset("paper").replace(policy=policy, **{**TINY, "n_train": 2}, epochs=2)
    other = {
        "epsilon": 0.3,
        "state_dim": 3,
        "init_scale": 0.5,
        "hamiltonian": "quadratic",
        "bias": False,
        "amplitude": 2.0,
        "alpha_bound": "collatz",
        "controller_step": "discrete_gradient",
        "euler_theta": 0.5,
        "hidden": 7,
    }
    unused = base.unused_fields
    assert set(unused) <= set(other) and unused
    changed = base.replace(**{k: other[k] for k in unused})
    _, a = train(base, progress=False)
    _, b = train(changed, progress=False)
    assert a["losses"] == b["losses"] and a["r_final_test_mean"] == b["r_final_test_mean"]
    # A run started before such a change resumes after it.
    train(base, out=tmp_path / "r", progress=False)
    _, resumed = train(changed.replace(epochs=3), out=tmp_path / "r", resume=True, progress=False)
    _, ref = train(base.replace(epochs=3), progress=False)
    assert resumed["losses"] == ref["losses"]


def test_uncontrolled_figure_is_written(tmp_path):
    path = fig_uncontrolled(tmp_path / "u.png", n_agents=8, n_test=16)
    assert path.exists() and path.stat().st_size > 1000


def test_constant_gain_gives_the_plant_gain_through_plant_gain():
    """The uncontrolled figure's reference policy: every node applies the gain at every step."""
    pol = ConstantGain(4, gain=2.0)
    state = pol.initial_state((3,), dtype=torch.float64)
    _, u = pol.step(state, torch.zeros(3, 4, 1, dtype=torch.float64), 0.1)
    assert torch.equal(plant_gain(u), torch.full((3, 4), 2.0, dtype=torch.float64))

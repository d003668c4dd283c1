"""Direct trainer: CLI smoke run, exact resume, run folders, structural guarantees after training."""

import json
import math
import os
import signal
from pathlib import Path

import pytest
import torch

from train import direct
from train.cli import main
from train.config import TrainConfig
from train.direct import (
    METRIC_FIELDS,
    build_problem,
    load_run,
    make_policy,
    resume,
    summary_line,
    train,
)
from train.runio import RunFileError

TINY = [
    "--n-agents", "8",
    "--topology", "watts_strogatz",
    "--epochs", "12",
    "--n-train", "4",
    "--n-test", "16",
    "--lr", "0.05",
    "--no-fine-check",
    "--no-progress",
]  # fmt: skip


def tiny_config(**kw) -> TrainConfig:
    base = dict(
        topology="watts_strogatz",
        n_agents=8,
        epochs=6,
        n_train=6,
        batch_size=4,
        n_test=8,
        lr=0.05,
        checkpoint_every=2,
        fine_check=False,
    )
    base.update(kw)
    return TrainConfig().replace(**base)


def test_cli_smoke_writes_metrics_and_loss_decreases(tmp_path: Path, capsys):
    out = tmp_path / "run"
    assert main(["direct", *TINY, "--out", str(out)]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["env"]["n_agents"] == 8 and cfg["epochs"] == 12 and cfg["preset"] == "paper"
    metrics = json.loads((out / "metrics.json").read_text())
    for name in METRIC_FIELDS:
        assert name in metrics, name
        assert isinstance(metrics[name], (int, float))
    assert metrics["epochs"] == 12
    assert len(metrics["losses"]) == 12
    assert metrics["final_loss"] < metrics["initial_loss"]
    for name in ("r_final_train", "r_final_test_mean", "r_final_test_min", "r_hold_test_mean"):
        assert 0.0 <= metrics[name] <= 1.0 + 1e-6
    assert metrics["r_final_test_min"] <= metrics["r_final_test_mean"]
    assert metrics["control_energy"] > 0 and metrics["train_seconds"] > 0
    assert (out / "checkpoint.pt").exists()
    assert not list(out.glob("*.tmp")), "temporary checkpoint files left behind"
    # The printed summary is one line: the held-out cost beside the references, then the file.
    printed = capsys.readouterr().out.splitlines()
    assert printed[0] == summary_line(metrics) and printed[1].endswith("metrics.json")
    assert (
        f"J = {metrics['test_cost']:.4g} (zero gain {metrics['zero_gain_test_cost']:.4g}"
        in printed[0]
    )
    # the references are chosen without the held-out set, and are no worse than zero there
    assert metrics["reference"].startswith("constant gain u = ")


def test_cli_refuses_a_folder_holding_another_run(tmp_path: Path, capsys):
    out = tmp_path / "run"
    assert main(["direct", *TINY, "--epochs", "1", "--out", str(out)]) == 0
    assert main(["direct", *TINY, "--epochs", "1", "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    # --resume keeps the run's configuration: another seed is refused, naming the field.
    assert main(["direct", "--resume", str(out), "--seed", "3"]) == 2
    assert "env" in capsys.readouterr().err


@pytest.mark.parametrize("schedule", ["constant", "cosine", "cosine+validation"])
def test_resume_after_interruption_gives_identical_parameters(
    tmp_path: Path, monkeypatch, schedule
):
    cosine = schedule != "constant"
    val = dict(n_val=8, val_every=3) if "validation" in schedule else {}
    cfg = tiny_config(
        lr_schedule="cosine" if cosine else "constant",
        grad_clip=1.0 if cosine else 0.0,
        keep_best=cosine,
        **val,
    )
    ref, _ = train(cfg, out=tmp_path / "ref", progress=False)

    # Interrupt the second run right after its second checkpoint (epoch 4 of 6).
    real_save = direct.save_checkpoint
    calls = {"n": 0}

    def crashing_save(folder, state):
        real_save(folder, state)
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(direct, "save_checkpoint", crashing_save)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, out=tmp_path / "cut", progress=False)
    monkeypatch.setattr(direct, "save_checkpoint", real_save)
    assert torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=True)["epoch"] == 4
    assert torch.load(tmp_path / "cut" / "checkpoint.prev.pt", weights_only=True)["epoch"] == 2
    assert not (tmp_path / "cut" / "metrics.json").exists()

    resumed, metrics = resume(tmp_path / "cut", progress=False)
    for (name, a), (_, b) in zip(
        ref.state_dict().items(), resumed.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), name
    ref_metrics = json.loads((tmp_path / "ref" / "metrics.json").read_text())
    assert metrics["losses"] == ref_metrics["losses"]
    if val:  # the checks at epochs 0 and 3 before the cut, 6 (the last) after it
        assert metrics["validation_costs"] == ref_metrics["validation_costs"]
        assert [e for e, _ in metrics["validation_costs"]] == [0, 3, 6]
    # And the run can be reloaded from disk with the same parameters.
    loaded = load_run(tmp_path / "cut").policy
    for (name, a), (_, b) in zip(
        ref.state_dict().items(), loaded.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), name


def test_keep_best_ends_with_the_parameters_of_the_lowest_loss_epoch():
    # Full batch in float64: an epoch's loss is the training cost at the parameters it started
    # from, so the returned parameters must reproduce the lowest loss of the curve.
    cfg = tiny_config(epochs=10, lr=0.5, batch_size=0, dtype="float64", keep_best=True)
    _, metrics = train(cfg, progress=False)
    losses = metrics["losses"]
    best = min(range(len(losses)), key=losses.__getitem__)
    assert metrics["best_epoch"] == best
    assert metrics["best_epoch_loss"] == losses[best]
    assert metrics["final_loss"] == pytest.approx(losses[best], rel=1e-9)
    last, last_metrics = train(cfg.replace(keep_best=False), progress=False)
    assert last_metrics["losses"] == losses  # same training, only the returned parameters differ
    if best != len(losses) - 1:
        assert last_metrics["final_loss"] != pytest.approx(losses[best], rel=1e-9)


def test_keep_best_on_validation_keeps_the_lowest_validation_cost_and_never_reads_test():
    from experiments.study.metrics import split_cost

    cfg = tiny_config(epochs=9, lr=0.5, dtype="float64", keep_best=True, n_val=12, val_every=2)
    policy, metrics = train(cfg, progress=False)
    checks = metrics["validation_costs"]
    assert [e for e, _ in checks] == [0, 2, 4, 6, 8, 9]  # every val_every epochs and the last
    epoch, cost = min(checks, key=lambda c: c[1])
    assert metrics["best_epoch"] == epoch and metrics["best_validation_cost"] == cost
    # the returned parameters are the chosen ones: the benchmark's cost of the split agrees
    assert split_cost(cfg, policy, cfg.resolved_val_seed(), 12) == pytest.approx(cost, rel=1e-12)
    # the choice does not depend on the held-out (test) set
    other, other_metrics = train(cfg.replace(test_seed=777, n_test=3), progress=False)
    assert other_metrics["validation_costs"] == checks
    for a, b in zip(policy.parameters(), other.parameters(), strict=True):
        assert torch.equal(a, b)
    # ... but it does on the validation set
    _, moved = train(cfg.replace(val_seed=555), progress=False)
    assert moved["validation_costs"] != checks


def _diverge_at(monkeypatch, epoch: int, steps_per_epoch: int) -> None:
    """Make the training cost NaN from ``epoch`` on (as a diverged Adam run does)."""
    import train.direct as direct

    real, calls = direct.rollout, []

    def rollout(*args, **kw):
        ro = real(*args, **kw)
        calls.append(1)
        if len(calls) > epoch * steps_per_epoch:
            ro.cost = ro.cost * float("nan")
        return ro

    monkeypatch.setattr(direct, "rollout", rollout)


def test_divergence_stops_training_with_a_clear_error(monkeypatch):
    cfg = tiny_config(epochs=10, batch_size=0)
    _diverge_at(monkeypatch, 3, 1)
    with pytest.raises(FloatingPointError, match="diverged.*epoch 3"):
        train(cfg, progress=False)


def test_divergence_with_keep_best_stops_and_keeps_the_best(monkeypatch):
    cfg = tiny_config(epochs=10, batch_size=0, dtype="float64", keep_best=True)
    reference, ref_metrics = train(cfg.replace(epochs=3), progress=False)
    _diverge_at(monkeypatch, 3, 1)
    policy, metrics = train(cfg, progress=False)
    assert metrics["diverged_epoch"] == 3
    assert len(metrics["losses"]) == 4 and not math.isfinite(metrics["losses"][-1])
    assert metrics["best_epoch"] == ref_metrics["best_epoch"]
    for a, b in zip(policy.parameters(), reference.parameters(), strict=True):
        assert torch.equal(a, b)


def test_trained_ph_controller_keeps_its_structural_guarantees():
    cfg = tiny_config(epochs=8, lr=0.1, batch_size=0, dtype="float64")
    policy, _ = train(cfg, progress=False)
    init = make_policy(cfg, build_problem(cfg).graph)
    assert not torch.equal(policy.G, init.G), "training did not move G"
    with torch.no_grad():
        mats = policy.matrices()
    j, r, g = mats["J"], mats["R"], mats["G"]
    assert torch.allclose(j, -j.T, atol=1e-12)
    lam_max = torch.linalg.eigvalsh(g @ g.T)[-1]
    assert float(mats["alpha"]) >= policy.epsilon * float(lam_max) * (1 - 1e-9)
    eig_r = torch.linalg.eigvalsh(r)
    assert float(eig_r.min()) >= policy.epsilon * float(lam_max) * (1 - 1e-9)
    # Zero blocks outside the communication pattern (self-loops included), and J block-diagonal.
    n, m, big_n = policy.state_dim, policy.input_dim, policy.n_agents
    pattern = build_problem(cfg).graph
    blocks = g.reshape(big_n, n, big_n, m).abs().sum(dim=(1, 3))
    for i in range(big_n):
        for k in range(big_n):
            if i != k and not pattern.has_edge(i, k):
                assert blocks[i, k] == 0, (i, k)
    jb = j.reshape(big_n, n, big_n, n).abs().sum(dim=(1, 3))
    assert torch.count_nonzero(jb - torch.diag(torch.diag(jb))) == 0


@pytest.mark.parametrize("policy", ["centralised_mlp", "distributed_mlp", "gru", "shared_ph"])
def test_baselines_train_with_the_same_trainer(policy):
    cfg = tiny_config(policy=policy, epochs=5, batch_size=0, hidden=8, lr=0.02)
    _, metrics = train(cfg, progress=False)
    assert metrics["final_loss"] < metrics["initial_loss"]


def test_discretisation_check_reports_a_finer_step():
    cfg = tiny_config(epochs=1, batch_size=0, fine_check=True, hold_factor=2)
    _, metrics = train(cfg, progress=False)
    assert 0.0 <= metrics["r_final_test_mean_fine"] <= 1.0 + 1e-6
    assert 0.0 <= metrics["r_hold_test_mean_fine"] <= 1.0 + 1e-6
    assert metrics["fine_step_dt"] == pytest.approx(cfg.env.dt / 10)
    assert 0.0 <= metrics["u_sign_flip_rate"] <= 1.0
    assert metrics["euler_stiffness"] > 0 and metrics["bias_max_abs"] >= 0


@pytest.mark.parametrize("policy", ["distributed_mlp", "gru"])
def test_rollout_without_autograd_and_in_chunks_gives_the_same_numbers(policy, monkeypatch):
    """The no-grad rollout (preallocated buffers) and the time-chunked disagreement cost are
    memory measures only: bitwise the numbers of the autograd path and of one big sum."""
    from train import closed_loop as ro

    cfg = TrainConfig().replace(n_agents=8, n_train=3, n_test=4, policy=policy, fine_check=False)
    problem = build_problem(cfg)
    pol = make_policy(cfg, problem.graph)
    args = (cfg, problem, pol, problem.test, 2 * cfg.n_steps)
    with_grad = direct.rollout(*args, record=True)
    with torch.no_grad():
        without = direct.rollout(*args, record=True)
    monkeypatch.setattr(ro, "STAGE_CHUNK", 1)  # one step per chunk
    with torch.no_grad():
        chunked = direct.rollout(*args, record=True)
    for other in (without, chunked):
        for name in ("theta", "x", "u", "cost_per_ic", "energy", "r_final"):
            assert torch.equal(getattr(with_grad, name).detach(), getattr(other, name)), name


def test_run_folder_holds_a_portable_policy_and_its_env(tmp_path: Path):
    out = tmp_path / "run"
    policy, metrics = train(tiny_config(epochs=2), out=out, progress=False)
    names = {p.name for p in out.iterdir()}
    assert {"config.json", "env.json", "policy.pt", "checkpoint.pt", "metrics.json"} <= names
    run = load_run(out)
    for (name, a), (_, b) in zip(
        policy.state_dict().items(), run.policy.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), name
    assert run.env_config.omega_seed == run.config.seed  # the network is fixed by the run
    assert run.metrics["final_loss"] == metrics["final_loss"]


def test_metrics_are_strict_json_with_null_for_nan(tmp_path: Path):
    out = tmp_path / "run"
    train(tiny_config(epochs=1, policy="gru", hidden=4, fine_check=True), out=out, progress=False)
    text = (out / "metrics.json").read_text()
    metrics = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in metrics.json"))
    assert metrics["r_final_test_mean_fine"] is None  # the GRU has no finer step


def test_resume_extends_a_constant_lr_run_exactly(tmp_path: Path):
    ref, _ = train(tiny_config(epochs=6), out=tmp_path / "ref", progress=False)
    train(tiny_config(epochs=4), out=tmp_path / "ext", progress=False)
    extended, metrics = resume(tmp_path / "ext", progress=False, epochs=6)
    assert metrics["epochs"] == 6 and len(metrics["losses"]) == 6
    for a, b in zip(ref.parameters(), extended.parameters(), strict=True):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="only"):
        resume(tmp_path / "ext", progress=False, lr=1.0)


def test_cosine_run_cannot_be_extended(tmp_path: Path):
    train(tiny_config(epochs=2, lr_schedule="cosine"), out=tmp_path / "run", progress=False)
    with pytest.raises(ValueError, match="constant learning rate"):
        resume(tmp_path / "run", progress=False, epochs=4)


def test_cli_resume_needs_no_other_flag_and_extends_epochs(tmp_path: Path, capsys):
    out = tmp_path / "run"
    assert main(["direct", *TINY, "--epochs", "2", "--out", str(out)]) == 0
    assert main(["direct", "--resume", str(out), "--epochs", "3", "--no-progress"]) == 0
    assert json.loads((out / "metrics.json").read_text())["epochs"] == 3


def test_cli_default_out_is_named_from_the_run_and_printed(tmp_path: Path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["direct", *TINY, "--epochs", "1", "--seed", "4"]) == 0
    expected = Path("runs/paper-ph-watts_strogatz-seed4")
    assert (expected / "metrics.json").exists()
    assert str(expected) in capsys.readouterr().err


def test_cli_out_that_is_a_file_or_unwritable_is_a_one_line_error(tmp_path: Path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert main(["direct", *TINY, "--out", str(a_file)]) == 2
    err = capsys.readouterr().err
    assert "not a folder" in err and len(err.strip().splitlines()) == 1
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        assert main(["direct", *TINY, "--out", str(locked / "run")]) == 2
        assert "writable" in capsys.readouterr().err


def test_corrupt_files_are_named_and_the_previous_checkpoint_is_kept(tmp_path: Path, capsys):
    out = tmp_path / "run"
    train(tiny_config(epochs=4, checkpoint_every=2), out=out, progress=False)
    (out / "checkpoint.pt").write_bytes(b"not a checkpoint")
    # the damaged checkpoint is named, and the run goes on from the previous one, said in a line
    assert main(["direct", "--resume", str(out), "--epochs", "6", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "checkpoint.pt is damaged (not a complete torch file" in err
    assert "continuing from the previous checkpoint checkpoint.prev.pt (epoch 2)" in err
    # with both damaged: a one-line error, nothing trained
    for name in ("checkpoint.pt", "checkpoint.prev.pt"):
        (out / name).write_bytes(b"not a checkpoint")
    assert main(["direct", "--resume", str(out), "--epochs", "8", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "damaged checkpoint" in err and "no readable previous checkpoint" in err
    assert [line.startswith("error:") for line in err.splitlines()].count(True) == 1
    (out / "config.json").write_text('{"kind": "TrainConfig", "env": {"n_agents": 8,')
    with pytest.raises(RunFileError, match="config.json"):
        load_run(out)
    assert main(["direct", "--resume", str(out)]) == 2
    assert "config.json" in capsys.readouterr().err


def test_ctrl_c_writes_a_checkpoint_and_the_run_resumes_exactly(tmp_path: Path, monkeypatch):
    cfg = tiny_config(epochs=6, checkpoint_every=100)
    ref, _ = train(cfg, progress=False)
    real, calls = direct.rollout, []

    def rollout(*args, **kw):  # Ctrl-C in the middle of epoch 3's first step
        calls.append(1)
        if len(calls) == 5:
            os.kill(os.getpid(), signal.SIGINT)
        return real(*args, **kw)

    monkeypatch.setattr(direct, "rollout", rollout)
    with pytest.raises(direct.Interrupted, match="after epoch 3"):
        train(cfg, out=tmp_path / "run", progress=False)
    monkeypatch.setattr(direct, "rollout", real)
    assert torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)["epoch"] == 3
    resumed, _ = resume(tmp_path / "run", progress=False)
    for a, b in zip(ref.parameters(), resumed.parameters(), strict=True):
        assert torch.equal(a, b)


@pytest.mark.slow
def test_eval_command_resimulates_a_saved_run(tmp_path: Path, capsys):
    out = tmp_path / "run"
    _, metrics = train(tiny_config(epochs=2, n_test=8), out=out, progress=False)
    assert (
        main(["eval", "--run", str(out), "--out", str(tmp_path / "ev"), "--hold-factor", "5"]) == 0
    )
    ev = json.loads((tmp_path / "ev" / "eval.json").read_text())
    assert (tmp_path / "ev" / "eval.png").stat().st_size > 0
    # on the run's own held-out set it reproduces the trainer's evaluation
    assert ev["n_test"] == 8 and ev["test_seed"] == 10_000
    assert ev["r_frequency_final_mean"] == pytest.approx(metrics["r_final_test_mean"], abs=1e-6)
    assert ev["r_phase_final_mean"] == pytest.approx(metrics["r_phase_final_test_mean"], abs=1e-6)
    assert ev["r_frequency_hold_mean"] == pytest.approx(metrics["r_hold_test_mean"], abs=1e-6)
    # other initial conditions on request
    assert main(["eval", "--run", str(out), "--n-test", "3", "--test-seed", "7"]) == 0
    ev = json.loads((out / "eval.json").read_text())
    assert ev["n_test"] == 3 and ev["test_seed"] == 7
    for key in ("r_phase_final_min", "r_frequency_hold_min"):
        assert 0.0 <= ev[key] <= 1.0 + 1e-6
    assert main(["eval", "--run", str(tmp_path / "missing")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_run_files_follow_the_umask_and_a_finished_run_is_not_redone(tmp_path: Path, capsys):
    old = os.umask(0o027)
    try:
        out = tmp_path / "run"
        train(tiny_config(epochs=2), out=out, progress=False)
    finally:
        os.umask(old)
    for name in ("config.json", "env.json", "metrics.json", "policy.pt", "checkpoint.pt"):
        assert (out / name).stat().st_mode & 0o777 == 0o640, name
    before = (out / "metrics.json").read_bytes()
    stamp = (out / "metrics.json").stat().st_mtime_ns
    assert main(["direct", "--resume", str(out)]) == 0  # nothing to train: said, not redone
    captured = capsys.readouterr()
    assert "the run is finished (2 epochs); nothing to do" in captured.err
    assert (out / "metrics.json").stat().st_mtime_ns == stamp
    assert (out / "metrics.json").read_bytes() == before


def test_compare_prints_a_side_by_side_table_with_the_references(tmp_path, monkeypatch, capsys):
    from kuramoto_env import tasks as registry

    tiny = registry.get_task("effort-v1").replace(
        name="tiny-compare-v1", n_agents=8, max_steps=5, n_train=4, n_val=6, n_test=5
    )
    monkeypatch.setitem(registry.TASKS, tiny.name, tiny)
    argv = ["compare", "--task", tiny.name, "--policies", "distributed_mlp", "gru"]
    argv += ["--seeds", "2", "--epochs", "2", "--out", str(tmp_path), "--no-progress"]
    assert main(argv) == 0
    table = capsys.readouterr().out
    assert "read on the validation split" in table and "| zero gain |" in table
    assert "| distributed_mlp |" in table and "| gru |" in table
    result = json.loads((tmp_path / "compare.json").read_text())
    assert len(result["rows"]["gru"]["cost"]) == 2
    assert result["reference"]["name"].startswith("constant gain u = ")
    assert main(["compare", "--task", "nope-v1"]) == 2
    assert "unknown task" in capsys.readouterr().err


def test_a_run_logs_its_scalars_through_torchrl_csv(tmp_path: Path):
    out = tmp_path / "run"
    train(tiny_config(epochs=3, keep_best=True, n_val=3, val_every=1), out=out, progress=False)
    loss = (out / "logs" / "scalars" / "train_loss.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in loss] == ["1", "2", "3"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert [float(v.split(",")[1]) for v in loss] == pytest.approx(metrics["losses"], rel=1e-6)
    val = (out / "logs" / "scalars" / "validation_cost.csv").read_text().splitlines()
    assert len(val) == 4  # epochs 0, 1, 2 and the end
    none = tmp_path / "quiet"
    train(tiny_config(epochs=1, logger="none"), out=none, progress=False)
    assert not (none / "logs").exists()


def test_a_logger_without_its_package_is_refused_before_any_work(tmp_path: Path, capsys):
    import importlib.util

    if importlib.util.find_spec("tensorboard") is not None:
        pytest.skip("tensorboard is installed here")
    out = tmp_path / "run"
    assert main(["direct", *TINY, "--logger", "tensorboard", "--out", str(out)]) == 2
    assert "--logger tensorboard needs the tensorboard package" in capsys.readouterr().err
    assert not out.exists()


def test_help_is_short_plain_and_lists_every_flag_once(capsys):
    assert main(["direct", "--help"]) == 0
    text = capsys.readouterr().out
    assert len(text.splitlines()) < 100 and "``" not in text and ":func:" not in text
    flags = [line.split()[0] for line in text.splitlines() if line.startswith("  --")]
    assert len(flags) == len(set(flags)) and "--preset" in flags and "--grid-params" in flags
    assert "--epochs" in flags and "--topology" in flags


def test_dict_fields_are_json_flags(tmp_path: Path, capsys):
    out = tmp_path / "run"
    argv = ["direct", *TINY, "--epochs", "1", "--graph-params", '{"k": 4}', "--out", str(out)]
    assert main(argv) == 0
    assert json.loads((out / "config.json").read_text())["env"]["graph_params"] == {"k": 4}
    assert main(["direct", *TINY, "--graph-params", "{oops"]) == 2
    assert "--graph-params: not valid JSON" in capsys.readouterr().err


def test_grid_flags_parse_beside_the_json_flags(tmp_path: Path, capsys):
    """--grid is not taken for an abbreviation of --grid-params; a preset's topology is named."""
    argv = ["direct", "--plant", "swing", "--grid", "case9", "--cost-on", "deviation"]
    assert main([*argv, "--epochs", "1", "--out", str(tmp_path / "x")]) == 2
    assert "topology is 'watts_strogatz' (a preset's?)" in capsys.readouterr().err
    out = tmp_path / "run"
    argv += ["--topology", "complete", "--epochs", "1", "--n-test", "4", "--out", str(out)]
    assert main([*argv, "--no-progress", "--no-fine-check"]) == 0
    assert json.loads((out / "config.json").read_text())["env"]["grid"] == "case9"


@pytest.mark.parametrize("command", ["eval", "compare", "demo"])
def test_every_command_has_a_short_plain_help_and_refuses_bad_flags(command, capsys):
    assert main([command, "--help"]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: ph-train {command}") and "``" not in text
    assert "--progress, --no-progress" in text and len(text.splitlines()) < 20
    assert main([command, "--seeds", "two"]) == 2  # not a flag of eval and demo, not an int
    assert main(["nope"]) == 2
    assert "invalid choice: 'nope'" in capsys.readouterr().err

"""Configuration: one vocabulary from the env to the trainers, presets, and errors at start."""

import dataclasses
import json
import subprocess
import sys

import pytest

from kuramoto_env import ConfigError, KuramotoConfig
from train.cli import main
from train.config import (
    PRESETS,
    RL_PRESETS,
    RLConfig,
    TrainConfig,
    config_from_json,
    config_to_json,
    get_preset,
    get_rl_preset,
    run_env_config,
)


def test_presets_are_valid_and_hold_the_papers_settings():
    for name, cfg in PRESETS.items():
        assert cfg.preset == name
        assert cfg == dataclasses.replace(cfg)  # re-validated without error
    paper = PRESETS["paper"]
    env = paper.env
    assert isinstance(env, KuramotoConfig)
    assert (env.n_agents, env.plant, paper.n_train, paper.epochs) == (64, "second_order", 1, 500)
    assert paper.n_steps == 29 and paper.horizon == pytest.approx(3.0) and paper.lr == 5e-3
    assert (env.graph_seed, env.coupling_scale, env.omega_std) == (1, 0.1, 0.2)
    assert (env.theta_dist, env.theta_scale, env.x_std) == ("normal", 0.1, 0.1)
    assert env.cost_on == "frequency" and env.beta == 5e-8
    assert paper.n_test == 256 and paper.resolved_test_seed(env) != paper.seed
    bench = PRESETS["benchmark"]
    assert (bench.n_train, bench.n_test, bench.env.x_std, bench.env.theta_dist) == (
        256,
        1024,
        0.5,
        "uniform",
    )
    assert bench.n_steps == 60 and bench.horizon == pytest.approx(3.0)


def test_rl_presets_share_the_direct_presets_problem_policy_and_evaluation():
    for name, rl in RL_PRESETS.items():
        direct = get_preset(name)
        assert rl.env == direct.env
        view = rl.direct_config()
        for f in dataclasses.fields(view):
            if f.name not in ("epochs", "batch_size", "lr", "lr_schedule", "keep_best", "n_train"):
                if f.name not in ("grad_clip", "gradient", "checkpoint_every", "log_every"):
                    assert getattr(view, f.name) == getattr(direct, f.name), (name, f.name)


def test_policy_names_are_the_same_for_every_trainer():
    for cls in (TrainConfig, RLConfig):
        with pytest.raises(ConfigError, match="policy must be one of"):
            cls(policy="mlp")
    assert RLConfig(policy="centralised_mlp").policy == TrainConfig(policy="centralised_mlp").policy


def test_configs_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        get_preset("paper").epochs = 1


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"topology": "torus"}, "topology must be one of"),
        ({"epochs": 0}, "epochs must be > 0"),
        ({"dt": -0.1}, "dt must be"),
        ({"epochs": 2.5}, "epochs must be an integer"),
        ({"lr": "fast"}, "lr must be a number"),
        ({"lr": float("nan")}, "lr must be finite"),
        ({"bias": 1}, "bias must be a bool"),
        ({"n_agents": 10, "topology": "square_lattice"}, "square"),
        ({"plant": "third_order"}, "plant must be one of"),
        ({"policy": "transformer"}, "policy must be one of"),
        ({"batch_size": 7}, "batch_size"),
        ({"test_seed": 0}, "test_seed must differ"),
        ({"amplitude": -1.0}, "amplitude must be >= 0"),
        ({"max_steps": None}, "horizon"),
        ({"resample_omega": True}, "resample_omega"),
        ({"seed": None}, "integer seed"),
        ({"noise_std": 0.1}, "noise_std"),
        ({"epoch": 3}, "unknown configuration field"),
        ({"amplitude": 1.0, "hamiltonian": "quadratic"}, "amplitude > 0 exists"),
        ({"policy": "gru", "gradient": "adjoint"}, "discrete-time"),
    ],
)
def test_bad_config_fails_with_a_clear_message(changes, words):
    with pytest.raises(ConfigError, match=words):
        get_preset("paper").replace(**changes)


def test_rl_config_checks_its_own_fields():
    with pytest.raises(ConfigError, match="must divide"):
        get_rl_preset().replace(minibatch_envs=5)
    with pytest.raises(ConfigError, match="gamma"):
        get_rl_preset().replace(gamma=1.5)


def test_config_json_round_trips_for_both_trainers():
    for cfg in (get_preset("benchmark"), get_rl_preset("paper")):
        text = json.dumps(config_to_json(cfg), allow_nan=False)
        assert config_from_json(text) == cfg


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("{not json", "not valid JSON"),
        ('{"kind": "Other"}', "'kind' must be one of"),
        ({"epoch": 3}, "unknown field"),
        ('{"kind": "TrainConfig"}', "no 'env'"),
        ({"lr": -1}, "lr must be > 0"),
        ({"env": {"n_agents": 1}}, "n_agents must be >= 2"),
    ],
)
def test_bad_config_json_is_named(text, words):
    if isinstance(text, dict):  # a valid file with one bad field
        data = config_to_json(get_preset("paper"))
        for key, value in text.items():
            if isinstance(value, dict):
                data[key] = {**data[key], **value}
            else:
                data[key] = value
        text = json.dumps(data)
    with pytest.raises(ConfigError, match=f"run/config.json: .*{words}"):
        config_from_json(text, source="run/config.json")


def test_run_env_config_fixes_the_runs_omega():
    cfg = get_preset("paper").replace(seed=3)
    env = run_env_config(cfg)
    assert env.omega_seed == 3 and env.seed == 3
    assert dataclasses.replace(env, omega_seed=None) == cfg.env


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--topology", "torus"], "--topology"),
        (["--epochs", "0"], "epochs must be > 0"),
        (["--dt", "-1"], "dt must be"),
        (["--n-agents", "10", "--topology", "square_lattice"], "square"),
        (["--device", "cuda:7"], "device"),
        (["--preset", "nope"], "unknown --preset"),
    ],
)
def test_cli_bad_config_fails_before_writing(tmp_path, capsys, argv, words):
    out = tmp_path / "run"
    assert main(["direct", *argv, "--out", str(out), "--no-progress"]) == 2
    assert words in capsys.readouterr().err
    assert not out.exists(), "a bad configuration must fail before writing anything"


def test_cli_help_lists_the_choices(capsys):
    assert main(["direct", "--help"]) == 0
    text = capsys.readouterr().out
    for words in ("complete,erdos_renyi,square_lattice,watts_strogatz", "--resume DIR", "--out"):
        assert words in text
    assert "ph,centralised_mlp,distributed_mlp,gru" in text


@pytest.mark.slow
def test_importing_the_direct_trainer_and_the_cli_does_not_import_torchrl():
    code = (
        "import sys, train, train.cli, train.direct, train.evaluation; "
        "assert 'torchrl' not in sys.modules, 'torchrl imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)

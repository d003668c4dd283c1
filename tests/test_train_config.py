"""Configuration: presets, overrides and start-up errors with clear messages."""

import dataclasses
import json

import pytest

from train.cli import main
from train.config import PRESETS, TrainConfig, apply_overrides, get_preset, validate


def test_presets_are_valid_and_match_the_issue():
    for name, cfg in PRESETS.items():
        assert cfg.preset == name
        validate(cfg)
    paper = PRESETS["paper"]
    assert (paper.n_agents, paper.plant, paper.n_train, paper.epochs) == (
        64,
        "second_order",
        1,
        500,
    )
    assert paper.n_steps == 29 and paper.horizon == 3.0 and paper.lr == 5e-3
    assert (paper.graph_seed, paper.coupling_ratio, paper.omega_std) == (1, 0.1, 0.2)
    assert paper.n_test == 256 and paper.resolved_test_seed != paper.seed
    assert PRESETS["paper_multi"].n_train == 32
    bench = PRESETS["benchmark"]
    assert (bench.n_train, bench.n_test, bench.x0_std, bench.theta0_dist) == (
        256,
        1024,
        0.5,
        "uniform",
    )
    assert 0 < bench.batch_size < bench.n_train and bench.hold_factor == 5


def test_get_preset_returns_a_copy():
    cfg = get_preset("paper")
    cfg.epochs = 1
    assert PRESETS["paper"].epochs == 500


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("topology", "torus", "unknown topology"),
        ("epochs", 0, "epochs must be positive"),
        ("epochs", -3, "epochs must be positive"),
        ("dt", 0.0, "dt must be"),
        ("dt", -0.1, "dt must be"),
        ("dt", 0.07, "horizon / dt"),
        ("epochs", 2.5, "must be of type int"),
        ("lr", "fast", "must be of type float"),
        ("bias", 1, "must be of type bool"),
        ("n_agents", 10, "square"),  # with topology square_lattice below
        ("plant", "third_order", "unknown plant"),
        ("policy", "transformer", "unknown policy"),
        ("batch_size", 7, "batch_size"),
        ("test_seed", 0, "test_seed"),
        ("amplitude", -1.0, "amplitude must be"),
        ("amplitude", float("nan"), "amplitude must be"),
    ],
)
def test_bad_config_fails_with_a_clear_message(field, value, words):
    cfg = dataclasses.replace(PRESETS["paper"], **{field: value})
    if field == "n_agents":
        cfg.topology = "square_lattice"
    with pytest.raises(ValueError, match=words):
        validate(cfg)


def test_amplitude_needs_the_logcosh_hamiltonian():
    with pytest.raises(ValueError, match="amplitude > 0 exists for hamiltonian='logcosh'"):
        validate(TrainConfig(amplitude=1.0, hamiltonian="quadratic"))
    validate(TrainConfig(amplitude=1.0))


def test_adjoint_rejects_the_discrete_time_gru():
    with pytest.raises(ValueError, match="discrete-time"):
        validate(TrainConfig(policy="gru", gradient="adjoint"))


def test_unknown_override_is_rejected():
    with pytest.raises(ValueError, match="unknown config fields"):
        apply_overrides(TrainConfig(), {"epoch": 3})


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--topology", "torus"], "unknown topology"),
        (["--epochs", "0"], "epochs must be positive"),
        (["--dt", "-1"], "dt must be"),
        (["--n-agents", "10", "--topology", "square_lattice"], "square"),
    ],
)
def test_cli_bad_config_fails_at_start(tmp_path, capsys, argv, words):
    out = tmp_path / "run"
    assert main(["direct", *argv, "--out", str(out), "--no-progress"]) == 2
    assert words in capsys.readouterr().err
    assert not out.exists(), "a bad configuration must fail before writing anything"


def test_cli_wrong_flag_type_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as err:
        main(["direct", "--epochs", "many"])
    assert err.value.code == 2
    assert "--epochs" in capsys.readouterr().err


def test_config_json_round_trips(tmp_path):
    from train.config import config_from_dict

    cfg = get_preset("benchmark")
    text = json.dumps(cfg.to_dict())
    assert config_from_dict(json.loads(text)) == cfg

"""Command line of the trainers: ``python -m train COMMAND ...`` (also the ``ph-train`` script).

``direct [--preset NAME] [--task NAME] [--out DIR] [FLAGS]``
    Train one policy by direct differentiable training. ``--preset`` (``paper``, ``paper_multi``,
    ``benchmark``, ``demo``, ``grid``) picks the starting :class:`~train.config.TrainConfig`,
    ``--task`` moves it to a registered task's problem and splits (``kuramoto_env.tasks``, e.g.
    ``--preset grid --task grid39-load-v1``); every field is a flag that overrides it
    (``--topology``, ``--n-agents``, ``--policy``, ``--epochs``, ``--seed``, ``--device``, ...;
    ``--help`` lists them with their choices). The run folder defaults to
    ``runs/<preset>-<policy>-<topology>-seed<seed>``.
``direct --resume DIR [--epochs N]``
    Continue the run in ``DIR`` from its own ``config.json``: no other flag is needed; ``--epochs``
    (constant learning rate only), ``--threads``, ``--log-every``, ``--checkpoint-every`` and
    ``--segments`` may change.
``rl [--preset NAME] [--out DIR] [FLAGS]`` / ``rl --resume DIR [--frames N]``
    The same for multi-agent PPO through TorchRL (:class:`~train.config.RLConfig`: ``--algo
    mappo|ippo``, ``--frames``, ...).
``eval --run DIR``, ``compare ...``, ``demo``: each command's flags are a dataclass
    (:class:`EvalCommand`, :class:`CompareCommand`, :class:`DemoCommand`) read by tyro, as the
    trainers' configurations are.
``eval --run DIR``
    Re-simulate a saved run (direct or RL) on chosen initial conditions (``--n-test``,
    ``--test-seed``, ``--hold-factor``); writes ``eval.json`` and ``eval.png`` (``--out``).
``torchrun --nproc-per-node P -m train direct ...``
    Data-parallel direct training over ``P`` processes (:mod:`train.distributed`; several machines:
    ``--nnodes``, ``--rdzv-endpoint``); the same updates as one process, rank 0 writes the folder.
``compare --task NAME [--policies ph distributed_mlp ...] [--seeds K] [--epochs E]``
    A quick side-by-side table of policies on a registered task (:mod:`train.compare`): each
    trained for ``K`` seeds with a small budget, read on the task's validation split beside no
    control and the best constant gain (droop on a grid).
``demo``
    A small run (N = 16, Watts-Strogatz; about half a minute on 2 cores) and its figure.

The experiments built on the trainers (the benchmark, its stress scenarios, the paper figures,
the grid studies) are not part of the library: they live in the repository's ``experiments/``
folder and run from its make targets (``make results``, ...).

Errors exit with status 2 before anything is written: a bad flag or value is reported by the parser
(tyro) with the flag's name; a missing device, an unwritable folder or a corrupt file is one line on
stderr that names it. Ctrl-C writes a checkpoint at the end of the current epoch (RL: batch) and
exits with status 130; ``--resume DIR`` continues from it.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import re
import sys
import textwrap
import typing
from pathlib import Path
from types import ModuleType

from .config import PRESETS, RL_PRESETS, ConfigError, RLConfig, TrainConfig

__all__ = ["main", "default_out"]

RUNS = Path("runs")

_RUN_HELP = """Run options (besides the configuration flags below):
  --preset NAME   starting configuration: {presets} (default {default})
  --task NAME     move the preset to a registered task's problem and splits ({tasks})
  --out DIR       run folder (default runs/<preset>-<policy>-<topology>-seed<seed>)
  --resume DIR    continue the run in DIR; only {resumable} may be given
  --no-progress   hide the progress bar"""


def default_out(cfg, kind: str = "direct") -> Path:
    """``runs/<preset>-<policy>-<topology>-seed<seed>`` (``rl-<algo>-...`` for RL runs)."""
    parts = [cfg.preset, cfg.policy, cfg.env.topology, f"seed{cfg.seed}"]
    if kind == "rl":
        parts = ["rl", cfg.algo, *parts]
    return RUNS / "-".join(str(p) for p in parts)


def _parse_config(kind: str, argv: list[str], prog: str):
    """``(cfg, out, resume, progress)`` from the flags of ``direct`` or ``rl`` (tyro)."""
    import tyro

    from . import direct

    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--preset", default=None)
    pre.add_argument("--task", default=None)
    pre.add_argument("--out", type=Path, default=None)
    pre.add_argument("--resume", type=Path, default=None)
    pre.add_argument("--no-progress", action="store_true")
    pre.add_argument("-h", "--help", action="store_true")
    for name in _DICT_FIELDS:
        pre.add_argument(f"--{name.replace('_', '-')}", default=None, dest=name)
    known, rest = pre.parse_known_args(argv)
    presets = PRESETS if kind == "direct" else RL_PRESETS
    default = "paper" if kind == "direct" else "benchmark"
    cls: type[TrainConfig] | type[RLConfig]
    trainer: ModuleType
    if kind == "direct":
        cls, trainer = TrainConfig, direct
    else:
        from . import rl

        cls, trainer = RLConfig, rl
    resumable = trainer.RESUMABLE_FIELDS
    if known.resume is not None:
        if known.preset is not None or known.out is not None or known.task is not None:
            raise ValueError(
                "--resume DIR continues the run in DIR: give no --preset, --task or --out"
            )
        base: TrainConfig | RLConfig = trainer.load_config(known.resume)
    else:
        name = known.preset or default
        if name not in presets:
            raise ValueError(f"unknown --preset {name!r}; choose one of {tuple(presets)}")
        base = presets[name]
        if known.task is not None:
            base = on_task(base, known.task)
    from kuramoto_env.tasks import TASKS

    description = _RUN_HELP.format(
        presets=", ".join(presets),
        default=default,
        resumable=", ".join(resumable),
        tasks=", ".join(TASKS),
    )
    if known.help:
        print(_help(cls, base, prog, description))
        raise SystemExit(0)
    cfg = tyro.cli(
        cls,
        default=base,
        args=rest,
        prog=prog,
        description=f"{(cls.__doc__ or '').splitlines()[0]}\n\n{description}",
        config=(tyro.conf.OmitArgPrefixes,),
    )
    dicts = {name: _json_dict(name, getattr(known, name)) for name in _DICT_FIELDS}
    dicts = {k: v for k, v in dicts.items() if v is not None}
    if dicts:
        cfg = cfg.replace(**dicts)
    if known.resume is not None:  # the trainer refuses changes outside ``resumable``
        return cfg, known.resume, True, not known.no_progress
    out = known.out if known.out is not None else default_out(cfg, kind)
    return cfg, out, False, not known.no_progress


_DICT_FIELDS = ("graph_params", "comm_graph_params", "grid_params")
"""The env's dict fields, given on the command line as JSON (``--grid-params '{"inertia_h": 4}'``)."""
_RUN_OPTIONS = ("preset", "task")
"""Fields set by the run options above the configuration flags (listed once, there)."""


def _json_dict(name: str, text: str | None) -> dict | None:
    if text is None:
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"--{name.replace('_', '-')}: not valid JSON ({err.msg})") from None
    if not isinstance(value, dict):
        raise ValueError(f"--{name.replace('_', '-')}: must be a JSON object, got {text!r}")
    return value


def _plain(text: str) -> str:
    """A docstring's first sentence without reST markup, on one line."""
    text = " ".join(text.split())
    text = re.sub(r":(?:func|class|mod|meth|data|attr):`~?([^`]+)`", r"\1", text)
    text = text.replace("``", "")
    first = re.split(r"(?<=[a-z0-9)])\.\s(?=[A-Z])", text, maxsplit=1)[0].rstrip(".")
    return first if len(first) <= 150 else first[:147].rstrip() + "..."


def _field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of the dataclass ``cls`` and its bases (source order)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for node, after in zip(body, body[1:], strict=False):
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant):
                    docs[node.target.id] = str(after.value.value)
    return docs


def _help(cls: type, base, prog: str, description: str) -> str:
    """A short help: the run options, then one line per flag (each once, no markup)."""
    from kuramoto_env import KuramotoConfig

    lines = [f"usage: {prog} [RUN OPTIONS] [--FIELD VALUE ...]", "", _plain(cls.__doc__ or "")]
    lines += ["", description.replace("``", ""), "", "Configuration flags (default: the preset's):"]
    docs = {**_field_docs(KuramotoConfig), **_field_docs(cls)}
    values = {
        **base.env.as_dict(),
        **{f.name: getattr(base, f.name) for f in dataclasses.fields(base)},
    }
    hints = {**typing.get_type_hints(KuramotoConfig), **typing.get_type_hints(cls)}
    for name, doc in docs.items():
        if name in ("env", *_RUN_OPTIONS) or name not in values:
            continue
        value = values[name]
        shown = "{...}" if isinstance(value, dict) else value
        flag = f"--{name.replace('_', '-')}"
        if name in _DICT_FIELDS:
            flag += " JSON"
        choices = _choices(hints.get(name))
        if choices:
            flag += " {" + ",".join(choices) + "}"
        lines.append(_flag_line(flag, doc, shown))
    return "\n".join(lines)


def _flag_line(flag: str, doc: str, default) -> str:
    """One line of a help: the flag, its documentation's first sentence, its default."""
    return f"  {flag:<26} {_plain(doc)} [{default}]"


def _choices(kind) -> tuple[str, ...]:
    """The values of a ``Literal`` annotation (of its ``Literal`` part in a union), else ``()``."""
    if typing.get_origin(kind) is typing.Literal:
        return tuple(str(v) for v in typing.get_args(kind))
    for part in typing.get_args(kind) if typing.get_origin(kind) is not None else ():
        if typing.get_origin(part) is typing.Literal:
            return tuple(str(v) for v in typing.get_args(part))
    return ()


def on_task(cfg, task: str):
    """``cfg`` (a direct or RL configuration) moved to the registered ``task``'s problem and splits."""
    from kuramoto_env.tasks import get_task

    from .config import TrainConfig, from_task

    if isinstance(cfg, TrainConfig):
        return from_task(task, base=cfg)
    t = get_task(task)
    return dataclasses.replace(
        cfg,
        env=t.env.replace(seed=cfg.env.seed),
        task=t.name,
        n_test=t.n_test,
        test_seed=t.test_seed,
    )


@dataclasses.dataclass(frozen=True)
class EvalCommand:
    """Re-simulate a saved run (direct or RL): eval.json and eval.png."""

    run: Path
    """the run folder"""
    out: Path | None = None
    """output folder (default: the run's)"""
    n_test: int | None = None
    """held-out initial conditions (default: the run's)"""
    test_seed: int | None = None
    """their seed (default: the run's)"""
    hold_factor: int | None = None
    """simulate up to this many horizons T"""
    progress: bool = True
    """say what is evaluated (--no-progress: quiet)"""


@dataclasses.dataclass(frozen=True)
class CompareCommand:
    """A quick side-by-side of policies on a registered task (minutes)."""

    task: str
    """a registered task, e.g. effort-v1"""
    policies: tuple[str, ...] = ("ph", "distributed_mlp")
    """the policies to train"""
    seeds: int = 2
    """training seeds per policy"""
    epochs: int = 30
    """epochs per run"""
    preset: str | None = None
    """the recipe (default: grid on a grid task, else study)"""
    out: Path | None = None
    """also write compare.json there"""
    progress: bool = True
    """show the progress bars"""


@dataclasses.dataclass(frozen=True)
class DemoCommand:
    """A small training run and its figure (about 30 s)."""

    out: Path = RUNS / "demo"
    """the run folder (resumed if it holds an interrupted demo)"""
    progress: bool = True
    """show the progress bar"""


_COMMANDS: dict[str, type] = {"eval": EvalCommand, "compare": CompareCommand, "demo": DemoCommand}


def _pipeline_parser() -> argparse.ArgumentParser:
    """The top-level usage: one line per command (each command parses its own flags)."""
    parser = argparse.ArgumentParser(
        prog="ph-train",
        description="Train, evaluate and compare policies; COMMAND --help lists a command's flags.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, what in (
        ("direct", "direct differentiable training of one policy (see direct --help)"),
        ("rl", "multi-agent PPO (MAPPO / IPPO) through TorchRL (see rl --help)"),
        *((name, _plain(cls.__doc__ or "")) for name, cls in _COMMANDS.items()),
    ):
        sub.add_parser(name, help=what, add_help=False)
    return parser


def _command_help(cls: type, prog: str) -> str:
    """A command's short help: one line per flag with its default (no markup)."""
    lines = [f"usage: {prog} [--FLAG VALUE ...]", "", _plain(cls.__doc__ or ""), "", "Flags:"]
    docs = _field_docs(cls)
    for field in dataclasses.fields(cls):
        default = field.default
        if default is dataclasses.MISSING:
            shown = "required"
        elif isinstance(default, tuple):
            shown = " ".join(map(str, default))
        else:
            shown = str(default)
        flag = f"--{field.name.replace('_', '-')}"
        if field.type in (bool, "bool"):
            flag = f"--{field.name}, --no-{field.name}"
        lines.append(_flag_line(flag, docs.get(field.name, ""), shown))
    return "\n".join(lines)


def _parse_command(name: str, argv: list[str]):
    """The flags of ``eval``, ``compare`` or ``demo`` as their dataclass (tyro)."""
    import tyro

    cls, prog = _COMMANDS[name], f"ph-train {name}"
    if "-h" in argv or "--help" in argv:
        print(_command_help(cls, prog))
        raise SystemExit(0)
    return tyro.cli(cls, args=argv, prog=prog, description=_plain(cls.__doc__ or ""))


def _print_summary(metrics: dict, out: Path) -> None:
    """The run's result in one line beside its references; every number is in metrics.json."""
    from .direct import summary_line

    print(summary_line(metrics))
    print(f"every metric: {out / 'metrics.json'}")


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m train`` and of the ``ph-train`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] in ("direct", "rl"):
            kind, rest = argv[0], argv[1:]
            try:
                cfg, out, resume, progress = _parse_config(kind, rest, f"ph-train {kind}")
            except SystemExit as done:  # --help, or a bad flag (tyro printed why)
                return 0 if done.code is None else int(done.code)
            from .distributed import env_rank
            from .logs import check_logger
            from .runio import check_device, check_out

            # under torchrun only rank 0 writes the folder: the others must not find its files
            main_rank = kind != "direct" or env_rank() == 0
            check_device(cfg.env.device)  # every check before anything is printed or written
            check_logger(cfg.logger)
            if main_rank:
                check_out(out, resume)
                print(f"run folder: {out}", file=sys.stderr)
            if kind == "direct":
                from .direct import train

                _, metrics = train(cfg, out=out, resume=resume, progress=progress)
            else:
                from .rl import train_rl

                _, metrics = train_rl(cfg, out=out, resume=resume, progress=progress)
            if main_rank:
                _print_summary(metrics, out)
            return 0
        if not argv or argv[0] not in _COMMANDS:
            try:  # the usage (--help), or the error of a missing or unknown command
                _pipeline_parser().parse_args(argv)
            except SystemExit as done:
                return 0 if done.code is None else int(done.code)
            return 2
        try:
            args = _parse_command(argv[0], argv[1:])
        except SystemExit as done:  # --help, or a bad flag (tyro printed why)
            return 0 if done.code is None else int(done.code)
        if isinstance(args, EvalCommand):
            from .direct import summary_line
            from .evaluation import evaluate_run, run_status
            from .runio import read_json

            if args.progress:
                print(f"evaluating {run_status(args.run)}", file=sys.stderr)
            paths = evaluate_run(
                args.run,
                out=args.out,
                n_test=args.n_test,
                test_seed=args.test_seed,
                hold_factor=args.hold_factor,
            )
            print(summary_line(read_json(paths[0])))
            for path in paths:
                print(f"wrote {path}")
        elif isinstance(args, CompareCommand):
            from .compare import compare, compare_table

            result = compare(
                args.task,
                list(args.policies),
                seeds=args.seeds,
                epochs=args.epochs,
                preset=args.preset,
                out=args.out,
                progress=args.progress,
            )
            print(compare_table(result))
        elif isinstance(args, DemoCommand):
            from .figures import demo

            print(f"wrote {demo(args.out, progress=args.progress)}")
    except KeyboardInterrupt as err:
        message = str(err) or "interrupted"
        print(f"{message}; continue with --resume", file=sys.stderr)
        return 130
    except (ValueError, ConfigError, FloatingPointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0

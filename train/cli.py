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
        lines.append(f"  {flag:<26} {_plain(doc)} [{shown}]")
    return "\n".join(lines)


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


def _pipeline_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ph-train", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, what in (
        ("direct", "direct differentiable training of one policy (see direct --help)"),
        ("rl", "multi-agent PPO (MAPPO / IPPO) through TorchRL (see rl --help)"),
    ):
        sub.add_parser(name, help=what, add_help=False)
    ev = sub.add_parser("eval", help="re-simulate a saved run: eval.json and eval.png")
    ev.add_argument("--run", type=Path, required=True, help="the run folder")
    ev.add_argument("--out", type=Path, default=None, help="output folder (default: the run's)")
    ev.add_argument("--n-test", type=int, default=None, help="initial conditions (default: run's)")
    ev.add_argument("--test-seed", type=int, default=None, help="their seed (default: run's)")
    ev.add_argument("--hold-factor", type=int, default=None, help="simulate up to this many T")
    cmp = sub.add_parser(
        "compare", help="a quick side-by-side of policies on a registered task (minutes)"
    )
    cmp.add_argument("--task", required=True, help="a registered task, e.g. effort-v1")
    cmp.add_argument("--policies", nargs="+", default=["ph", "distributed_mlp"])
    cmp.add_argument("--seeds", type=int, default=2, help="training seeds per policy")
    cmp.add_argument("--epochs", type=int, default=30, help="epochs per run")
    cmp.add_argument("--preset", default=None, help="the recipe (default: grid or study)")
    cmp.add_argument("--out", type=Path, default=None, help="also write compare.json there")
    cmp.add_argument("--no-progress", action="store_true")
    demo = sub.add_parser("demo", help="a small training run and its figure (about 30 s)")
    demo.add_argument("--out", type=Path, default=RUNS / "demo")
    demo.add_argument("--no-progress", action="store_true")
    return parser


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
        args = _pipeline_parser().parse_args(argv)
        if args.command == "eval":
            from .direct import summary_line
            from .evaluation import evaluate_run, run_status
            from .runio import read_json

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
        elif args.command == "compare":
            from .compare import compare, compare_table

            result = compare(
                args.task,
                args.policies,
                seeds=args.seeds,
                epochs=args.epochs,
                preset=args.preset,
                out=args.out,
                progress=not args.no_progress,
            )
            print(compare_table(result))
        elif args.command == "demo":
            from .figures import demo

            print(f"wrote {demo(args.out, progress=not args.no_progress)}")
    except KeyboardInterrupt as err:
        message = str(err) or "interrupted"
        print(f"{message}; continue with --resume", file=sys.stderr)
        return 130
    except (ValueError, ConfigError, FloatingPointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0

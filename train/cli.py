"""Command line of the trainers: ``python -m train COMMAND ...`` (also the ``ph-train`` script).

``direct [--preset NAME] [--out DIR] [FLAGS]``
    Train one policy by direct differentiable training. ``--preset`` (``paper``, ``paper_multi``,
    ``benchmark``, ``demo``) picks the starting :class:`~train.config.TrainConfig`; every field is a
    flag that overrides it (``--topology``, ``--n-agents``, ``--policy``, ``--epochs``, ``--seed``,
    ``--device``, ...; ``--help`` lists them with their choices). The run folder defaults to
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
``demo``
    A small run (N = 16, Watts-Strogatz; about half a minute on 2 cores) and its figure.
``results [--runs runs/study] [--tasks NAME ...] [--workers K] [--no-train]``
    The benchmark (:mod:`train.study`): trains every missing run of its plan, chooses the
    references on validation, evaluates on test once and rewrites docs/results.md and its figures.
``figures``, ``rl-results``
    The paper-reproduction figures and the RL page (:mod:`train.paper`).

Errors exit with status 2 before anything is written: a bad flag or value is reported by the parser
(tyro) with the flag's name; a missing device, an unwritable folder or a corrupt file is one line on
stderr that names it. Ctrl-C writes a checkpoint at the end of the current epoch (RL: batch) and
exits with status 130; ``--resume DIR`` continues from it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .config import PRESETS, RL_PRESETS, ConfigError

__all__ = ["main", "default_out"]

RUNS = Path("runs")

_RUN_HELP = """Run options (besides the configuration flags below):
  --preset NAME   starting configuration: {presets} (default {default})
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

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", default=None)
    pre.add_argument("--out", type=Path, default=None)
    pre.add_argument("--resume", type=Path, default=None)
    pre.add_argument("--no-progress", action="store_true")
    known, rest = pre.parse_known_args(argv)
    presets = PRESETS if kind == "direct" else RL_PRESETS
    default = "paper" if kind == "direct" else "benchmark"
    if kind == "direct":
        from .config import TrainConfig as cls

        trainer = direct
    else:
        from . import rl as trainer
        from .config import RLConfig as cls
    resumable = trainer.RESUMABLE_FIELDS
    if known.resume is not None:
        if known.preset is not None or known.out is not None:
            raise ValueError("--resume DIR continues the run in DIR: give no --preset or --out")
        base = trainer.load_config(known.resume)
    else:
        name = known.preset or default
        if name not in presets:
            raise ValueError(f"unknown --preset {name!r}; choose one of {tuple(presets)}")
        base = presets[name]
    description = _RUN_HELP.format(
        presets=", ".join(presets), default=default, resumable=", ".join(resumable)
    )
    cfg = tyro.cli(
        cls,
        default=base,
        args=rest,
        prog=prog,
        description=f"{(cls.__doc__ or '').splitlines()[0]}\n\n{description}",
        config=(tyro.conf.OmitArgPrefixes,),
    )
    if known.resume is not None:  # the trainer refuses changes outside ``resumable``
        return cfg, known.resume, True, not known.no_progress
    out = known.out if known.out is not None else default_out(cfg, kind)
    return cfg, out, False, not known.no_progress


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
    demo = sub.add_parser("demo", help="a small training run and its figure (about 30 s)")
    demo.add_argument("--out", type=Path, default=RUNS / "demo")
    demo.add_argument("--no-progress", action="store_true")
    figs = sub.add_parser("figures", help="the figures of docs/ (train.paper.figures)")
    figs.add_argument("--runs", type=Path, default=RUNS / "results")
    figs.add_argument("--out", type=Path, default=Path("docs/figures"))
    figs.add_argument("--no-progress", action="store_true")
    res = sub.add_parser(
        "results", help="the benchmark (train.study): train, choose on validation, test, write"
    )
    res.add_argument("--runs", type=Path, default=RUNS / "study")
    res.add_argument("--out", type=Path, default=Path("docs/results.md"))
    res.add_argument("--figures", type=Path, default=Path("docs/figures"))
    res.add_argument("--tasks", nargs="*", default=None, help="tasks (default all)")
    res.add_argument("--workers", type=int, default=1, help="training processes (default 1)")
    res.add_argument("--max-runs", type=int, default=None, help="train at most this many runs")
    res.add_argument("--no-train", action="store_true", help="only read existing runs")
    res.add_argument("--no-progress", action="store_true")
    rob = sub.add_parser(
        "robustness", help="stress scenarios of a benchmark task's trained controllers"
    )
    rob.add_argument("--task", default="paper-v1", help="benchmark task (default paper-v1)")
    rob.add_argument("--topologies", nargs="*", default=None, help="graphs (default all)")
    rob.add_argument("--runs", type=Path, default=RUNS / "study")
    rob.add_argument("--out", type=Path, default=Path("docs/robustness.md"))
    rob.add_argument("--figures", type=Path, default=Path("docs/figures"))
    rob.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    rob.add_argument("--conditions", type=int, default=64, help="test conditions per scenario")
    rob.add_argument("--gain-iterations", type=int, default=20, help="Adam steps per gain")
    rob.add_argument("--gain-restarts", type=int, default=3, help="restarts per gain")
    rob.add_argument(
        "--perturbed-io-steps",
        nargs="*",
        default=None,
        choices=("euler", "discrete_gradient"),
        help="pH steps whose y -> u gain is measured for perturbed weights (default both)",
    )
    rlres = sub.add_parser("rl-results", help="train the RL plan, write docs/rl.md's table")
    rlres.add_argument("--runs", type=Path, default=RUNS / "rl")
    rlres.add_argument("--direct-runs", type=Path, default=RUNS / "results")
    rlres.add_argument("--out", type=Path, default=Path("docs/rl.md"))
    rlres.add_argument("--figures", type=Path, default=Path("docs/figures"))
    rlres.add_argument("--topologies", nargs="*", default=None, help="graphs to train")
    rlres.add_argument("--frames", type=int, default=None, help="frame budget of each run")
    rlres.add_argument("--no-train", action="store_true", help="only read existing runs")
    rlres.add_argument("--no-progress", action="store_true")
    return parser


def _print_metrics(metrics: dict) -> None:
    from .runio import strict_json

    skip = ("losses", "curve", "history")
    shown = {k: v for k, v in metrics.items() if k not in skip}
    print(json.dumps(strict_json(shown), indent=2, sort_keys=True))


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
            from .runio import check_device, check_out

            # under torchrun only rank 0 writes the folder: the others must not find its files
            main_rank = kind != "direct" or env_rank() == 0
            check_device(cfg.env.device)  # every check before anything is printed or written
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
                _print_metrics(metrics)
            return 0
        args = _pipeline_parser().parse_args(argv)
        if args.command == "eval":
            from .evaluation import evaluate_run

            for path in evaluate_run(
                args.run,
                out=args.out,
                n_test=args.n_test,
                test_seed=args.test_seed,
                hold_factor=args.hold_factor,
            ):
                print(f"wrote {path}")
        elif args.command == "demo":
            from .paper.figures import demo

            print(f"wrote {demo(args.out, progress=not args.no_progress)}")
        elif args.command == "figures":
            from .paper.figures import make_figures

            for path in make_figures(args.runs, args.out, progress=not args.no_progress):
                print(f"wrote {path}")
        elif args.command == "results":
            from .study.plan import write_study

            for path in write_study(
                args.runs,
                args.out,
                args.figures,
                tasks=args.tasks,
                train_missing=not args.no_train,
                progress=not args.no_progress,
                max_runs=args.max_runs,
                workers=args.workers,
            ):
                print(f"wrote {path}")
        elif args.command == "robustness":
            from .study.robustness import IO_STEPS, Budget, write_robustness

            if args.conditions < 1 or args.gain_iterations < 0 or args.gain_restarts < 1:
                raise ValueError(
                    "--conditions and --gain-restarts must be >= 1, --gain-iterations >= 0"
                )
            budget = Budget(
                n_conditions=args.conditions,
                gain_restarts=args.gain_restarts,
                gain_iterations=args.gain_iterations,
                perturbed_io_steps=tuple(args.perturbed_io_steps or IO_STEPS),
            )
            for path in write_robustness(
                args.runs,
                args.out,
                args.figures,
                task_name=args.task,
                topologies=args.topologies,
                budget=budget,
                workers=args.workers,
            ):
                print(f"wrote {path}")
        elif args.command == "rl-results":
            from .paper.rl_results import RL_FRAMES, write_rl_results

            paths = write_rl_results(
                args.runs,
                args.direct_runs,
                args.out,
                args.figures,
                train_missing=not args.no_train,
                topologies=args.topologies,
                frames=args.frames or RL_FRAMES,
                progress=not args.no_progress,
            )
            for path in paths:
                print(f"wrote {path}")
    except KeyboardInterrupt as err:
        message = str(err) or "interrupted"
        print(f"{message}; continue with --resume", file=sys.stderr)
        return 130
    except (ValueError, ConfigError, FloatingPointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0

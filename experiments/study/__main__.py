"""``python -m experiments.study results|robustness``: the benchmark and its stress scenarios."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments.common import ENGINES, run_command


def _engine_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default="processes",
        help="dispatch the runs to local processes (default) or Ray tasks",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="with --engine ray: the cluster's address (default: a local Ray of --workers CPUs)",
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m experiments.study", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    res = sub.add_parser("results", help="train, choose on validation, test once, write the pages")
    res.add_argument(
        "--runs", type=Path, default=Path("results/study"), help="the runs' folder (committed)"
    )
    res.add_argument("--out", type=Path, default=Path("docs/results.md"))
    res.add_argument("--figures", type=Path, default=Path("docs/figures"))
    res.add_argument("--tasks", nargs="*", default=None, help="tasks (default all)")
    res.add_argument("--workers", type=int, default=1, help="training processes (default 1)")
    _engine_flags(res)
    res.add_argument("--max-runs", type=int, default=None, help="train at most this many runs")
    res.add_argument("--no-train", action="store_true", help="only read existing runs")
    res.add_argument("--no-progress", action="store_true")
    res.add_argument(
        "--commit",
        action="store_true",
        help="git-commit each run's small outputs (metrics, test reading, policy) as it finishes",
    )
    rob = sub.add_parser("robustness", help="stress scenarios of a task's trained controllers")
    rob.add_argument("--task", default="paper-v1", help="study task (default paper-v1)")
    rob.add_argument("--topologies", nargs="*", default=None, help="graphs (default all)")
    rob.add_argument("--runs", type=Path, default=Path("results/study"))
    rob.add_argument("--out", type=Path, default=Path("docs/robustness.md"))
    rob.add_argument("--figures", type=Path, default=Path("docs/figures"))
    rob.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    _engine_flags(rob)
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
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; errors are one line on stderr and exit status 2."""
    args = _parser().parse_args(argv)

    def job():
        if args.command == "results":
            from .plan import write_study

            paths = write_study(
                args.runs,
                args.out,
                args.figures,
                tasks=args.tasks,
                train_missing=not args.no_train,
                progress=not args.no_progress,
                max_runs=args.max_runs,
                workers=args.workers,
                engine=args.engine,
                address=args.address,
                commit=args.commit,
            )
        else:
            from .robustness import IO_STEPS, Budget, write_robustness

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
            paths = write_robustness(
                args.runs,
                args.out,
                args.figures,
                task_name=args.task,
                topologies=args.topologies,
                budget=budget,
                workers=args.workers,
                engine=args.engine,
                address=args.address,
            )
        return paths

    return run_command(job)


if __name__ == "__main__":
    sys.exit(main())

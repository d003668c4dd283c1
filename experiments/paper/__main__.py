"""``python -m experiments.paper figures|rl-results``: the paper-reproduction figures, the RL page."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments.common import run_command


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m experiments.paper", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    figs = sub.add_parser("figures", help="the paper-reproduction figures of docs/figures")
    figs.add_argument("--runs", type=Path, default=Path("runs/results"))
    figs.add_argument("--out", type=Path, default=Path("docs/figures"))
    figs.add_argument("--no-progress", action="store_true")
    rl = sub.add_parser("rl-results", help="train the RL plan, write docs/rl.md's table")
    rl.add_argument("--runs", type=Path, default=Path("runs/rl"))
    rl.add_argument("--direct-runs", type=Path, default=Path("runs/results"))
    rl.add_argument("--out", type=Path, default=Path("docs/rl.md"))
    rl.add_argument("--figures", type=Path, default=Path("docs/figures"))
    rl.add_argument("--topologies", nargs="*", default=None, help="graphs to train")
    rl.add_argument("--frames", type=int, default=None, help="frame budget of each run")
    rl.add_argument("--no-train", action="store_true", help="only read existing runs")
    rl.add_argument("--no-progress", action="store_true")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; errors are one line on stderr and exit status 2."""
    args = _parser().parse_args(argv)

    def job():
        if args.command == "figures":
            from .figures import make_figures

            paths = make_figures(args.runs, args.out, progress=not args.no_progress)
        else:
            from .rl_results import RL_FRAMES, write_rl_results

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
        return paths

    return run_command(job)


if __name__ == "__main__":
    sys.exit(main())

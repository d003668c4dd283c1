"""Command line of the trainers: ``python -m train {direct,demo,figures,results} ...`` / ``ph-train``.

``direct``
    Train one policy. ``--preset`` picks the starting :class:`~train.config.TrainConfig`; every field
    is a flag (``--topology``, ``--n-agents``, ``--plant``, ``--epochs``, ``--seed``, ``--device``,
    ``--lr``, ...) that overrides it. ``--out DIR`` receives ``config.json``, ``checkpoint.pt`` and
    ``metrics.json``; ``--resume`` continues the run in ``DIR``.
``rl``
    Train one policy by multi-agent PPO through TorchRL (``--algo mappo|ippo``, ``--policy
    ph|mlp|distributed_mlp|gru``, ``--topology``, ``--frames``, ``--seed``, ``--device``, every
    :class:`~train.rl.RLConfig` field as a flag); ``--out`` and ``--resume`` as for ``direct``.
``demo``
    A small run (N = 16, Watts-Strogatz, second-order plant; well under a minute on 2 cores) and its
    figure ``demo.png`` in ``--out``.
``figures``
    The figures of ``docs/results.md`` from the runs in ``--runs`` (missing ``paper`` runs of the pH
    controller are trained first).
``results``
    Train every run of the results plan that ``--runs`` lacks (``--only`` restricts the presets),
    then write the markdown tables to ``--out``.
``rl-results``
    Train every run of the RL plan (:mod:`train.rl_results`) that ``--runs`` lacks, then write the
    table of ``docs/rl.md`` and its learning-curve figure.
"""

from __future__ import annotations

import argparse
import json
import sys
import typing
from dataclasses import fields
from pathlib import Path

from .config import (
    FIELD_DOCS,
    PRESETS,
    TrainConfig,
    apply_overrides,
    get_preset,
    parse_bool,
    validate,
)

__all__ = ["main", "build_parser"]


def _add_config_flags(parser: argparse.ArgumentParser) -> None:
    hints = typing.get_type_hints(TrainConfig)
    group = parser.add_argument_group("configuration (override the preset's fields)")
    for f in fields(TrainConfig):
        if f.name == "preset":
            continue
        kind = hints[f.name]
        conv = parse_bool if kind is bool else kind
        group.add_argument(
            "--" + f.name.replace("_", "-"),
            dest=f.name,
            type=conv,
            default=None,
            metavar=kind.__name__.upper(),
            help=f"{FIELD_DOCS.get(f.name, '')} (preset {PRESETS['paper'].preset}: {f.default!r})",
        )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with its sub-commands."""
    parser = argparse.ArgumentParser(
        prog="ph-train", description="Train closed-loop policies on Kuramoto networks."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    direct = sub.add_parser("direct", help="direct differentiable training of one policy")
    direct.add_argument("--preset", default="paper", choices=tuple(PRESETS))
    direct.add_argument("--out", type=Path, default=None, help="output folder")
    direct.add_argument("--resume", action="store_true", help="continue the run found in --out")
    direct.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    _add_config_flags(direct)

    from .rl_config import add_rl_arguments

    rl = sub.add_parser("rl", help="multi-agent PPO (MAPPO / IPPO) through TorchRL")
    add_rl_arguments(rl)

    rlres = sub.add_parser("rl-results", help="train the RL plan, write docs/rl.md's table")
    rlres.add_argument("--runs", type=Path, default=Path("runs/rl"))
    rlres.add_argument("--direct-runs", type=Path, default=Path("runs/results"))
    rlres.add_argument("--out", type=Path, default=Path("docs/rl.md"))
    rlres.add_argument("--figures", type=Path, default=Path("docs/figures"))
    rlres.add_argument("--topologies", nargs="*", default=None, help="graphs to train")
    rlres.add_argument("--frames", type=int, default=None, help="frame budget of each run")
    rlres.add_argument("--no-train", action="store_true", help="only read existing runs")
    rlres.add_argument("--no-progress", action="store_true")

    demo = sub.add_parser("demo", help="a small training run and its figure (under a minute)")
    demo.add_argument("--out", type=Path, default=Path("runs/demo"))
    demo.add_argument("--no-progress", action="store_true")

    figs = sub.add_parser("figures", help="the figures of docs/results.md")
    figs.add_argument("--runs", type=Path, default=Path("runs/results"))
    figs.add_argument("--out", type=Path, default=Path("docs/figures"))
    figs.add_argument("--no-progress", action="store_true")

    res = sub.add_parser("results", help="train the results plan and write the markdown tables")
    res.add_argument("--runs", type=Path, default=Path("runs/results"))
    res.add_argument("--out", type=Path, default=Path("docs/results.md"))
    res.add_argument(
        "--only", nargs="*", default=None, help="presets to train (default: all in the plan)"
    )
    res.add_argument("--policies", nargs="*", default=None, help="policies to train (default all)")
    res.add_argument("--plants", nargs="*", default=None, help="plants to train (default all)")
    res.add_argument(
        "--topologies", nargs="*", default=None, help="topologies to train (default all)"
    )
    res.add_argument("--no-train", action="store_true", help="only read existing runs")
    res.add_argument("--no-progress", action="store_true")
    return parser


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The preset named by ``--preset`` with the given flags applied, validated."""
    cfg = get_preset(args.preset)
    overrides = {
        f.name: getattr(args, f.name)
        for f in fields(TrainConfig)
        if f.name != "preset" and getattr(args, f.name, None) is not None
    }
    return validate(apply_overrides(cfg, overrides))


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m train`` and of the ``ph-train`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "direct":
            from .direct import train

            cfg = config_from_args(args)
            _, metrics = train(cfg, out=args.out, resume=args.resume, progress=not args.no_progress)
            shown = {k: v for k, v in metrics.items() if k != "losses"}
            print(json.dumps(shown, indent=2, sort_keys=True))
        elif args.command == "rl":
            from .rl import train_rl
            from .rl_config import rl_config_from_args

            cfg = rl_config_from_args(args)
            _, metrics = train_rl(
                cfg, out=args.out, resume=args.resume, progress=not args.no_progress
            )
            skip = ("losses", "curve", "history")
            print(json.dumps({k: v for k, v in metrics.items() if k not in skip}, indent=2))
        elif args.command == "rl-results":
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
            for path in paths:
                print(f"wrote {path}")
        elif args.command == "demo":
            from .figures import demo

            path = demo(args.out, progress=not args.no_progress)
            print(f"wrote {path}")
        elif args.command == "figures":
            from .figures import make_figures

            for path in make_figures(args.runs, args.out, progress=not args.no_progress):
                print(f"wrote {path}")
        elif args.command == "results":
            from .results import write_results

            path = write_results(
                args.runs,
                args.out,
                presets=args.only,
                train_missing=not args.no_train,
                progress=not args.no_progress,
                policies=args.policies,
                plants=args.plants,
                topologies=args.topologies,
            )
            print(f"wrote {path}")
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0

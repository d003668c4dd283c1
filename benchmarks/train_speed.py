"""Training speed of the direct trainer.

Trains the pH controller on Watts-Strogatz with the ``paper``, ``paper_multi`` and ``benchmark``
presets and prints the training-loop seconds and epochs per second of each (set-up and the final
evaluation are excluded; they are printed separately). The ``paper`` preset runs its full 500 epochs
(the target: <= 5 s on a 2-core CPU, against about 123 s for the authors' code); the other two run
``--epochs`` epochs by default (their epochs per second is what matters; pass ``--full`` for their
whole budget).

    python benchmarks/train_speed.py            # paper (500 epochs) + 50 epochs of the others
    python benchmarks/train_speed.py --full     # every preset's full budget
    python benchmarks/train_speed.py --presets paper --repeat 3
    python benchmarks/train_speed.py --paper-epochs 5 --epochs 2 --n-agents 16   # a quick check
"""

from __future__ import annotations

import argparse
import time

import torch

from train.config import POLICIES, get_preset
from train.direct import train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="*", default=["paper", "paper_multi", "benchmark"])
    parser.add_argument("--epochs", type=int, default=50, help="epochs of the non-paper presets")
    parser.add_argument(
        "--paper-epochs", type=int, default=None, help="epochs of paper (default: its 500)"
    )
    parser.add_argument("--full", action="store_true", help="run every preset's full budget")
    parser.add_argument("--repeat", type=int, default=1, help="repeat each measurement")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest)")
    parser.add_argument("--topology", default="watts_strogatz")
    parser.add_argument("--policy", default="ph", choices=POLICIES)
    parser.add_argument("--n-agents", type=int, default=None, help="default: each preset's")
    args = parser.parse_args()
    print(f"torch {torch.__version__}, {args.threads} thread(s), topology {args.topology}")
    print(
        f"{'preset':<12} {'epochs':>6} {'train s':>9} {'epochs/s':>9} {'eval s':>7} {'r(T) train':>11}"
    )
    for name in args.presets:
        cfg = get_preset(name)
        if args.full:
            epochs = cfg.epochs
        elif name == "paper":
            epochs = cfg.epochs if args.paper_epochs is None else args.paper_epochs
        else:
            epochs = args.epochs
        changes = {"epochs": epochs, "topology": args.topology, "policy": args.policy}
        if args.n_agents is not None:
            changes["n_agents"] = args.n_agents
        cfg = cfg.replace(threads=args.threads, **changes)
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            _, m = train(cfg, progress=False)
            total = time.perf_counter() - t0
            sec = m["train_seconds"]
            print(
                f"{name:<12} {epochs:>6} {sec:>9.2f} {epochs / sec:>9.1f} {total - sec:>7.2f} "
                f"{m['r_final_train']:>11.6f}",
                flush=True,
            )


if __name__ == "__main__":
    main()

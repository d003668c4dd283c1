"""Training speed of the direct trainer (issue 4, acceptance 3).

Trains the pH controller on Watts-Strogatz with the ``paper``, ``paper_multi`` and ``benchmark``
presets and prints the training-loop seconds and epochs per second of each (set-up and the final
evaluation are excluded; they are printed separately). The ``paper`` preset runs its full 500 epochs
(the target: <= 5 s on a 2-core CPU, against about 123 s for the authors' code); the other two run
``--epochs`` epochs by default (their epochs per second is what matters; pass ``--full`` for their
whole budget).

    python benchmarks/train_speed.py            # paper (500 epochs) + 50 epochs of the others
    python benchmarks/train_speed.py --full     # every preset's full budget
    python benchmarks/train_speed.py --presets paper --repeat 3
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch

from train.config import get_preset
from train.direct import train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="*", default=["paper", "paper_multi", "benchmark"])
    parser.add_argument("--epochs", type=int, default=50, help="epochs of the non-paper presets")
    parser.add_argument("--full", action="store_true", help="run every preset's full budget")
    parser.add_argument("--repeat", type=int, default=1, help="repeat each measurement")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest)")
    parser.add_argument("--topology", default="watts_strogatz")
    parser.add_argument("--policy", default="ph")
    args = parser.parse_args()
    print(f"torch {torch.__version__}, {args.threads} thread(s), topology {args.topology}")
    print(
        f"{'preset':<12} {'epochs':>6} {'train s':>9} {'epochs/s':>9} {'eval s':>7} {'r(T) train':>11}"
    )
    for name in args.presets:
        cfg = get_preset(name)
        epochs = cfg.epochs if (args.full or name == "paper") else args.epochs
        cfg = dataclasses.replace(
            cfg,
            epochs=epochs,
            topology=args.topology,
            policy=args.policy,
            threads=args.threads,
        )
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

"""Grid frequency control trained by RL: MAPPO (or IPPO) on the task's env, read on its test split.

For a ``trip`` or ``load`` task of ``kuramoto_env.tasks`` the script

1. chooses the droop ``kappa`` on the validation set (as ``experiments/grid/control.py``);
2. trains each policy by PPO through TorchRL (``GridStudy.train_rl``): the env
   (``kuramoto_env``'s TorchRL env with ``grid_event``) draws a new event at every reset with the
   law of the training set, and the policy after the last batch is kept. PPO's learning rate and
   initial exploration scale are chosen on validation from ``--lrs`` x ``--log-stds`` with the
   first seed; the other seeds are then trained with the chosen pair;
3. prints the test metrics of no control, droop and the RL-trained policies (mean over the test
   conditions; trained: mean and [min, max] over the seeds), the same columns as
   ``experiments/grid/control.py``, whose directly trained rows they sit beside in docs/grids.md;
4. prints each RL-trained pH controller's certificate (``ph_policy.certificate``: its step, its
   measured ``y -> u`` gain against ``1/epsilon`` and the bound with the stored energy,
   ``dt max|lambda|``) and measures the closed-loop L2 gain ``w -> y`` of its loop against the
   passivity bound.

One thread, float64, CPU.

    python -m experiments.grid.rl                       # grid39-trip-v1, pH, seeds 0-2
    python -m experiments.grid.rl --policies ph distributed_mlp --frames 640000
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path

import torch

from experiments.grid.common import GRID_TASKS, RL_ALGOS, TRAIN_SEEDS, GridStudy
from experiments.grid.control import print_certificates, table_row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    events = [
        name for name in GRID_TASKS if GridStudy.of(name).task.env.grid_event != "fluctuation"
    ]
    parser.add_argument("--task", default="grid39-trip-v1", choices=events)
    parser.add_argument("--policies", nargs="+", default=["ph"], choices=["ph", "distributed_mlp"])
    parser.add_argument("--algo", default="mappo", choices=RL_ALGOS)
    parser.add_argument("--frames", type=int, default=320_000, help="frames per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(TRAIN_SEEDS))
    parser.add_argument("--lrs", type=float, nargs="+", default=[1e-3, 3e-3, 1e-2])
    parser.add_argument(
        "--log-stds", type=float, nargs="+", default=[-1.0, -2.3], help="initial log std of u"
    )
    parser.add_argument("--gain-iterations", type=int, default=15)
    parser.add_argument("--json", default=None, help="also write every number to this file")
    args = parser.parse_args()
    sys.stdout.reconfigure(line_buffering=True)  # every line as it is measured
    torch.set_num_threads(1)
    # every row names the step it ran: the loop's warning about a step other than the
    # controller's own would only repeat it
    warnings.filterwarnings("ignore", message=r".* step; running it with '\w+' as told")
    t0 = time.perf_counter()
    study = GridStudy.of(args.task)
    task = study.task
    out = {"task": task.name, "algo": args.algo, "frames": args.frames, "seeds": args.seeds}

    kappa, val_costs = study.choose_droop()
    out["droop_validation"] = val_costs
    print(
        f"{task.name}: {task.env.grid}, {study.n_agents} machines, event {task.env.grid_event}; "
        f"{args.algo}, {args.frames} frames per run; droop chosen on validation: kappa = {kappa:g}"
    )
    test = study.data.test
    rows = {
        "none": study.mean_metrics(study.policy("none"), test),
        f"droop (kappa = {kappa:g})": study.mean_metrics(study.policy("droop", kappa=kappa), test),
    }
    val = study.data.validation
    trained, out["selection"] = {}, {}
    for name in args.policies:
        first, runs = args.seeds[0], {}
        for lr in args.lrs:
            for log_std in args.log_stds:
                s0 = time.perf_counter()
                run = study.train_rl(
                    name, first, args.frames, args.algo, lr=lr, init_log_std=log_std
                )
                v = float(study.metrics(run[0], val)["cost"].mean())
                runs[(lr, log_std)] = (v if math.isfinite(v) else math.inf, run)
                print(
                    f"  {args.algo} {name} seed {first}, lr {lr:g}, log std {log_std:g}: "
                    f"validation J {v:.4g} ({time.perf_counter() - s0:.0f} s)"
                )
        lr, log_std = min(runs, key=lambda k: runs[k][0])
        out["selection"][name] = {
            "chosen": {"lr": lr, "init_log_std": log_std},
            "validation": {f"lr={k[0]:g}, log_std={k[1]:g}": v[0] for k, v in runs.items()},
        }
        print(f"  chosen on validation: lr {lr:g}, log std {log_std:g}")
        per_seed = []
        for seed in args.seeds:
            s0 = time.perf_counter()
            if seed == first:
                policy, metrics = runs[(lr, log_std)][1]
            else:
                policy, metrics = study.train_rl(
                    name, seed, args.frames, args.algo, lr=lr, init_log_std=log_std
                )
            trained[(name, seed)] = policy
            per_seed.append(study.mean_metrics(policy, test))
            print(
                f"  {args.algo} {name} seed {seed}: test J {per_seed[-1]['cost']:.4g} "
                f"({metrics['frames']} frames, {time.perf_counter() - s0:.0f} s)"
            )
        keys = per_seed[0].keys()
        mean = {k: sum(p[k] for p in per_seed) / len(per_seed) for k in keys}
        spread = {k: (min(p[k] for p in per_seed), max(p[k] for p in per_seed)) for k in keys}
        rows[f"{name} ({args.algo})"] = (mean, spread, per_seed)
    out["test"] = {k: (v if isinstance(v, dict) else v[2]) for k, v in rows.items()}

    print(f"\nTest ({task.n_test} conditions; trained: mean [min, max] over seeds {args.seeds})\n")
    print(
        "| policy | J | int \\|theta'\\|^2 dt | nadir (Hz) | max RoCoF (Hz/s) "
        "| int \\|u\\|^2 dt | sum u at t = 0 (p.u.) |"
    )
    print("|---|---|---|---|---|---|---|")
    for label, v in rows.items():
        print(table_row(label, v) if isinstance(v, dict) else table_row(label, v[0], v[1]))

    if "ph" in args.policies:
        ph = {f"pH seed {seed} ({args.algo})": trained[("ph", seed)] for seed in args.seeds}
        out["certificates"] = print_certificates(study, ph, args.gain_iterations)
        print(
            f"\nClosed-loop L2 gain w -> y of the RL-trained pH loops (|w| = 1 p.u. s^0.5 over "
            f"{task.horizon:g} s; 3 restarts x {args.gain_iterations} Adam steps, a lower bound)\n"
        )
        print("| loop | measured gain | bound (with storage released) |")
        print("|---|---|---|")
        gains = {}
        for seed in args.seeds:
            for method in ("euler", "discrete_gradient"):
                g = study.gain(trained[("ph", seed)], method, iterations=args.gain_iterations)
                gains[f"ph seed {seed} ({method} step)"] = g
                print(f"| ph seed {seed} ({method} step) | {g['gain']:.4g} | {g['bound']:.4g} |")
        out["gains"] = gains
    out["seconds"] = time.perf_counter() - t0
    print(f"\n{out['seconds']:.0f} s in all")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()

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
    python benchmarks/train_speed.py --presets paper --profile   # where an epoch's time goes
    python benchmarks/train_speed.py --presets paper --controller-step discrete_gradient [--compile]

``--controller-step`` overrides the presets' controller step (``discrete_gradient``: the certified
twin); ``--compile`` turns on the compiled Newton kernel of that step
(:func:`ph_policy.compile_solver`; the first repeat includes compiling or loading it).

``--profile`` adds, per preset, ``torch.profiler`` over ``--profile-epochs`` training steps (the
trainer's rollout on its training conditions, backward, Adam; after one warm-up step): the time
per step, the number of operator calls per step, their mean self time, and the operators of
largest self time.
"""

from __future__ import annotations

import argparse
import time

import torch

from ph_policy import compile_solver
from train.config import POLICIES, get_preset
from train.direct import build_problem, make_policy, rollout, train


def profile_steps(cfg, steps: int) -> None:
    """``torch.profiler`` over ``steps`` full-batch training steps of ``cfg`` (module docstring)."""
    from torch.profiler import profile

    problem = build_problem(cfg)
    policy = make_policy(cfg, problem.comm_graph)
    optimizer = torch.optim.Adam(policy.parameters(), lr=cfg.lr, foreach=True)

    def step():
        ro = rollout(cfg, problem, policy, problem.train, gradient=cfg.gradient)
        optimizer.zero_grad(set_to_none=True)
        ro.cost.backward()
        optimizer.step()

    step()
    t0 = time.perf_counter()
    with profile() as prof:
        for _ in range(steps):
            step()
    wall = (time.perf_counter() - t0) / steps
    events = [e for e in prof.key_averages() if not e.key.startswith("ProfilerStep")]
    total = sum(e.self_cpu_time_total for e in events)
    calls = sum(e.count for e in events)
    print(
        f"  profile of {cfg.preset}: {1e3 * wall:.2f} ms per step under the profiler, "
        f"{calls / steps:.0f} operator calls per step, {total / calls:.2f} us self time per call"
    )
    for e in sorted(events, key=lambda e: -e.self_cpu_time_total)[:12]:
        print(
            f"    {e.key:<40} {100 * e.self_cpu_time_total / total:5.1f} %  "
            f"{e.count / steps:6.1f} calls per step"
        )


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
    parser.add_argument("--controller-step", choices=["euler", "discrete_gradient"], default=None)
    parser.add_argument("--compile", action="store_true", help="ph_policy.compile_solver()")
    parser.add_argument("--profile", action="store_true", help="also profile training steps")
    parser.add_argument("--profile-epochs", type=int, default=20, help="steps profiled")
    args = parser.parse_args()
    if args.compile:
        compile_solver(True)
    step = args.controller_step or "each preset's"
    print(
        f"torch {torch.__version__}, {args.threads} thread(s), topology {args.topology}, "
        f"controller step {step}, compiled solver {args.compile}"
    )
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
        if args.controller_step is not None:
            changes["controller_step"] = args.controller_step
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
        if args.profile:
            old = torch.get_num_threads()
            torch.set_num_threads(args.threads)
            try:
                profile_steps(cfg.replace(batch_size=0), args.profile_epochs)
            finally:
                torch.set_num_threads(old)


if __name__ == "__main__":
    main()

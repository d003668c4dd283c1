"""Throughput of the RL trainer: collected frames per second and training frames per second.

For each policy, on the RL trainer's env (:func:`train.rl.make_env`: the ``benchmark`` preset's
problem, N = 64, ``--num-envs`` networks in parallel), prints

* collected frames/s: the TorchRL ``Collector`` alone (stochastic actor, no learning);
* training frames/s: whole PPO iterations (collection, GAE, ``--ppo-epochs`` passes of minibatch
  updates, the learning-curve evaluation excluded), i.e. the frame rate a run of ``python -m train
  rl`` trains at.

The actor, critic and PPO are built as :func:`train.rl.train_rl` builds them. A frame is one step of
one network (all N agents). Nothing is asserted; the numbers pick the frame budget of the RL table
in ``docs/rl.md``.

    python benchmarks/rl_throughput.py
    python benchmarks/rl_throughput.py --policies ph gru --algo ippo --batches 5
"""

from __future__ import annotations

import argparse
import time
import warnings

import torch


def main() -> None:
    from tensordict.nn import InteractionType, set_interaction_type
    from torchrl.collectors import Collector

    from train.config import POLICIES, get_rl_preset
    from train.rl import build, frames_per_batch

    preset = get_rl_preset("benchmark")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", nargs="*", default=list(POLICIES), choices=POLICIES)
    parser.add_argument("--algo", default="mappo", choices=("mappo", "ippo"))
    parser.add_argument("--topology", default="watts_strogatz")
    parser.add_argument("--n-agents", type=int, default=preset.env.n_agents)
    parser.add_argument("--num-envs", type=int, default=preset.num_envs)
    parser.add_argument("--max-steps", type=int, default=preset.env.max_steps)
    parser.add_argument("--ppo-epochs", type=int, default=preset.ppo_epochs)
    parser.add_argument("--batches", type=int, default=3, help="batches timed per measurement")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {args.threads} thread(s), {args.algo}, {args.topology}, "
        f"N = {args.n_agents}, {args.num_envs} envs of {args.max_steps} steps"
    )
    print(
        f"{'policy':<16} {'frames/batch':>12} {'collected frames/s':>19} {'training frames/s':>18}"
    )
    for name in args.policies:
        cfg = preset.replace(
            policy=name,
            algo=args.algo,
            topology=args.topology,
            n_agents=args.n_agents,
            num_envs=args.num_envs,
            minibatch_envs=min(preset.minibatch_envs, args.num_envs),
            max_steps=args.max_steps,
            ppo_epochs=args.ppo_epochs,
            threads=args.threads,
        )
        _, _, actor, env, ppo = build(cfg)
        fpb = frames_per_batch(cfg)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # as train_rl: a multi-output policy
            collector = Collector(
                env, actor, frames_per_batch=fpb, total_frames=-1, reset_at_each_iter=True
            )
        stream = iter(collector)
        gen = torch.Generator().manual_seed(0)
        with set_interaction_type(InteractionType.RANDOM):
            next(stream)  # warm-up
            t0 = time.perf_counter()
            for _ in range(args.batches):
                next(stream)
            collect = time.perf_counter() - t0
            t0 = time.perf_counter()
            for _ in range(args.batches):
                ppo.update(ppo.prepare(next(stream)), gen)
                collector.update_policy_weights_()
            train = time.perf_counter() - t0
        collector.shutdown()
        n = args.batches * fpb
        print(f"{name:<16} {fpb:>12} {n / collect:>19.0f} {n / train:>18.0f}", flush=True)


if __name__ == "__main__":
    main()

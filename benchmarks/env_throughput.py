"""Throughput of the Kuramoto environments (prints figures; not a test).

Measures, for ``N = 64`` agents on this machine:

1. the PettingZoo dict API on one network (``env.step`` with a dict of 64 actions, resetting when
   the episode ends), in env steps/s and agent-steps/s;
2. the TorchRL env at ``B = 1024`` networks (``env.step_and_maybe_reset``, i.e. what a collector
   calls, auto-resets included), in agent-steps/s;
3. the bare physics step at ``B = 1024`` (``kuramoto_env.physics.plant_step`` alone);

and the ratio of the TorchRL env's time per step to the bare physics step's, and of the TorchRL
env's agent-steps/s to the PettingZoo API's. Times are medians of ``--repeats`` timed blocks.

Usage::

    .venv/bin/python benchmarks/env_throughput.py                      # default: complete graph
    .venv/bin/python benchmarks/env_throughput.py --topology watts_strogatz --threads 1
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

import kuramoto_env
from kuramoto_env.physics import plant_step
from kuramoto_env.torchrl import KuramotoTorchEnv


def _median_time(fn, steps: int, repeats: int) -> float:
    fn(max(steps // 10, 2))  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(steps)
        times.append((time.perf_counter() - t0) / steps)
    return statistics.median(times)


def bench_pettingzoo(cfg: dict, steps: int, repeats: int) -> float:
    env = kuramoto_env.parallel_env(**cfg, seed=0)
    env.reset(seed=0)
    actions = {a: 1.0 for a in env.possible_agents}

    def run(k: int) -> None:
        for _ in range(k):
            if not env.agents:
                env.reset()
            env.step(actions)

    return _median_time(run, steps, repeats)


def bench_torchrl(cfg: dict, batch: int, steps: int, repeats: int) -> float:
    env = KuramotoTorchEnv(num_envs=batch, **cfg, seed=0)
    td = env.reset()
    td["agents", "action"] = torch.ones(batch, env.n_agents, 1, dtype=env.network.dtype)
    state = {"td": td}

    def run(k: int) -> None:
        td = state["td"]
        action = td["agents", "action"]
        for _ in range(k):
            _, td = env.step_and_maybe_reset(td)
            td.set(("agents", "action"), action)
        state["td"] = td

    with torch.no_grad():
        return _median_time(run, steps, repeats)


def bench_physics(cfg: dict, batch: int, steps: int, repeats: int) -> float:
    net = kuramoto_env.KuramotoNetwork(**cfg, seed=0)
    gen = kuramoto_env.new_generator(0)
    omega = net.sample_omega((batch,), gen)
    coupling = net.coupling_over_n(omega)
    theta, x = net.sample_initial_state((batch,), gen, omega)
    u = torch.ones_like(theta)
    c = net.config
    state = {"s": (theta, x)}

    def run(k: int) -> None:
        th, xx = state["s"]
        for _ in range(k):
            th, xx = plant_step(c.plant, th, xx, u, omega, net.edges, coupling, c.dt, c.integrator)
        state["s"] = (th, xx)

    with torch.no_grad():
        return _median_time(run, steps, repeats)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-agents", type=int, default=64)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--topology", default="complete")
    p.add_argument("--plant", default="second_order")
    p.add_argument("--integrator", default="euler")
    p.add_argument("--steps", type=int, default=100, help="steps per timed block (batched)")
    p.add_argument("--pz-steps", type=int, default=2000, help="steps per timed block (PettingZoo)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    p.add_argument("--only", choices=["pettingzoo", "torchrl", "physics"], default=None)
    a = p.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    cfg = {
        "n_agents": a.n_agents,
        "topology": a.topology,
        "plant": a.plant,
        "integrator": a.integrator,
        "max_steps": 29,
    }
    n, b = a.n_agents, a.batch
    print(
        f"N = {n}, topology = {a.topology}, plant = {a.plant}, integrator = {a.integrator}, "
        f"torch threads = {torch.get_num_threads()}, torch {torch.__version__}"
    )
    res = {}
    if a.only in (None, "pettingzoo"):
        t = bench_pettingzoo(cfg, a.pz_steps, a.repeats)
        res["pz"] = t
        print(
            f"PettingZoo dict API (1 network): {1 / t:12,.0f} env steps/s "
            f"{n / t:14,.0f} agent-steps/s  ({t * 1e6:8.1f} us/step)"
        )
    if a.only in (None, "torchrl"):
        t = bench_torchrl(cfg, b, a.steps, a.repeats)
        res["trl"] = t
        print(
            f"TorchRL env (B = {b}):           {b / t:12,.0f} env steps/s "
            f"{b * n / t:14,.0f} agent-steps/s  ({t * 1e3:8.3f} ms/step)"
        )
    if a.only in (None, "physics"):
        t = bench_physics(cfg, b, a.steps, a.repeats)
        res["phys"] = t
        print(
            f"bare physics step (B = {b}):     {b / t:12,.0f} env steps/s "
            f"{b * n / t:14,.0f} agent-steps/s  ({t * 1e3:8.3f} ms/step)"
        )
    if "trl" in res and "phys" in res:
        print(f"TorchRL time per step / bare physics:      {res['trl'] / res['phys']:.2f}x")
    if "trl" in res and "pz" in res:
        ratio = (b / res["trl"]) / (1 / res["pz"])
        print(f"TorchRL agent-steps/s / PettingZoo agent-steps/s: {ratio:,.0f}x")


if __name__ == "__main__":
    main()

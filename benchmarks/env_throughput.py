"""Throughput of the Kuramoto environments (prints figures; not a test).

Measures, for ``N = 64`` agents on this machine (``--n-agents``, ``--topology``):

1. the PettingZoo dict API on one network (``env.step`` with a dict of 64 actions, resetting when
   the episode ends), in env steps/s and agent-steps/s;
2. the TorchRL env at ``B = 1024`` networks (``env.step_and_maybe_reset``, i.e. what a collector
   calls, auto-resets included), in agent-steps/s;
3. the bare physics step at ``B = 1024`` (``kuramoto_env.Plant.step`` alone);

and the ratio of the TorchRL env's time per step to the bare physics step's, and of the TorchRL
env's agent-steps/s to the PettingZoo API's. Each figure is the best (fastest) of ``--repeats``
timed blocks, the three measurements interleaved block by block, so that a machine shared with
other jobs disturbs them alike; the medians are printed too, and the ratios are also given in
process CPU time (with one thread, the time the benchmark actually ran, whatever else the machine
was doing).

Efficiency: the time per step of the TorchRL env and of the bare physics against the bytes a step
must move at least, counted as in ``benchmarks/scale.py`` (``s`` bytes per float, ``E`` directed
edges, batch ``B``, second-order plant, Euler)::

    physics:  F = 8 * 2 E                    src, dst (int64), read once
                + s * B * (4 E + 5 N)        theta and x gathered at both ends of every edge;
                                             theta, x read and written, the gain read
    TorchRL:  F + 8 * 2 W N                  the observation's gather index (N x 2W, int64)
                + s * B * N * (obs_dim + 1)  the observation and the reward written

(``W = 1 + max degree``; the reward's ``sin^2`` reuses the gathered values, the state entry is the
written ``theta, x``). The floor time is ``F`` at the copy bandwidth that the same run measures
(``Tensor.copy_`` of a ``--buffer-mb`` buffer, read + write bytes, best of several:
``benchmarks/scale.py``'s measurement); ``time / floor`` is printed. With the RK4 integrator the
count is that of one Euler step (a lower bound).

Usage::

    .venv/bin/python benchmarks/env_throughput.py                      # default: complete graph
    .venv/bin/python benchmarks/env_throughput.py --topology watts_strogatz --threads 1
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch
from scale import bandwidths, cpu_model, load_average

import kuramoto_env
from kuramoto_env.torchrl import KuramotoTorchEnv


def _block_timer(fn, steps: int):
    """A callable that times one block of ``steps`` calls: (wall, process CPU) seconds per step."""
    fn(max(steps // 10, 2))  # warm-up

    def block() -> tuple[float, float]:
        c0, t0 = time.process_time(), time.perf_counter()
        fn(steps)
        return (time.perf_counter() - t0) / steps, (time.process_time() - c0) / steps

    return block


def bench_pettingzoo(cfg: dict, steps: int):
    env = kuramoto_env.parallel_env(**cfg, seed=0)
    env.reset(seed=0)
    actions = {a: 1.0 for a in env.possible_agents}

    def run(k: int) -> None:
        for _ in range(k):
            if not env.agents:
                env.reset()
            env.step(actions)

    return _block_timer(run, steps)


def bench_torchrl(cfg: dict, batch: int, steps: int):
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

    def run_no_grad(k: int) -> None:
        with torch.no_grad():
            run(k)

    return _block_timer(run_no_grad, steps)


def bench_physics(cfg: dict, batch: int, steps: int):
    net = kuramoto_env.KuramotoProblem(**cfg, seed=0)
    gen = kuramoto_env.new_generator(0)
    omega = net.sample_omega((batch,), gen)
    coupling = net.coupling_over_n(omega)
    theta, x = net.sample_initial_state((batch,), gen, omega)
    u = torch.ones_like(theta)
    plant = net.plant(net.to_physics(omega), coupling)
    dt = net.config.dt
    state = {"s": (theta, x)}

    def run(k: int) -> None:
        th, xx = state["s"]
        for _ in range(k):
            th, xx = plant.step(th, xx, u, dt)
        state["s"] = (th, xx)

    def run_no_grad(k: int) -> None:
        with torch.no_grad():
            run(k)

    return _block_timer(run_no_grad, steps)


def floor_bytes(cfg: dict, batch: int) -> dict[str, int]:
    """The floors ``F`` of the module docstring for the physics step and the TorchRL env step."""
    net = kuramoto_env.KuramotoProblem(**cfg)
    s = torch.finfo(net.dtype).bits // 8
    e, n = net.edges.n_edges, net.n_agents
    physics = 8 * 2 * e + s * batch * (4 * e + 5 * n)
    env = physics + 8 * 2 * net.width * n + s * batch * n * (net.obs_dim + 1)
    return {"trl": env, "phys": physics}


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
    p.add_argument("--buffer-mb", type=int, default=256, help="copy-bandwidth buffer")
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
    start_load = load_average()
    print(
        f"N = {n}, topology = {a.topology}, plant = {a.plant}, integrator = {a.integrator}, "
        f"torch threads = {torch.get_num_threads()}, torch {torch.__version__}"
    )
    print(f"CPU: {cpu_model()}, {os.cpu_count()} logical cores; load average at start {start_load}")
    timers = {}
    if a.only in (None, "pettingzoo"):
        timers["pz"] = bench_pettingzoo(cfg, a.pz_steps)
    if a.only in (None, "torchrl"):
        timers["trl"] = bench_torchrl(cfg, b, a.steps)
    if a.only in (None, "physics"):
        timers["phys"] = bench_physics(cfg, b, a.steps)
    samples = {k: [] for k in timers}
    for _ in range(a.repeats):
        for k, block in timers.items():
            samples[k].append(block())
    res = {k: min(w for w, _ in v) for k, v in samples.items()}
    med = {k: statistics.median(w for w, _ in v) for k, v in samples.items()}
    cpu = {k: min(c for _, c in v) for k, v in samples.items()}
    names = {
        "pz": "PettingZoo dict API (1 network):",
        "trl": f"TorchRL env (B = {b}):",
        "phys": f"bare physics step (B = {b}):",
    }
    for k, t in res.items():
        envs = 1 if k == "pz" else b
        print(
            f"{names[k]:34s}{envs / t:12,.0f} env steps/s {envs * n / t:14,.0f} agent-steps/s  "
            f"({t * 1e3:9.4f} ms/step; median {med[k] * 1e3:.4f}; CPU {cpu[k] * 1e3:.4f})"
        )
    if "trl" in res and "phys" in res:
        print(
            f"TorchRL time per step / bare physics:      {res['trl'] / res['phys']:.2f}x "
            f"(medians: {med['trl'] / med['phys']:.2f}x; CPU time: {cpu['trl'] / cpu['phys']:.2f}x)"
        )
    if "trl" in res and "pz" in res:
        ratio = (b / res["trl"]) / (1 / res["pz"])
        ratio_cpu = (b / cpu["trl"]) / (1 / cpu["pz"])
        print(
            f"TorchRL agent-steps/s / PettingZoo agent-steps/s: {ratio:,.1f}x "
            f"(CPU time: {ratio_cpu:,.1f}x)"
        )
    floors = {k: v for k, v in floor_bytes(cfg, b).items() if k in res}
    if floors:
        dtype = kuramoto_env.KuramotoProblem(**cfg).dtype
        copy = bandwidths(torch.device("cpu"), dtype, a.buffer_mb, 100_000, a.repeats)["copy"]
        print(f"copy bandwidth {copy / 1e9:.2f} GB/s ({a.buffer_mb} MB buffer, read + write)")
        for k, f in floors.items():
            t_floor = f / copy
            print(
                f"{names[k]:34s}floor {f / 1e6:9.2f} MB = {t_floor * 1e3:8.3f} ms; "
                f"time / floor {res[k] / t_floor:6.1f}x (median {med[k] / t_floor:.1f}x)"
            )
    print(f"load average at start {start_load}; at end {load_average()}")


if __name__ == "__main__":
    main()

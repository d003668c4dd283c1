r"""How the closed loop (pH controller + second-order Kuramoto plant) scales with ``N`` (prints tables).

For every ``N`` of ``--sizes`` and every graph of ``--topologies``:

* ``erdos_renyi``: ``networkx.fast_gnp_random_graph(N, d / (N - 1), seed)`` with mean degree
  ``d = --degree`` (10), plus one edge from each component other than the largest to a random node
  of the largest (seeded) so that the graph is connected (a handful of edges at ``N = 100,000``,
  where ``e^-10 N`` nodes are isolated on average; the count is printed);
* ``square_lattice``: the ``side x side`` lattice of the square nearest to ``N``
  (64, 1,000 -> 1,024, 10,000, 100,000 -> 99,856 = 316^2).

The graph goes to :class:`kuramoto_env.KuramotoProblem` (coupling and communication graph, the
paper preset's plant and ``dt``) and the controller is the direct trainer's
(:func:`train.direct.make_policy` of the ``paper`` preset: logcosh, ``n = 2``, bias, Schur bound of
``alpha``). The coupling per edge is held fixed as ``N`` grows: ``K / N = --kappa`` (0.02; the paper's
rule ``K = 0.1 K_c`` gives 0.022 at ``N = 64`` on these graphs). ``--paper-coupling`` takes the paper's
rule at every ``N`` instead; on sparse graphs ``K_c`` grows with ``N`` (``K / N`` = 0.059 at
``N = 10,000`` on Erdos-Renyi, 1.28 on the lattice), the forward-Euler loop with the untrained
controller diverges (``|x|`` of 559 to 3.6e9 on Erdos-Renyi, up to 8e28 on the lattice, within 30
steps) and the timings are those of the sines and cosines of huge arguments (about 6x slower per
element than of arguments below ``1e3``: ``benchmarks/kernels.py``).
The largest ``|x|`` at the end of each timed rollout is printed, so a diverged loop is never timed
unknowingly. Measured, each figure the best of ``--repeats``:

1. set-up: the graph, the network, ``K_c`` (first call), the controller, the baselines'
   neighbourhood table: seconds;
2. closed-loop rollouts without autograd (``torch.no_grad()``): ``train.closed_loop.closed_loop_rollout``
   on its default fused Euler path, ``--steps`` steps, at batch ``B = 1`` and at the batch that
   fills the machine, ``B = clip(round(--fill / |E|), 1, --max-batch)`` (``B |E| ~ 10^7``): time
   per step, network-steps per second, and the time of the loop alone
   (:func:`train.loop_adjoint.ph_euler_rollout` without the cost, which the loop of
   ``closed_loop_rollout`` sums from the plant's edge differences);
3. one training epoch up to ``N = --train-max-n``: ``--train-ics`` initial conditions,
   ``--train-steps`` steps, rollout through :func:`train.direct.rollout` (the trainer's), backward,
   one Adam step; time and peak memory: the tensor peak (CPU: the running sum of the allocations
   and frees ``torch.profiler`` records, of the first epoch; CUDA: ``max_memory_allocated``) and,
   on Linux, the rise of the process's peak resident set during an epoch (``VmHWM`` after
   ``malloc_trim`` and a reset through ``/proc/self/clear_refs``). When the trainer has gradient
   checkpointing over time (``TrainConfig.segments``), the epoch is also measured with
   ``--segments`` segments;
4. the efficiency of a closed-loop step against the memory bandwidth measured in the same run.

Bytes a closed-loop step must move at least (edge-list layout of the library; ``s`` bytes per float,
``E`` directed coupling edges, ``E_c`` blocks of ``G`` = directed communication edges plus the
``N`` self-loops, ``n = 2`` controller states and ``m = 1`` input per agent, batch ``B``)::

    F(B) = 8 * 2 (E + E_c)                      src, dst, row, col (int64), read once per step
         + s * P                                controller constants: G (E_c n m), K (N n n),
                                                J - R (N n n), b (N n); P counted from the tensors
         + s * B * [ 4 E                        theta and x gathered at both ends of every edge
                   + (n + m) E_c                dH/dxi (n) and y (m) gathered for every block
                   + (4 + 2 n + m) N ]          theta, x, xi read and written, the gain written

Every other intermediate (cosines, edge products, the scatters into nodes, the cost's
``sin^2`` of the frequency differences, which reuses the gathered ``x``) can stay in registers in an
ideal fused kernel and is not counted. The floor time is ``F(B)`` divided by the copy bandwidth
(``Tensor.copy_`` of a ``--buffer-mb`` buffer, read + write bytes, best of ``--repeats``); the
ratio ``time / floor`` is printed. A gather (``index_select`` of a vector of ``--gather-n`` values by
``2^24`` random int64 indices) and a scatter (``index_add_``) bandwidth are printed too, counted as
index + value + output bytes, for comparison.

Targets (2 CPU cores): the ``N = 100,000`` closed-loop step within 4x of the floor; an
``N = 10,000`` epoch in at most 2 s and 4 GB. They are checked at the end.

Usage::

    .venv/bin/python benchmarks/scale.py                                  # the full set
    .venv/bin/python benchmarks/scale.py --sizes 64 1000 --repeats 2      # a quick check
    .venv/bin/python benchmarks/scale.py --figure docs/figures/scale.png --json scale.json
    .venv/bin/python benchmarks/scale.py --device cuda --dtype float32
    .venv/bin/python benchmarks/scale.py --heap-malloc      # glibc: no fresh mmap per large block
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import inspect
import json
import math
import os
import platform
import statistics
import sys
import time

import networkx as nx
import numpy as np
import torch

from kuramoto_env import KuramotoProblem, new_generator
from ph_policy.baselines import neighbourhood_table
from train.closed_loop import closed_loop_rollout
from train.config import TrainConfig, get_preset
from train.direct import build_problem, make_policy
from train.direct import rollout as train_rollout
from train.loop_adjoint import ph_euler_rollout

TOPOLOGIES = ("erdos_renyi", "square_lattice")


# --------------------------------------------------------------------------- machine facts
def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_average() -> str:
    try:
        return ", ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def best_time(fn, repeats: int, device: torch.device, warmup: int = 1) -> tuple[float, float]:
    """(best, median) wall seconds of ``fn()`` over ``repeats`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    sync(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def _status_kb(field: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def _malloc_trim() -> None:
    """Hand the C heap's free memory back to the OS (glibc), so that a peak starts from the floor."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def heap_only_malloc() -> bool:
    """glibc: serve every block from the heap (``mallopt(M_MMAP_MAX, 0)``), never by a fresh mmap.

    By default glibc maps blocks above its mmap threshold (at most 32 MiB) afresh at every
    allocation and unmaps them at every free, so each large intermediate costs page faults. This
    is the same as starting the process with ``MALLOC_MMAP_MAX_=0``. ``False`` where the C library
    has no ``mallopt``.
    """
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_max = -1, -4
        ok = libc.mallopt(m_mmap_max, 0) == 1
        return ok and libc.mallopt(m_trim_threshold, 1 << 30) == 1  # keep up to 1 GiB free
    except (OSError, AttributeError):
        return False


@contextlib.contextmanager
def _quiet_stderr():
    """Silence file descriptor 2 (the profiler's start/stop lines from C++) inside the block."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def tensor_peak(fn, device: torch.device) -> float:
    """Peak bytes of tensors allocated by ``fn()`` and alive at once (net of frees).

    CUDA: ``max_memory_allocated`` above the level before. CPU: the running sum of the allocations
    and frees that ``torch.profiler`` records (``profile_memory``), in time order.
    """
    if device.type == "cuda":
        sync(device)
        torch.cuda.reset_peak_memory_stats(device)
        base = torch.cuda.memory_allocated(device)
        fn()
        sync(device)
        return float(torch.cuda.max_memory_allocated(device) - base)
    from torch.profiler import ProfilerActivity, profile

    with _quiet_stderr(), profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        fn()
    events = sorted(
        (e for e in prof.events() if getattr(e, "self_cpu_memory_usage", 0)),
        key=lambda e: e.time_range.start,
    )
    running = peak = 0
    for e in events:  # self usage: nested ops are not counted twice
        running += e.self_cpu_memory_usage
        peak = max(peak, running)
    return float(peak)


def process_peak(fn) -> float | None:
    """How far the process's peak resident set rises above its level while ``fn()`` runs (bytes).

    The C heap's free memory is handed back first, so the rise counts what ``fn`` needs, not the
    memory left cached by earlier measurements (Linux; ``None`` elsewhere).
    """
    _malloc_trim()
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # resets VmHWM to the current resident set
    except OSError:
        return None
    base = _status_kb("VmRSS")
    fn()
    peak = _status_kb("VmHWM")
    return None if base is None or peak is None else 1024.0 * (peak - base)


# --------------------------------------------------------------------------- bandwidth
def bandwidths(device, dtype, buffer_mb: int, gather_n: int, repeats: int) -> dict[str, float]:
    """Copy, gather and scatter bandwidths in bytes/s (read + write bytes, best of ``repeats``)."""
    element = torch.finfo(dtype).bits // 8
    buf = torch.ones(2, buffer_mb * 2**20 // element, dtype=dtype, device=device)
    t_copy, _ = best_time(lambda: buf[1].copy_(buf[0]), max(repeats, 5), device)
    buf = None  # free it before the measurements
    gen = torch.Generator().manual_seed(0)
    k = 1 << 24
    index = torch.randint(0, gather_n, (k,), generator=gen).to(device)
    values = torch.randn(gather_n, generator=gen).to(device=device, dtype=dtype)
    out = torch.empty(k, dtype=dtype, device=device)
    t_gather, _ = best_time(
        lambda: torch.index_select(values, 0, index, out=out), max(repeats, 5), device
    )
    acc = torch.zeros(gather_n, dtype=dtype, device=device)
    t_scatter, _ = best_time(lambda: acc.index_add_(0, index, out), max(repeats, 5), device)
    per = 8 + 2 * element  # index + value read + value written
    return {
        "copy": 2 * buffer_mb * 2**20 / t_copy,
        "gather": k * per / t_gather,
        "scatter": k * per / t_scatter,
    }


# --------------------------------------------------------------------------- graphs
def erdos_renyi(n: int, degree: float, seed: int) -> tuple[nx.Graph, int]:
    """``G(N, degree / (N - 1))`` made connected; returns the graph and the edges added."""
    g = nx.fast_gnp_random_graph(n, min(1.0, degree / (n - 1)), seed=seed)
    comps = sorted(nx.connected_components(g), key=lambda c: (-len(c), min(c)))
    giant = sorted(comps[0])
    rng = np.random.default_rng(seed)
    for comp in comps[1:]:
        g.add_edge(min(comp), giant[int(rng.integers(len(giant)))])
    return g, len(comps) - 1


def lattice_side(n: int) -> int:
    """Side of the square nearest to ``n``."""
    lo = math.isqrt(n)
    return lo if n - lo * lo <= (lo + 1) ** 2 - n else lo + 1


def make_graph(topology: str, n: int, degree: float, seed: int) -> tuple[nx.Graph, int, int]:
    """(graph, N, edges added to connect it)."""
    if topology == "erdos_renyi":
        g, added = erdos_renyi(n, degree, seed)
        return g, n, added
    side = lattice_side(n)
    g = nx.convert_node_labels_to_integers(nx.grid_2d_graph(side, side), ordering="sorted")
    return g, side * side, 0


# --------------------------------------------------------------------------- floor
def floor_bytes(problem, policy, batch: int) -> int:
    """``F(B)`` of the module docstring, from the tensors of ``problem`` and ``policy``."""
    s = problem.train.theta0.element_size()
    e, n_agents = problem.edges.n_edges, problem.edges.n_nodes
    e_c, n, m = policy.n_edges, policy.state_dim, policy.input_dim
    with torch.no_grad():
        st = policy.structure()
    h = policy.H
    consts = st.g.numel() + st.jr.numel() + h.K.numel() + (0 if h.b is None else h.b.numel())
    per_batch = 4 * e + (n + m) * e_c + (4 + 2 * n + m) * n_agents
    return 8 * 2 * (e + e_c) + s * consts + s * batch * per_batch


# --------------------------------------------------------------------------- measurements
def has_segments() -> bool:
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    return "segments" in fields and "segments" in inspect.signature(closed_loop_rollout).parameters


def measure(topology: str, n_req: int, args, device: torch.device) -> dict:
    res: dict = {"topology": topology, "n_requested": n_req}
    t0 = time.perf_counter()
    graph, n, added = make_graph(topology, n_req, args.degree, args.seed)
    res.update(n=n, added_edges=added, t_graph=time.perf_counter() - t0)
    steps = args.train_steps
    coupling = {} if args.paper_coupling else {"coupling": args.kappa * n}
    cfg = get_preset("paper").replace(
        topology=graph,
        n_agents=n,
        max_steps=steps,
        n_train=args.train_ics,
        dtype=args.dtype,
        device=str(device),
        seed=args.seed,
        **coupling,
    )
    t0 = time.perf_counter()
    problem = build_problem(cfg, n_test=1)  # network, K_c (first call), initial conditions
    res["t_problem"] = time.perf_counter() - t0
    net: KuramotoProblem = problem.problem
    t0 = time.perf_counter()
    net.critical_coupling(problem.omega.double().cpu())
    res["t_kc_again"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    policy = make_policy(cfg, problem.comm_graph)
    res["t_policy"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    neighbourhood_table(problem.comm_graph)  # what the distributed MLP and GRU baselines build
    res["t_table"] = time.perf_counter() - t0
    res["edges"] = problem.edges.n_edges
    res["kappa"] = float(problem.coupling)
    res["blocks"] = policy.n_edges
    env = cfg.env
    gen = new_generator(args.seed + 1)
    fill = int(min(args.max_batch, max(1, round(args.fill / res["edges"]))))
    res["rollout"] = []
    for batch in sorted({1, fill}):
        cond = net.draw_conditions((batch,), gen, problem.omega64).to(net.device, net.dtype)
        theta0, x0 = cond.theta0, cond.x0

        def run(cond=cond):
            with torch.no_grad():
                train_rollout(cfg, problem, policy, cond, n_steps=args.steps)

        def loop(theta0=theta0, x0=x0):
            with torch.no_grad():
                ph_euler_rollout(
                    policy, theta0, x0, problem.edges, problem.coupling, env.dt, args.steps
                )

        best, med = best_time(run, args.repeats, device)
        loop_best, _ = best_time(loop, args.repeats, device)
        with torch.no_grad():
            x_end = train_rollout(cfg, problem, policy, cond, n_steps=args.steps).x
        floor = floor_bytes(problem, policy, batch)
        res["rollout"].append(
            {
                "batch": batch,
                "t_step": best / args.steps,
                "t_step_median": med / args.steps,
                "t_loop_step": loop_best / args.steps,
                "floor_bytes": floor,
                "max_abs_x": float(x_end.abs().max()),
            }
        )
        del theta0, x0, cond
    if n <= args.train_max_n:
        res["train"] = []
        variants = [1] + ([args.segments] if has_segments() and args.segments > 1 else [])
        for segments in variants:
            tcfg = cfg.replace(segments=segments) if segments > 1 else cfg
            tpolicy = make_policy(tcfg, problem.comm_graph)
            opt = torch.optim.Adam(tpolicy.parameters(), lr=tcfg.lr)

            def epoch(tcfg=tcfg, tpolicy=tpolicy, opt=opt):
                ro = train_rollout(tcfg, problem, tpolicy, problem.train)
                opt.zero_grad(set_to_none=True)
                ro.cost.backward()
                opt.step()

            peak = tensor_peak(epoch, device)  # the warm-up epoch, profiled
            rss = process_peak(epoch) if device.type == "cpu" else None
            best, med = best_time(epoch, args.train_repeats, device, warmup=0)
            res["train"].append(
                {
                    "segments": segments,
                    "t_epoch": best,
                    "t_epoch_median": med,
                    "peak": peak,
                    "rss": rss,
                }
            )
    return res


# --------------------------------------------------------------------------- output
def fmt_bytes(b: float | None) -> str:
    if b is None:
        return "n/a"
    return f"{b / 2**20:,.0f} MiB" if b < 2**30 else f"{b / 2**30:,.2f} GiB"


def print_tables(results: list[dict], bw: dict[str, float], args) -> None:
    copy = bw["copy"]
    print("\nSet-up (s): graph = networkx generator, problem = KuramotoProblem + K_c + initial")
    print(
        "conditions (train.direct.build_problem), K_c again = a second K_c call, policy = make_policy,"
    )
    print("baselines = ph_policy.baselines.neighbourhood_table (the distributed MLP's and GRU's)")
    print(
        f"{'graph':<15} {'N':>8} {'E (dir.)':>10} {'E_c':>10} {'+edges':>6} {'graph':>7} "
        f"{'problem':>8} {'K_c again':>9} {'policy':>7} {'baselines':>9}"
    )
    for r in results:
        print(
            f"{r['topology']:<15} {r['n']:>8,} {r['edges']:>10,} {r['blocks']:>10,} "
            f"{r['added_edges']:>6} {r['t_graph']:>7.2f} {r['t_problem']:>8.2f} "
            f"{r['t_kc_again']:>9.3f} {r['t_policy']:>7.2f} {r['t_table']:>9.2f}"
        )
    print(
        f"\nClosed loop without autograd ({args.steps} steps, best of {args.repeats}; floor = F(B) "
        f"at the copy bandwidth {copy / 1e9:.2f} GB/s)"
    )
    print(
        f"{'graph':<15} {'N':>8} {'B':>6} {'ms/step':>10} {'median':>10} {'net-steps/s':>12} "
        f"{'loop ms':>10} {'F(B) MB':>9} {'floor ms':>9} {'time/floor':>10} {'max|x(T)|':>10}"
    )
    for r in results:
        for ro in r["rollout"]:
            floor_t = ro["floor_bytes"] / copy
            print(
                f"{r['topology']:<15} {r['n']:>8,} {ro['batch']:>6} {1e3 * ro['t_step']:>10.3f} "
                f"{1e3 * ro['t_step_median']:>10.3f} {ro['batch'] / ro['t_step']:>12,.0f} "
                f"{1e3 * ro['t_loop_step']:>10.3f} {ro['floor_bytes'] / 1e6:>9.2f} "
                f"{1e3 * floor_t:>9.3f} {ro['t_step'] / floor_t:>10.1f} {ro['max_abs_x']:>10.3g}"
            )
    trained = [r for r in results if "train" in r]
    if trained:
        print(
            f"\nOne training epoch ({args.train_ics} initial conditions, {args.train_steps} steps, "
            f"backward, one Adam step; best of {args.train_repeats}; tensor peak = tensors alive "
            "at once during an epoch; process peak = rise of the process's peak resident set in one)"
        )
        print(
            f"{'graph':<15} {'N':>8} {'segments':>8} {'epoch s':>9} {'median':>9} "
            f"{'tensor peak':>12} {'process peak':>13}"
        )
        for r in trained:
            for t in r["train"]:
                print(
                    f"{r['topology']:<15} {r['n']:>8,} {t['segments']:>8} {t['t_epoch']:>9.3f} "
                    f"{t['t_epoch_median']:>9.3f} {fmt_bytes(t['peak']):>12} "
                    f"{fmt_bytes(t.get('rss')):>13}"
                )
        if not has_segments():
            print("(this version of the trainer has no checkpointing over time)")


def check_targets(results: list[dict], bw: dict[str, float]) -> None:
    print("\nTargets:")
    for r in results:
        if r["n_requested"] == 100_000:
            for ro in r["rollout"]:
                ratio = ro["t_step"] / (ro["floor_bytes"] / bw["copy"])
                ok = "met" if ratio <= 4 else "NOT met"
                print(
                    f"  {r['topology']} N = {r['n']:,}, B = {ro['batch']}: closed-loop step "
                    f"{ratio:.1f}x the floor (target <= 4x): {ok}"
                )
        if r["n_requested"] == 10_000 and "train" in r:
            for t in r["train"]:
                peak = max(t["peak"], t.get("rss") or 0.0)
                fast = "met" if t["t_epoch"] <= 2.0 else "NOT met"
                small = "met" if peak <= 4e9 else "NOT met"
                print(
                    f"  {r['topology']} N = {r['n']:,}, segments = {t['segments']}: epoch "
                    f"{t['t_epoch']:.2f} s (target <= 2 s: {fast}), memory {fmt_bytes(peak)} (the "
                    f"larger of the tensor and the process peak; target <= 4 GB: {small})"
                )


def figure(results: list[dict], bw: dict[str, float], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    colours = {"erdos_renyi": "tab:blue", "square_lattice": "tab:orange"}
    names = {"erdos_renyi": "Erdos-Renyi, mean degree 10", "square_lattice": "square lattice"}
    all_n = []
    for top in TOPOLOGIES:
        rs = [r for r in results if r["topology"] == top]
        if not rs:
            continue
        ns = [r["n"] for r in rs]
        all_n += ns
        one = [r["rollout"][0]["t_step"] for r in rs]
        fill = [r["rollout"][-1]["t_step"] / r["rollout"][-1]["batch"] for r in rs]
        floor = [r["rollout"][0]["floor_bytes"] / bw["copy"] for r in rs]
        c = colours[top]
        ax.loglog(ns, one, "o-", color=c, label=f"{names[top]}, B = 1")
        ax.loglog(ns, fill, "s--", color=c, label=f"{names[top]}, filled batch (per network)")
        ax.loglog(ns, floor, ":", color=c, alpha=0.7, label=f"{names[top]}, B = 1 floor")
    if all_n:
        lo, hi = min(all_n), max(all_n)
        top_r = max(results, key=lambda r: r["n"])
        t_hi = top_r["rollout"][0]["t_step"]
        ax.loglog([lo, hi], [t_hi * lo / hi, t_hi], "-", color="grey", lw=0.8, label="∝ N")
    ax.set_xlabel("N (oscillators)")
    ax.set_ylabel("seconds per closed-loop step")
    ax.set_title("pH controller + second-order Kuramoto, fused Euler, no autograd", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"\nfigure: {path}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[64, 1000, 10000, 100000])
    p.add_argument("--topologies", nargs="+", choices=TOPOLOGIES, default=list(TOPOLOGIES))
    p.add_argument("--degree", type=float, default=10.0, help="mean degree of Erdos-Renyi")
    p.add_argument("--steps", type=int, default=30, help="steps of a timed rollout")
    p.add_argument("--fill", type=float, default=1e7, help="B |E| of the filled batch")
    p.add_argument("--max-batch", type=int, default=16384)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--train-max-n", type=int, default=10000)
    p.add_argument("--train-ics", type=int, default=8)
    p.add_argument("--train-steps", type=int, default=30)
    p.add_argument("--train-repeats", type=int, default=3)
    p.add_argument("--segments", type=int, default=6, help="checkpointing segments (if any)")
    p.add_argument("--buffer-mb", type=int, default=256)
    p.add_argument("--gather-n", type=int, default=100_000)
    p.add_argument("--kappa", type=float, default=0.02, help="coupling per edge K / N")
    p.add_argument(
        "--paper-coupling", action="store_true", help="K = 0.1 K_c at every N instead of --kappa"
    )
    p.add_argument(
        "--heap-malloc",
        action="store_true",
        help="glibc: never mmap large blocks (as MALLOC_MMAP_MAX_=0; see heap_only_malloc)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    p.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    p.add_argument("--figure", default=None, help="write the log-log plot here (PNG)")
    p.add_argument("--json", default=None, help="write the measurements here")
    args = p.parse_args()
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        p.error("--device cuda: CUDA is not available")
    device = torch.device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    if args.heap_malloc and not heap_only_malloc():
        p.error("--heap-malloc: this C library has no mallopt")
    start_load = load_average()
    print("command: " + " ".join([os.path.basename(sys.executable), *sys.argv]))
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), device {device}"
        + (f" ({torch.cuda.get_device_name(device)})" if device.type == "cuda" else "")
        + f", {args.dtype}"
    )
    print(f"CPU: {cpu_model()}, {os.cpu_count()} logical cores")
    heap = args.heap_malloc or os.environ.get("MALLOC_MMAP_MAX_") == "0"
    malloc = "heap only (no mmap of large blocks)" if heap else "C library default"
    print(f"malloc: {malloc}")
    print(f"load average at start: {start_load}")
    bw = bandwidths(device, dtype, args.buffer_mb, args.gather_n, args.repeats)
    print(
        f"bandwidth: copy {bw['copy'] / 1e9:.2f} GB/s ({args.buffer_mb} MB buffer, read + write), "
        f"gather {bw['gather'] / 1e9:.2f} GB/s, index_add {bw['scatter'] / 1e9:.2f} GB/s "
        f"(index + value + output bytes; {args.gather_n:,} values, 2^24 random indices)"
    )
    results = []
    for top in args.topologies:
        for n in args.sizes:
            r = measure(top, n, args, device)
            results.append(r)
            ro = r["rollout"]
            print(
                f"  done {top} N = {r['n']:,}: "
                + ", ".join(f"B = {x['batch']} {1e3 * x['t_step']:.3f} ms/step" for x in ro)
                + "".join(
                    f", epoch (S = {t['segments']}) {t['t_epoch']:.3f} s"
                    for t in r.get("train", [])
                ),
                flush=True,
            )
    print_tables(results, bw, args)
    check_targets(results, bw)
    end_load = load_average()
    print(f"\nload average at start: {start_load}; at end: {end_load}")
    if args.figure:
        figure(results, bw, args.figure)
    if args.json:
        meta = {
            "command": sys.argv,
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "device": str(device),
            "dtype": args.dtype,
            "cpu": cpu_model(),
            "load_start": start_load,
            "load_end": end_load,
            "malloc": malloc,
        }
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "bandwidth": bw, "results": results}, f, indent=1)


if __name__ == "__main__":
    main()

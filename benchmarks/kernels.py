"""Micro-benchmarks behind docs/performance.md's "What moved these figures" (prints its figures).

One thread by default, float32, on the ``scale.py`` Erdos-Renyi graph (mean degree 10, seed 0) of
``--n`` nodes (100,000: a million directed edges):

1. ``sin`` / ``cos``: nanoseconds per element of ``torch.sin`` on ``8 x 100,000`` values of
   magnitude about 1, ``1e3`` and ``1e5`` (a diverging loop's phase differences reach the last);
2. the cost's disagreement (``train.closed_loop.stage_disagreement``) on a ``(30, 1, N)``
   trajectory, ms per step, in chunks of ``2^24`` and of ``2^20`` edge terms
   (``train.closed_loop.STAGE_CHUNK``; the numbers
   are checked to be bitwise equal);
3. the controller's sparse product ``G^T a`` (``ph_policy.euler_step.BlockOps.out``'s CSR matrix, ``N x
   2N``, the blocks of the graph's communication pattern) with int64 and with int32 indices;
4. with ``--profile``: ``torch.profiler`` over the 30 steps of ``train.closed_loop.closed_loop_rollout``
   (the ``scale.py`` closed loop at ``B = 1``), the share of the time of each operation;
5. the plant's gather ``theta[..., src]`` of ``(B, N)`` phases at ``B = 1`` and ``B = 10``
   (``index_select`` into a new tensor, as the step with autograd does, and into a buffer
   allocated once, as ``kuramoto_env.second_order_euler.EdgeBuffers`` does without autograd), and one plant
   step (``kuramoto_env.second_order_euler.euler_forward``) with and without the buffers (checked to be
   bitwise equal), each the best of ``--repeats`` interleaved runs;
6. an evaluation rollout (``train.direct.rollout`` with ``record=True``, no autograd) of 60 steps at
   ``B = 10``: its time and how far the process's peak resident set rises (``scale.process_peak``),
   i.e. the memory of recording the trajectory;
7. the plant's edge differences ``theta[src] - theta[dst]`` and ``x[src] - x[dst]`` at ``B = 1``
   and ``B = 10``: four gathers and two subtractions into buffers allocated once
   (``kuramoto_env.second_order_euler.edge_differences``, as the plant's step without autograd) against one
   sparse product of the signed incidence matrix (``E x N`` CSR, ``+1`` at ``src``, ``-1`` at
   ``dst``, int32 indices) with the ``(N, 2B)`` columns of both signals (checked to be bitwise the
   same numbers), the best of ``--repeats`` interleaved runs: the alternative formulation of the
   gathers that keeps the numbers.

``--items`` picks some of them (``1 2 3 5 6 7``; 4 is ``--profile``).

    .venv/bin/python benchmarks/kernels.py
    .venv/bin/python benchmarks/kernels.py --n 10000 --profile
    .venv/bin/python benchmarks/kernels.py --items 6
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scale import cpu_model, erdos_renyi, load_average, process_peak  # noqa: E402

import train.closed_loop as rollout_module  # noqa: E402
from kuramoto_env import edge_list, new_generator  # noqa: E402
from ph_policy.euler_step import BlockOps  # noqa: E402
from train.config import get_preset  # noqa: E402
from train.direct import build_problem, make_policy  # noqa: E402
from train.direct import rollout as train_rollout  # noqa: E402


def best_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * min(times)


def trig(repeats: int) -> None:
    gen = torch.Generator().manual_seed(0)
    base = torch.randn(8, 100_000, generator=gen)
    print("\n1. torch.sin, float32, 800,000 elements (ns per element)")
    for scale in (1.0, 1e3, 1e5):
        z = base * scale
        ms = best_ms(lambda z=z: torch.sin(z), repeats)
        print(f"   magnitude {scale:>8g}: {1e6 * ms / z.numel():6.2f} ns")


def disagreement_chunks(edges, n: int, repeats: int) -> None:
    z = 0.3 * torch.randn(30, 1, n, generator=torch.Generator().manual_seed(1))
    print(f"\n2. the cost's disagreement on a (30, 1, {n:,}) trajectory, {edges.n_edges:,} edges")
    saved = rollout_module.STAGE_CHUNK
    reference = None
    try:
        for bits in (24, 20):
            rollout_module.STAGE_CHUNK = 1 << bits
            ms = best_ms(lambda: rollout_module.stage_disagreement(z, edges), repeats)
            value = rollout_module.stage_disagreement(z, edges)
            same = "" if reference is None else f", bitwise equal: {torch.equal(value, reference)}"
            reference = value if reference is None else reference
            print(f"   chunks of 2^{bits} edge terms: {ms / 30:7.2f} ms per step{same}")
    finally:
        rollout_module.STAGE_CHUNK = saved


def csr_indices(policy, repeats: int) -> None:
    s = policy.structure()
    ops = BlockOps(s.g, policy.row, policy.col, policy.n_agents)
    gt = ops.gt
    n = policy.n_agents
    a = torch.randn(gt.shape[1], 1, generator=torch.Generator().manual_seed(2))
    print(f"\n3. G^T a, CSR {gt.shape[0]:,} x {gt.shape[1]:,} with {gt.values().numel():,} entries")
    for dtype in (torch.int64, torch.int32):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            m = torch.sparse_csr_tensor(
                gt.crow_indices().to(dtype), gt.col_indices().to(dtype), gt.values(), gt.shape
            )
        ms = best_ms(lambda m=m: m @ a, repeats)
        print(f"   {str(dtype).split('.')[-1]} indices: {ms:7.3f} ms per product (N = {n:,})")


def reused_buffers(edges, n: int, repeats: int) -> None:
    from kuramoto_env.second_order_euler import EdgeBuffers, euler_forward

    print(
        f"\n5. edge terms into new tensors or into buffers allocated once, {edges.n_edges:,} edges"
    )
    gen = torch.Generator().manual_seed(3)
    for batch in (1, 10):
        theta, x, u = (0.3 * torch.randn(batch, n, generator=gen) for _ in range(3))
        buf = theta.new_empty(batch, edges.n_edges)
        work = EdgeBuffers()

        def step(w, theta=theta, x=x, u=u):
            return euler_forward(theta, x, u, edges.src, edges.dst, None, 0.02, 0.1, w)

        same = all(torch.equal(a, b) for a, b in zip(step(None)[:2], step(work)[:2], strict=True))
        cases = {
            "gather, new tensor": lambda theta=theta: theta.index_select(-1, edges.src),
            "gather, into buffer": lambda theta=theta, buf=buf: torch.index_select(
                theta, -1, edges.src, out=buf
            ),
            "plant step, new tensors": lambda: step(None),
            "plant step, EdgeBuffers": lambda work=work: step(work),
        }
        best = dict.fromkeys(cases, float("inf"))
        for _ in range(repeats):  # interleaved, so a slow spell of the machine hits all alike
            for name, fn in cases.items():
                best[name] = min(best[name], best_ms(fn, 1))
        for name, ms in best.items():
            print(f"   B = {batch:>2}, {name:<24} {ms:8.2f} ms")
        print(f"   B = {batch:>2}, plant step bitwise equal: {same}")


def incidence_product(edges, n: int, repeats: int) -> None:
    from kuramoto_env.second_order_euler import edge_differences

    print(f"\n7. edge differences: gathers or one incidence product, {edges.n_edges:,} edges")
    e = edges.n_edges
    cols = torch.stack([edges.src, edges.dst], 1)
    signs = torch.tensor([1.0, -1.0]).expand(e, 2)
    order = torch.argsort(cols, dim=1)  # CSR: the two entries of a row by column
    with warnings.catch_warnings():  # "sparse CSR support is in beta"
        warnings.simplefilter("ignore", UserWarning)
        incidence = torch.sparse_csr_tensor(
            torch.arange(0, 2 * e + 1, 2, dtype=torch.int32),
            cols.gather(1, order).reshape(-1).to(torch.int32),
            signs.gather(1, order).reshape(-1).contiguous(),
            (e, n),
        )
    gen = torch.Generator().manual_seed(4)
    for batch in (1, 10):
        theta, x = (0.3 * torch.randn(batch, n, generator=gen) for _ in range(2))
        bufs = [theta.new_empty(batch, e) for _ in range(3)]
        columns = torch.cat([theta, x]).T.contiguous()  # (N, 2B)

        def gathers(theta=theta, x=x, b=bufs):
            return edge_differences(theta, x, edges.src, edges.dst, b)

        def product(columns=columns):
            return incidence @ columns

        d_t, d_x = gathers()
        d = product()
        same = torch.equal(d_t.T, d[:, :batch]) and torch.equal(d_x.T, d[:, batch:])
        cases = {"gathers into buffers": gathers, "incidence product": product}
        best = dict.fromkeys(cases, float("inf"))
        for _ in range(repeats):
            for name, fn in cases.items():
                best[name] = min(best[name], best_ms(fn, 1))
        for name, ms in best.items():
            print(f"   B = {batch:>2}, {name:<24} {ms:8.2f} ms")
        print(f"   B = {batch:>2}, bitwise equal: {same}")


def _conditions(problem, batch: int):
    """``batch`` initial conditions of the problem's law, from a generator seeded 1."""
    net = problem.problem
    cond = net.draw_conditions((batch,), new_generator(1), problem.omega64)
    return cond.to(net.device, net.dtype)


def recorded_rollout(cfg, problem, policy) -> None:
    cond = _conditions(problem, 10)
    timing = {}

    def run():
        t = time.perf_counter()
        with torch.no_grad():
            ro = train_rollout(cfg, problem, policy, cond, n_steps=60, record=True)
        timing["s"], timing["cost"] = time.perf_counter() - t, float(ro.cost)

    peak = process_peak(run)
    rise = "n/a" if peak is None else f"{peak / 2**20:,.0f} MiB"
    print("\n6. recorded rollout, 60 steps, B = 10, no autograd (signals: 3 x 61 x 10 x N floats)")
    print(f"   {timing['s']:.2f} s, process peak rise {rise}, cost {timing['cost']:.9g}")


def profile(cfg, problem, policy) -> None:
    from torch.profiler import profile as torch_profile

    cond = _conditions(problem, 1)

    def run():
        with torch.no_grad():
            train_rollout(cfg, problem, policy, cond, n_steps=30)

    run()
    with torch_profile() as prof:
        run()
    events = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)
    total = sum(e.self_cpu_time_total for e in events)
    print(f"\n4. closed_loop_rollout, 30 steps, B = 1: {total / 30 / 1e3:.2f} ms per step profiled")
    for e in events[:10]:
        print(f"   {e.key:<28} {100 * e.self_cpu_time_total / total:5.1f} %  ({e.count} calls)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=100_000, help="nodes of the Erdos-Renyi graph")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--profile", action="store_true", help="also profile the closed loop")
    p.add_argument("--items", type=int, nargs="+", default=[1, 2, 3, 5, 6, 7], help="which to run")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    print("command: " + " ".join([os.path.basename(sys.executable), *sys.argv]))
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); CPU: {cpu_model()}")
    print(f"load average at start: {load_average()}")
    graph, _ = erdos_renyi(args.n, 10.0, 0)
    edges = edge_list(graph)
    items = set(args.items)
    if 1 in items:
        trig(args.repeats)
    if 2 in items:
        disagreement_chunks(edges, args.n, max(1, args.repeats // 2))
    cfg = get_preset("paper").replace(
        topology=graph, n_agents=args.n, max_steps=30, n_train=1, seed=0, coupling=0.02 * args.n
    )
    problem = build_problem(cfg, n_test=1)
    policy = make_policy(cfg, problem.comm_graph)
    if 3 in items:
        csr_indices(policy, args.repeats)
    if 5 in items:
        reused_buffers(edges, args.n, args.repeats)
    if 6 in items:
        recorded_rollout(cfg, problem, policy)
    if 7 in items:
        incidence_product(edges, args.n, args.repeats)
    if args.profile:
        profile(cfg, problem, policy)
    print(f"\nload average at end: {load_average()}")


if __name__ == "__main__":
    main()

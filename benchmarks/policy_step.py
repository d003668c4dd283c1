"""Time and peak memory of one pH ``dynamics`` call, one Euler and one discrete-gradient ``step``.

Usage::

    python benchmarks/policy_step.py [--sizes 64 1000 10000 100000] [--degree 10] [--batch 1]
        [--dtype float64] [--repeats 5] [--threads N] [--grad] [--compile]

For each ``N`` a sparse Erdos-Renyi communication graph of mean degree ``--degree`` is built
(``networkx.fast_gnp_random_graph``, seed 0) and a logcosh controller (bias on, seed 0). Printed
per ``N``: ``|E_c|`` (blocks of ``G``, self-loops included), the median wall time of ``dynamics``
(with the per-rollout ``structure()`` precomputed) and of ``structure()``, of one
``step(method="euler")``, and of one ``step(method="discrete_gradient")`` at ``dt = 0.1`` with its
Newton iteration count and its ratio to the Euler step, the time per edge, and the peak CPU memory
allocated during one call (``tracemalloc`` does not see torch's allocator, so memory is measured
with ``torch.profiler``'s ``profile_memory``: the peak of the running sum of allocations and
frees), and the number of tensor operations one call of each step makes from Python (``ops``,
counted with a ``TorchFunctionMode``: every torch function, tensor method and operator called, not
the kernels they run inside, nor attribute reads such as ``.shape``) with, for the
discrete-gradient step, how many of them wait for a value on the host (``syncs``: ``float``,
``bool``, ``int``, ``item``). Everything under ``torch.no_grad()``; with ``--grad``, the steps are
timed forward and backward instead (a scalar of ``(xi', u)`` differentiated with respect to ``xi``
and every parameter, the structure rebuilt each time as in training). The last column is one call
of the TorchRL module :class:`ph_policy.torchrl.PHPolicy` around the controller (its own step,
the discrete gradient, without autograd, as a collector calls it: observation and state read
from a ``TensorDict``, action and next state written).

With ``--compile`` the discrete-gradient step runs its Newton iterations as one compiled kernel
(:func:`ph_policy.compile_solver`); ``1st s`` is the first call of the step, which compiles it (or
loads it from inductor's on-disk cache) and is not part of the median; ``ops`` and ``syncs`` of
the discrete-gradient step are not counted then (the counting mode would run the kernel's
operations one by one).

The state and input are ``N(0, 0.3^2)``: the size of a trained controller's signals, for which
Newton takes 2-3 iterations (random parameters of a larger scale take more).
"""

from __future__ import annotations

import argparse
import statistics
import time

import networkx as nx
import torch
from tensordict import TensorDict
from torch.overrides import TorchFunctionMode
from torch.profiler import ProfilerActivity, profile

from ph_policy import PortHamiltonianController, compile_solver
from ph_policy.torchrl import PHPolicy


def peak_memory(fn) -> int:
    """Peak bytes allocated (net of frees) during ``fn()`` on the CPU, from torch.profiler."""
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        fn()
    events = sorted(
        (e for e in prof.events() if getattr(e, "self_cpu_memory_usage", 0)),
        key=lambda e: e.time_range.start,
    )
    running = peak = 0
    for e in events:  # self usage: nested ops are not counted twice
        running += e.self_cpu_memory_usage
        peak = max(peak, running)
    return peak


class _CallCount(TorchFunctionMode):
    """Counts the torch calls made from Python (module docstring), and the host reads among them."""

    SYNCS = ("__float__", "__bool__", "__int__", "item")

    def __init__(self):
        super().__init__()
        self.ops = self.syncs = 0

    def __torch_function__(self, func, types, args=(), kwargs=None):
        name = getattr(func, "__name__", "")
        if name != "__get__":  # attribute reads (.shape, .dtype, .grad) launch no operation
            self.ops += 1
            self.syncs += name in self.SYNCS
        return func(*args, **(kwargs or {}))


def call_count(fn) -> tuple[int, int]:
    """``(operations, host reads)`` of one call of ``fn`` (see :class:`_CallCount`)."""
    with _CallCount() as count:
        fn()
    return count.ops, count.syncs


def backward(ctrl, xi, y, method) -> None:
    """One step forward and backward, the structure rebuilt as in a training step."""
    x = xi.clone().requires_grad_(True)
    xi1, u = ctrl.step(x, y, 0.1, method=method, structure=ctrl.structure())
    ((xi1 * xi1).sum() + (u * u).sum()).backward()


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 1000, 10000, 100000])
    ap.add_argument("--degree", type=float, default=10.0)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--dtype", choices=["float32", "float64"], default="float64")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--grad", action="store_true", help="time forward + backward of the steps")
    ap.add_argument(
        "--compile", action="store_true", help="compiled Newton kernel (ph_policy.compile_solver)"
    )
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.compile:
        compile_solver(True)
    dtype = getattr(torch, args.dtype)
    print(
        f"torch {torch.__version__}, threads {torch.get_num_threads()}, {args.dtype}, "
        f"batch {args.batch}, mean degree {args.degree}, compiled solver {args.compile}"
    )
    head = (
        f"{'N':>7} {'|E_c|':>9} {'dyn ms':>8} {'ns/edge':>8} {'dyn MiB':>8} {'struct ms':>9} "
        f"{'Euler ms':>8} {'DG ms':>8} {'1st s':>6} {'iters':>5} {'DG/Eul':>6} {'ns/edge':>8} {'DG MiB':>7} "
        f"{'TorchRL ms':>10} {'Eul ops':>7} {'DG ops':>6} {'syncs':>5}"
    )
    print(head)
    for n in args.sizes:
        graph = nx.fast_gnp_random_graph(n, min(1.0, args.degree / (n - 1)), seed=0)
        ctrl = PortHamiltonianController(
            graph, hamiltonian_kwargs={"bias": True}, seed=0, dtype=dtype
        )
        gen = torch.Generator().manual_seed(0)
        xi = 0.3 * torch.randn(args.batch, n, ctrl.state_dim, generator=gen, dtype=dtype)
        y = 0.3 * torch.randn(args.batch, n, ctrl.input_dim, generator=gen, dtype=dtype)
        e = ctrl.n_edges
        with torch.no_grad():
            s = ctrl.structure()

            def dyn(ctrl=ctrl, xi=xi, y=y, s=s):
                return ctrl.dynamics(xi, y, s)

            def dg(ctrl=ctrl, xi=xi, y=y, s=s):
                return ctrl.step(xi, y, 0.1, method="discrete_gradient", structure=s)

            def euler(ctrl=ctrl, xi=xi, y=y, s=s):
                return ctrl.step(xi, y, 0.1, method="euler", structure=s)

            module = PHPolicy(ctrl, dt=0.1)
            obs = torch.cat([y, torch.zeros_like(y)], -1)
            td = TensorDict({"agents": {"observation": obs, "ph_state": xi}}, [args.batch])

            def collect(module=module, td=td):
                return module(td.clone(False))

            t0 = time.perf_counter()
            dg()  # the first call: compiles the kernel with --compile
            t_first = time.perf_counter() - t0
            t_dyn = median_time(dyn, args.repeats)
            t_struct = median_time(ctrl.structure, args.repeats)
            if args.grad:
                with torch.enable_grad():
                    t_eu = median_time(
                        lambda c=ctrl, a=xi, b=y: backward(c, a, b, "euler"), args.repeats
                    )
                    t_dg = median_time(
                        lambda c=ctrl, a=xi, b=y: backward(c, a, b, "discrete_gradient"),
                        max(1, args.repeats // 2),
                    )
            else:
                t_eu = median_time(euler, args.repeats)
                t_dg = median_time(dg, max(1, args.repeats // 2))
            iters = ctrl.step_info["iterations"]
            t_mod = median_time(collect, args.repeats)
            m_dyn = peak_memory(dyn)
            m_dg = peak_memory(dg)
            ops_eu, _ = call_count(euler)
            ops_dg, syncs_dg = call_count(dg)
            if args.compile:  # the counting mode runs the kernel's operations one by one
                ops_dg, syncs_dg = "-", "-"
        per_edge = 1e9 / (e * args.batch)
        print(
            f"{n:>7} {e:>9} {1e3 * t_dyn:>8.3f} {t_dyn * per_edge:>8.1f} {m_dyn / 2**20:>8.2f} "
            f"{1e3 * t_struct:>9.3f} {1e3 * t_eu:>8.3f} {1e3 * t_dg:>8.3f} {t_first:>6.2f} {iters:>5} "
            f"{t_dg / t_eu:>6.1f} {t_dg * per_edge:>8.1f} "
            f"{m_dg / 2**20:>7.2f} {1e3 * t_mod:>10.3f} {ops_eu:>7} {ops_dg:>6} {syncs_dg:>5}",
            flush=True,
        )


if __name__ == "__main__":
    main()

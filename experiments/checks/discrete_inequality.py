"""Table for docs/ph_policy.md: forward Euler vs the discrete-gradient step.

The discrete dissipation inequality is ``H(xi_{k+1}) - H(xi_k) <= dt (u_k^T y_k - eps |u_k|^2)``.

Usage::

    python -m experiments.checks.discrete_inequality

For each step ``dt`` and method, 20 random controllers (logcosh with bias, WS(16, 4, 0.3)
communication graph, parameters ``N(0, 1)``, seeds 0..19) and 32 random pairs ``(xi_k, y_k)`` each
(entries ``N(0, 3^2)``), float64: the fraction of the 640 samples that violate the inequality (by
more than ``1e-9 (1 + |H(xi_k)|)``) and the largest violation ``max(lhs - rhs)``. A controller
started at ``xi = 0`` with a random held ``y`` is also stepped 50 times with each method, and the
number of steps at which the inequality fails is printed.
"""

from __future__ import annotations

import networkx as nx
import torch

from ph_policy import PortHamiltonianController


def controller(seed: int) -> PortHamiltonianController:
    graph = nx.watts_strogatz_graph(16, 4, 0.3, seed=1)
    ctrl = PortHamiltonianController(
        graph, hamiltonian_kwargs={"bias": True}, seed=seed, dtype=torch.float64
    )
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in ctrl.parameters():
            p.copy_(torch.randn(p.shape, generator=gen, dtype=p.dtype))
    return ctrl


def balance(ctrl, xi, y, dt, method):
    xi1, u = ctrl.step(xi, y, dt, method=method)
    lhs = ctrl.hamiltonian(xi1) - ctrl.hamiltonian(xi)
    rhs = dt * ((u * y).sum((-1, -2)) - ctrl.epsilon * (u * u).sum((-1, -2)))
    return xi1, lhs - rhs, 1e-9 * (1 + ctrl.hamiltonian(xi).abs())


def main() -> None:
    dts = [0.01, 0.1, 0.5, 1.0]
    print("| dt | method | violated samples | max(lhs - rhs) | max DG residual |")
    print("|---:|---|---:|---:|---:|")
    ctrls = [controller(s) for s in range(20)]
    with torch.no_grad():
        for dt in dts:
            for method in ("euler", "discrete_gradient"):
                bad, total, worst, res = 0, 0, -float("inf"), 0.0
                for seed, ctrl in enumerate(ctrls):
                    gen = torch.Generator().manual_seed(100 + seed)
                    xi = 3 * torch.randn(32, 16, 2, generator=gen, dtype=torch.float64)
                    y = 3 * torch.randn(32, 16, 1, generator=gen, dtype=torch.float64)
                    _, gap, tol = balance(ctrl, xi, y, dt, method)
                    bad += int((gap > tol).sum())
                    total += gap.numel()
                    worst = max(worst, float(gap.max()))
                    if method == "discrete_gradient":
                        res = max(res, ctrl.step_info["max_residual"])
                res_s = f"{res:.1e}" if method == "discrete_gradient" else "-"
                print(f"| {dt} | {method} | {bad}/{total} | {worst:.3g} | {res_s} |")
        print()
        print("Trajectory from xi = 0, y held at a random value, 50 steps (controller seed 0):")
        print("| dt | euler: steps violating | discrete_gradient: steps violating |")
        print("|---:|---:|---:|")
        ctrl = ctrls[0]
        gen = torch.Generator().manual_seed(7)
        y = 3 * torch.randn(1, 16, 1, generator=gen, dtype=torch.float64)
        for dt in dts:
            counts = []
            for method in ("euler", "discrete_gradient"):
                xi, n_bad = ctrl.initial_state((1,)), 0
                for _ in range(50):
                    xi, gap, tol = balance(ctrl, xi, y, dt, method)
                    n_bad += int((gap > tol).sum())
                    if not torch.isfinite(xi).all():
                        break
                counts.append(n_bad)
            print(f"| {dt} | {counts[0]} | {counts[1]} |")


if __name__ == "__main__":
    main()

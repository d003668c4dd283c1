"""The L2 gain bound of Theorem 2, measured: worst empirical ``y -> u`` ratio over its bound.

Usage::

    python -m experiments.checks.l2_gain [--run DIR] [--agents 8] [--seeds 3] [--horizon 20] ...

For pH controllers on a Watts-Strogatz WS(N, 4, 0.3) communication graph (float64), the worst
ratio ``|u| / |y|`` found by :func:`ph_policy.l2_gain` (Adam on the input signal, several restarts,
from ``xi = 0``) over the seeds and input amplitudes is divided by Theorem 2's bound
(:func:`ph_policy.theorem2_bound`: ``1 / epsilon``, enlarged only by the storage released from
``xi = 0`` when the Hamiltonian has a bias). Cases: the constructor's random initialisation, the same
with every parameter scaled by 10, a trained controller (``--run DIR``: ``DIR/policy.pt``), and each
of these with every parameter perturbed by ``N(0, sigma^2)`` noise relative to its size. Methods: the
discrete-gradient step with the given ``dt`` (certified for every ``dt``) and forward Euler with
the same ``dt`` and with ``dt_E = min(dt, 0.05 / rho)``, ``rho`` the spectral radius of the
controller's Jacobian at ``0`` (Euler keeps the bound only approximately, for small steps; at a
large ``dt * rho`` it may exceed it or blow up, which is no bug). A ratio above ``1 + tol`` is
flagged; the verdict counts the discrete-gradient step and Euler with the small step. With the small
step the signal spans only ``T dt_E`` in time, so those ratios are far from the bound.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import networkx as nx
import torch

from ph_policy import PortHamiltonianController, l2_gain, load_policy, stiffness, theorem2_bound


def perturbed(ctrl: PortHamiltonianController, sigma: float, seed: int):
    gen = torch.Generator().manual_seed(10_000 + seed)
    out = PortHamiltonianController(
        **{**_args(ctrl), "seed": ctrl.constructor_args()["seed"]}, dtype=torch.float64
    )
    out.load_state_dict(ctrl.state_dict())
    with torch.no_grad():
        for p in out.parameters():
            noise = torch.randn(p.shape, generator=gen, dtype=p.dtype)
            p.add_(sigma * noise * p.abs().mean().clamp_min(1e-3))
    return out


def _args(ctrl: PortHamiltonianController) -> dict:
    from ph_policy.controller import graph_from_record

    args = ctrl.constructor_args()
    args.pop("dtype")
    args.pop("seed")
    args["adjacency"] = graph_from_record(args["adjacency"])
    return args


def cases(args, epsilon: float, seed: int):
    graph = nx.watts_strogatz_graph(args.agents, 4, 0.3, seed=1)
    base = PortHamiltonianController(graph, epsilon=epsilon, seed=seed, dtype=torch.float64)
    scaled = perturbed(base, 0.0, seed)
    with torch.no_grad():
        for p in scaled.parameters():
            p.mul_(10.0)
    out = {"random init": base, "params x10": scaled}
    if args.run is not None:
        trained = load_policy(Path(args.run) / "policy.pt").double()
        if trained.epsilon == epsilon:
            out["trained"] = trained
    for name in list(out):
        out[f"{name}, perturbed"] = perturbed(out[name], args.sigma, seed)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", default=None, help="a run folder holding policy.pt")
    parser.add_argument("--agents", type=int, default=8)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--epsilons", type=float, nargs="+", default=[0.05, 0.85])
    parser.add_argument("--amplitudes", type=float, nargs="+", default=[0.3, 3.0])
    parser.add_argument("--horizon", type=int, default=20, help="periods T of the input signal")
    parser.add_argument("--dt", type=float, default=0.1)
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--restarts", type=int, default=2)
    parser.add_argument("--sigma", type=float, default=0.3, help="relative perturbation")
    parser.add_argument("--tol", type=float, default=1e-3, help="tolerance on ratio / bound")
    args = parser.parse_args()
    torch.set_num_threads(1)
    epsilons = list(args.epsilons)
    if args.run is not None:
        eps_run = load_policy(Path(args.run) / "policy.pt").epsilon
        if eps_run not in epsilons:
            epsilons.append(eps_run)
    print(
        f"WS({args.agents}, 4, 0.3), T = {args.horizon}, dt = {args.dt}, seeds 0..{args.seeds - 1}, "
        f"amplitudes {args.amplitudes}, {args.restarts} restarts x {args.iterations} Adam steps"
    )
    header = f"{'controller':<26} {'eps':>5} {'method':<20} {'worst ratio/bound':>18} {'dt*rho':>9}"
    print(header)
    print("-" * len(header))
    worst_all, flagged = 0.0, []
    rows: dict[tuple, list] = {}
    for epsilon in epsilons:
        for seed in range(args.seeds):
            for name, ctrl in cases(args, epsilon, seed).items():
                for p in ctrl.parameters():
                    p.requires_grad_(False)
                rho = stiffness(ctrl)
                small = min(args.dt, 0.05 / max(rho, 1e-12))
                for label, method, dt in (
                    ("discrete_gradient", "discrete_gradient", args.dt),
                    ("euler", "euler", args.dt),
                    ("euler, dt*rho<=0.05", "euler", small),
                ):
                    for amp in args.amplitudes:
                        est = l2_gain(
                            ctrl,
                            args.horizon,
                            dt,
                            amplitude=amp,
                            method=method,
                            restarts=args.restarts,
                            iterations=args.iterations,
                            seed=seed,
                        )
                        bound = theorem2_bound(ctrl.epsilon, amp, est.storage_drop)
                        key = (name, epsilon, label)
                        row = rows.setdefault(key, [0.0, 0.0])
                        row[0] = max(row[0], est.ratio / bound)
                        row[1] = max(row[1], dt * rho)
    for (name, epsilon, label), (ratio, dt_rho) in rows.items():
        mark = "  EXCEEDS" if ratio > 1 + args.tol else ""
        print(f"{name:<26} {epsilon:>5.2f} {label:<20} {ratio:>18.4g} {dt_rho:>9.2e}{mark}")
        if label != "euler":  # the certified step and Euler with a small step
            worst_all = max(worst_all, ratio)
            if mark:
                flagged.append((name, epsilon, label, ratio))
    print(f"worst ratio / bound (discrete gradient, Euler with dt*rho <= 0.05): {worst_all:.4f}")
    print(f"of these, exceeding 1 + {args.tol:g}: {flagged if flagged else 'none'}")
    print("(plain Euler at the given dt is not certified: Theorem 2 is a continuous-time result)")


if __name__ == "__main__":
    main()

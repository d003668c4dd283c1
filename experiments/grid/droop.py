"""Frequency after a loss of generation or a load step on a grid: no control against droop.

The swing plant of ``kuramoto_env`` on a Kron-reduced grid (``docs/grids.md``), at rest at its
operating point, receives at ``t = 0`` a step in the injections ``P``:

- ``trip``: machine ``--machine`` loses its mechanical power ``P_g,i`` (the machine stays connected
  electrically, with its inertia; a real trip would also take it out of the reduced network);
- ``load``: a load of ``--load`` p.u. (100 MW each on the 100 MVA base) appears at machine
  ``--machine``'s bus.

Each controller is droop ``u_i = -k_i theta_i'`` with ``k_i = kappa S_i / (2 pi f_0 S_base)``
(``kappa = 1 / R``, ``R`` the droop in p.u. of the machine's rating ``S_i``; ``kappa = 0``: no
control). The script prints, per ``kappa``: the frequency nadir (the most negative deviation of
the inertia-weighted mean frequency, and of any machine, in Hz), the deviation at the end, the
largest rate of change of the mean frequency (Hz/s), ``int |theta'|^2 dt`` ((rad/s)^2 s) and the
effort ``int |u|^2 dt`` (p.u.^2 s). RK4 at ``--dt``. Figures only, no assertion. The droop acts
at once (no governor or turbine lag), so the mean frequency falls monotonically to its steady state
``sum dP / (sum D + sum k)``: its nadir is that steady state; the machines' own swings go below it.

    python -m experiments.grid.droop                       # case39, loss of machine 8 (830 MW, bus 37)
    python -m experiments.grid.droop --event load --load 5 --machine 3
    python -m experiments.grid.droop --machine-data published   # case39's published H and x'_d
"""

from __future__ import annotations

import argparse
import math

import torch

from kuramoto_env import KuramotoConfig, KuramotoProblem
from kuramoto_env.choices import MACHINE_DATA
from ph_policy import Droop
from train.closed_loop import closed_loop_rollout


def simulate(net: KuramotoProblem, kappa: float, delta_p: torch.Tensor, dt: float, horizon: float):
    """The response to the step ``delta_p`` (held from ``t = 0``) from the operating point."""
    grid = net.grid
    m = net.inertia
    theta = net.theta_star
    plant = net.plant(torch.tensor(grid.power, dtype=torch.float64), 1.0)
    steps = round(horizon / dt)
    ro = closed_loop_rollout(
        Droop.from_kappa(grid, kappa),
        plant,
        theta,
        torch.zeros_like(theta),
        dt,
        steps,
        w=delta_p,
        cost_on="deviation",
        record=True,
    )
    to_hz = 1.0 / (2 * math.pi)
    x = ro.x  # (steps + 1, N)
    mean = (m * x).sum(-1) / m.sum()
    sq = (x * x).sum(-1)
    return {
        "nadir_mean_hz": float(mean.min()) * to_hz,
        "nadir_any_hz": min(0.0, float(x.min())) * to_hz,
        "final_mean_hz": float(mean[-1]) * to_hz,
        "rocof_hz_s": float(mean.diff().abs().max()) / dt * to_hz,
        # trapezoidal integral of |theta'|^2; |u|^2 is piecewise constant (rectangles)
        "cost": float(0.5 * dt * (sq[:-1] + sq[1:]).sum()),
        "effort": float(ro.energy),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--grid", default="case39", choices=["case9", "case39", "case118"])
    parser.add_argument("--event", default="trip", choices=["trip", "load"])
    parser.add_argument("--machine", type=int, default=8, help="node index (0-based) of the event")
    parser.add_argument("--load", type=float, default=5.0, help="load step in p.u. (event load)")
    parser.add_argument("--kappa", type=float, nargs="+", default=[0.0, 5.0, 10.0, 20.0, 50.0])
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--horizon", type=float, default=20.0)
    parser.add_argument(
        "--machine-data",
        default="uniform",
        choices=MACHINE_DATA,
        help="machine H and x'_d: the documented defaults or the case's published data (case39)",
    )
    args = parser.parse_args()

    net = KuramotoProblem(
        KuramotoConfig(
            plant="swing",
            grid=args.grid,
            grid_params={"machine_data": args.machine_data},
            cost_on="deviation",
            integrator="rk4",
            dt=args.dt,
            dtype="float64",
        )
    )
    grid = net.grid
    if not 0 <= args.machine < grid.n_nodes:
        parser.error(f"--machine must be in [0, {grid.n_nodes - 1}] for {args.grid}")
    delta = torch.zeros(grid.n_nodes, dtype=torch.float64)
    if args.event == "trip":
        delta[args.machine] = -float(grid.machine_power[args.machine])
        what = (
            f"loss of machine {args.machine}'s {grid.machine_power[args.machine] * grid.base_mva:.0f} MW "
            f"(bus {grid.gen_bus[args.machine]})"
        )
    else:
        delta[args.machine] = -args.load
        what = (
            f"load step of {args.load * grid.base_mva:.0f} MW at bus {grid.gen_bus[args.machine]}"
        )
    total_d = float(grid.damping.sum())
    print(
        f"{args.grid}: {grid.n_nodes} machines, {what}; RK4 dt = {args.dt} s, T = {args.horizon} s; "
        + (
            f"default H = {grid.params['inertia_h']} s, d = {grid.params['damping_d']} p.u."
            if args.machine_data == "uniform"
            else f"published H and x'_d, d = {grid.params['damping_d']} p.u."
        )
    )
    print(
        "kappa (1/R) | nadir mean (Hz) | nadir any (Hz) | final mean (Hz) | max RoCoF (Hz/s) | "
        "int |theta'|^2 dt | int |u|^2 dt | steady state -dP/(2 pi (sum D + sum k)) (Hz)"
    )
    for kappa in args.kappa:
        r = simulate(net, kappa, delta, args.dt, args.horizon)
        total_k = kappa * float(grid.rating_mva.sum()) / (2 * math.pi * grid.f_hz * grid.base_mva)
        steady = float(delta.sum()) / (total_d + total_k) / (2 * math.pi)
        print(
            f"{kappa:11g} | {r['nadir_mean_hz']:15.4f} | {r['nadir_any_hz']:14.4f} | "
            f"{r['final_mean_hz']:15.4f} | {r['rocof_hz_s']:16.4f} | {r['cost']:17.4g} | "
            f"{r['effort']:12.4g} | {steady:.4f}"
        )


if __name__ == "__main__":
    main()

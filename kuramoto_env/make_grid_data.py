"""Regenerate or check the bundled reductions of the grid cases (needs pandapower).

``python -m kuramoto_env.make_grid_data`` runs pandapower's power flow and the reduction of
:mod:`kuramoto_env.power_grid` for every case of ``GRID_CASES`` (and the published-machine
variants) and writes the package data file ``kuramoto_env/data/grids.npz``; ``--check`` writes
nothing: it compares the bundled data with a fresh reduction, prints the largest difference of
each quantity and a verdict against the tolerance (relative, ``--rtol``), and exits with status 1
if some quantity differs by more.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from .power_grid import BUNDLED_FILE, GRID_CASES, load_grid, write_bundled

CHECKED = ("coupling", "conductance", "theta_star", "power", "inertia", "damping", "emf")
"""The quantities ``--check`` compares."""


def main(argv: list[str] | None = None) -> int:
    """Command line: write (default) or ``--check`` the bundled reductions."""
    parser = argparse.ArgumentParser(
        prog="python -m kuramoto_env.make_grid_data", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--check", action="store_true", help="compare only, write nothing")
    parser.add_argument(
        "--rtol", type=float, default=1e-10, help="tolerance of --check, relative (default 1e-10)"
    )
    args = parser.parse_args(argv)
    if not args.check:
        path = os.path.join(os.path.dirname(os.path.abspath(__file__)), BUNDLED_FILE)
        write_bundled(path)
        print(f"wrote {path}")
    worst = 0.0
    for case in GRID_CASES:
        fresh = load_grid(case, source="pandapower")
        print(f"{case}: {fresh.n_nodes} machines, {fresh.graph().number_of_edges()} couplings")
        if args.check:
            bundled = load_grid(case, source="bundled")
            for key in CHECKED:
                a, b = getattr(fresh, key), getattr(bundled, key)
                diff = float(np.abs(a - b).max())
                rel = diff / max(float(np.abs(a).max()), 1e-300)
                worst = max(worst, rel)
                print(f"  {key}: max |fresh - bundled| = {diff:.3g} ({rel:.3g} relative)")
    if args.check:
        ok = worst <= args.rtol
        verdict = "agree" if ok else "DIFFER"
        print(f"bundled and fresh reductions {verdict}: largest relative difference {worst:.3g}, "
              f"tolerance {args.rtol:g}")  # fmt: skip
        return 0 if ok else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

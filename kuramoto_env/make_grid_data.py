"""Regenerate ``kuramoto_env/_grid_data.py``, the bundled reductions of the grid cases (pandapower).

``python -m kuramoto_env.make_grid_data`` runs pandapower's power flow and the reduction of
:mod:`kuramoto_env.power_grid` for every case of ``GRID_CASES`` at the default ``xd_prime``, writes
the module and prints each model's summary; ``--check`` only compares the bundled data with a fresh
reduction and prints the largest differences.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from .power_grid import GRID_CASES, load_grid, write_bundled


def main(argv: list[str] | None = None) -> None:
    """Command line: write (default) or ``--check`` the bundled reductions."""
    parser = argparse.ArgumentParser(
        prog="python -m kuramoto_env.make_grid_data", description=__doc__
    )
    parser.add_argument("--check", action="store_true", help="compare only, write nothing")
    args = parser.parse_args(argv)
    if not args.check:
        path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_grid_data.py")
        write_bundled(path)
        print(f"wrote {path} (run ruff format on it)")
    for case in GRID_CASES:
        fresh = load_grid(case, source="pandapower")
        print(fresh.summary())
        if args.check:
            bundled = load_grid(case, source="bundled")
            for key in ("coupling", "theta_star", "power", "inertia", "emf"):
                diff = np.abs(getattr(fresh, key) - getattr(bundled, key)).max()
                print(f"  {key}: max |fresh - bundled| = {diff:.3g}")


if __name__ == "__main__":
    main()

"""Constant-gain references for a preset (prints figures; not a test).

Every node applies the same plant gain ``u`` at every step (:class:`train.figures.ConstantGain`),
through the direct trainer's rollout on the preset's problem: the training cost of eq. (opt_prob)
on the training conditions, and held-out r(T) mean / min and r(hold T) on all held-out conditions.
These are the constant-gain figures quoted in docs/results.md.

Usage::

    .venv/bin/python benchmarks/constant_gain.py --topology watts_strogatz --gains 20 50 100 150
    .venv/bin/python benchmarks/constant_gain.py --topology square_lattice --gains 10 20 30 50
    .venv/bin/python benchmarks/constant_gain.py --plant first_order --gains 0
"""

from __future__ import annotations

import argparse
import dataclasses

import torch

from kuramoto_env.physics import order_parameter
from train.config import get_preset
from train.direct import build_problem, rollout
from train.figures import ConstantGain


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="benchmark")
    p.add_argument("--topology", default="watts_strogatz")
    p.add_argument("--plant", default="second_order")
    p.add_argument("--gains", type=float, nargs="+", default=[20.0, 50.0, 100.0])
    a = p.parse_args()
    torch.set_num_threads(1)
    cfg = dataclasses.replace(get_preset(a.preset), topology=a.topology, plant=a.plant)
    problem = build_problem(cfg)
    n = cfg.n_steps
    for gain in a.gains:
        policy = ConstantGain(cfg.n_agents, gain=gain)
        with torch.no_grad():
            train = rollout(cfg, problem, policy, problem.train_theta0, problem.train_x0)
            test = rollout(
                cfg,
                problem,
                policy,
                problem.test_theta0,
                problem.test_x0,
                n * cfg.hold_factor,
                record=True,
            )
        r = order_parameter(test.x if cfg.cost_on == "frequencies" else test.theta)
        print(
            f"{a.topology} {a.plant} u = {gain:g}: training cost {float(train.cost):.4g}, "
            f"held-out r(T) mean {float(r[n].mean()):.5f} min {float(r[n].min()):.5f}, "
            f"r({cfg.hold_factor}T) mean {float(r[-1].mean()):.5f}"
        )


if __name__ == "__main__":
    main()

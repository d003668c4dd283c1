"""Constant-gain references for a preset (prints figures; not a test).

Every node applies the same plant gain ``u`` at every step (:class:`ph_policy.ConstantGain`),
through the direct trainer's rollout on the preset's problem: the training cost of eq. (opt_prob)
on the training conditions, and held-out r(T) mean / min and r(hold T) on all held-out conditions
(r on the preset's cost signal, ``env.cost_on``). The constant-gain references quoted in
docs/rl.md; the benchmark of docs/results.md chooses its own on validation (:mod:`experiments.study`).

Usage::

    python -m experiments.checks.constant_gain --topology watts_strogatz --gains 20 50 100 150
    python -m experiments.checks.constant_gain --topology square_lattice --gains 10 20 30 50
    python -m experiments.checks.constant_gain --plant first_order --gains 0
    python -m experiments.checks.constant_gain --preset paper_multi --topology square_lattice \
        --gains 10 --ph-bias 50 300

``--ph-bias B ...`` also realises each gain with the preset's pH controller itself (epsilon and
alpha bound of the preset, no learned amplitude): decoupled agents (``G`` nonzero only on the
self-blocks, ``-1`` on the first state), ``K_i = gain * I``, ``b_i = (B, 0)``, ``A = 0``,
``Lambda ~ 0``. Its output is ``-gain tanh(z)`` with ``z = K xi + b`` falling at about ``alpha
gain^2`` per time unit, so it holds the gain for about ``B / (alpha gain^2)`` time units: a
parameter point of the pH class that does what the constant gain does, if the bias is large.
``--n-agents`` and ``--n-test`` shrink the problem (a quick check).
"""

from __future__ import annotations

import argparse

import torch

from kuramoto_env.physics import order_parameter
from ph_policy import ConstantGain
from train.config import get_preset
from train.direct import build_problem, make_policy, rollout


def ph_constant_gain(cfg, problem, gain: float, bias: float):
    """The preset's pH controller with parameters set to hold the plant gain ``gain`` (docstring)."""
    policy = make_policy(cfg.replace(policy="ph", amplitude=0.0, bias=True), problem.comm_graph)
    with torch.no_grad():
        policy.G.zero_()
        policy.G[policy.row == policy.col, 0, 0] = -1.0  # plant gain = -u = gain * tanh(z)
        policy.A.zero_()
        policy.d.fill_(-30.0)  # Lambda = exp(d) ~ 0
        policy.H.K.copy_(gain * torch.eye(cfg.state_dim).expand_as(policy.H.K))
        policy.H.b.zero_()
        policy.H.b[:, 0] = bias
    return policy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="benchmark")
    p.add_argument("--topology", default="watts_strogatz")
    p.add_argument("--plant", default="second_order")
    p.add_argument("--gains", type=float, nargs="+", default=[20.0, 50.0, 100.0])
    p.add_argument("--ph-bias", type=float, nargs="*", default=[], metavar="B")
    p.add_argument("--n-agents", type=int, default=None, help="default: the preset's")
    p.add_argument("--n-test", type=int, default=None, help="default: the preset's")
    a = p.parse_args()
    torch.set_num_threads(1)
    changes = {"topology": a.topology, "plant": a.plant}
    if a.n_agents is not None:
        changes["n_agents"] = a.n_agents
    if a.n_test is not None:
        changes["n_test"] = a.n_test
    cfg = get_preset(a.preset).replace(**changes)
    problem = build_problem(cfg)
    n = cfg.n_steps
    policies = [(f"u = {g:g}", ConstantGain(cfg.env.n_agents, gain=g)) for g in a.gains]
    for gain in a.gains:
        for bias in a.ph_bias:
            policies.append(
                (f"pH, gain {gain:g}, bias {bias:g}", ph_constant_gain(cfg, problem, gain, bias))
            )
    for name, policy in policies:
        with torch.no_grad():
            train = rollout(cfg, problem, policy, problem.train)
            test = rollout(cfg, problem, policy, problem.test, n * cfg.hold_factor, record=True)
        r = order_parameter(test.x if cfg.env.cost_on == "frequency" else test.theta)
        print(
            f"{cfg.env.topology} {cfg.env.plant} {name}: training cost {float(train.cost):.4g}, "
            f"held-out r(T) mean {float(r[n].mean()):.5f} min {float(r[n].min()):.5f}, "
            f"r({cfg.hold_factor}T) mean {float(r[-1].mean()):.5f} (r on the {cfg.env.cost_on})"
        )


if __name__ == "__main__":
    main()

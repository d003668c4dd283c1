"""The figures the library draws itself: the demo's and ``eval.png`` (``python -m train eval``).

:func:`r_band` draws ``r(t)`` over a set of conditions as a band (min-max and 10-90 %) with its
mean; :func:`trajectories` simulates a policy from a split of its run's problem; :func:`demo`
trains the ``demo`` preset and draws its closed loop against the uncontrolled network.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import Tensor, nn

from kuramoto_env.physics import order_parameter
from ph_policy import ConstantGain

from .config import TrainConfig, get_preset
from .direct import load_run, rollout, train
from .runio import METRICS_FILE

__all__ = ["pyplot", "r_band", "trajectories", "demo"]


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend (files only, no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def r_band(ax, t: Tensor, r: Tensor, colour, label: str) -> None:
    """``r (n + 1, S)`` against ``t``: the min-max and 10-90 % bands over ``S`` and the mean."""
    lo, hi = r.min(1).values, r.max(1).values
    q10, q90 = torch.quantile(r, 0.1, dim=1), torch.quantile(r, 0.9, dim=1)
    ax.fill_between(t, lo, hi, color=colour, alpha=0.15, lw=0, label=f"{label} (min-max)")
    ax.fill_between(t, q10, q90, color=colour, alpha=0.3, lw=0, label=f"{label} (10-90 %)")
    ax.plot(t, r.mean(1), color=colour, lw=1.2, ls="--", label=f"{label} (mean)")


@torch.no_grad()
def trajectories(
    cfg: TrainConfig, data, policy: nn.Module, which: str = "test"
) -> dict[str, Tensor]:
    """``t``, ``r(t)`` and the gains ``u(t)`` over ``[0, hold_factor T]`` from a split of ``data``.

    Returns ``t`` ``(n + 1,)``, ``r`` ``(n + 1, S)`` (on the cost variable) and ``u`` ``(n, S, N)``.
    """
    cond = data.test if which == "test" else data.train
    n = cfg.n_steps * cfg.hold_factor
    ro = rollout(cfg, data, policy, cond, n_steps=n, record=True)
    assert ro.u is not None  # recorded
    z = ro.theta if cfg.env.cost_on == "phase" else ro.x
    t = cfg.env.dt * torch.arange(n + 1, dtype=torch.float64)
    return {"t": t, "r": order_parameter(z).double().cpu(), "u": ro.u.double().cpu()}


def demo(out: str | os.PathLike, progress: bool = True) -> Path:
    """Train the ``demo`` preset into ``out`` (resuming if interrupted) and write ``out/demo.png``.

    The ``demo`` preset: the paper's setting on a 16-node Watts-Strogatz network, 8 training
    conditions, 300 epochs.
    """
    out = Path(out)
    if not (out / METRICS_FILE).exists():
        train(get_preset("demo"), out=out, resume=(out / "config.json").exists(), progress=progress)
    run = load_run(out)
    cfg, data, policy, metrics = run.config, run.data, run.policy, run.metrics
    assert metrics is not None  # the finished run above wrote them
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    te = trajectories(cfg, data, policy, "test")
    tr = trajectories(cfg, data, policy, "train")
    unc = trajectories(cfg, data, ConstantGain(cfg.env.n_agents, 1.0), "test")
    r_band(ax, unc["t"], unc["r"], "tab:grey", "uncontrolled, u = 1")
    r_band(ax, te["t"], te["r"], "tab:red", f"controlled, held-out ({cfg.n_test})")
    ax.plot(tr["t"], tr["r"], color="tab:red", lw=0.8)
    ax.plot([], [], color="tab:red", lw=0.8, label=f"controlled, training ({cfg.n_train})")
    ax.axvline(cfg.horizon, color="k", lw=0.6, ls=":")
    ax.set_xlabel("t")
    ax.set_ylabel("r(t) on the frequencies")
    ax.set_title(
        f"Demo: pH controller, N = {cfg.env.n_agents} Watts-Strogatz, {cfg.epochs} epochs "
        f"({metrics['train_seconds']:.0f} s); held-out r(T) = {metrics['r_final_test_mean']:.5f}",
        fontsize=9,
    )
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path = out / "demo.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path

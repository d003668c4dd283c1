"""Re-simulate a saved run on chosen initial conditions: ``python -m train eval --run DIR``.

Works for every run folder of the trainers (direct and RL): the policy comes from ``policy.pt``
(:func:`ph_policy.load_policy`), the network from ``config.json`` / ``env.json``. The closed loop is
the direct trainer's rollout (:func:`train.direct.rollout`), the same that every front-end of
:mod:`kuramoto_env` reproduces step for step; ``r`` is reported on the phases and on the
frequencies.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

import ph_policy
from kuramoto_env.physics import order_parameter

from .closed_loop import trajectory_cost
from .config import RLConfig, TrainConfig, config_from_json
from .direct import build_problem, finite_mean, references, rollout
from .runio import (
    CONFIG_FILE,
    METRICS_FILE,
    POLICY_FILE,
    check_writable,
    load_checkpoint,
    read_json,
    write_json,
)

__all__ = ["load_policy_and_config", "simulate", "evaluate_run", "run_status"]


def load_policy_and_config(run: str | os.PathLike) -> tuple[TrainConfig, torch.nn.Module]:
    """The direct-trainer view of a run's configuration and its trained policy."""
    path = Path(run) / CONFIG_FILE
    cfg = config_from_json(read_json(path), source=str(path))
    tcfg = cfg.direct_config() if isinstance(cfg, RLConfig) else cfg
    policy = ph_policy.load_policy(Path(run) / POLICY_FILE, map_location=tcfg.env.device)
    return tcfg, policy


@torch.no_grad()
def simulate(
    cfg: TrainConfig,
    policy: torch.nn.Module,
    n_test: int | None = None,
    test_seed: int | None = None,
    hold_factor: int | None = None,
) -> dict:
    """The closed loop from held-out conditions, over ``n = hold_factor * max_steps`` steps.

    Returns ``t (n+1,)``, ``r_phase`` and ``r_frequency`` ``(n+1, S)``, ``u (n, S, N)`` and the
    held-out cost ``cost`` (``J`` over ``[0, T]``, mean over the conditions).
    """
    hold = cfg.hold_factor if hold_factor is None else hold_factor
    if hold < 1:
        raise ValueError(f"--hold-factor must be >= 1, got {hold}")
    if n_test is not None and n_test < 1:
        raise ValueError(f"--n-test must be >= 1, got {n_test}")
    data = build_problem(cfg, n_test=n_test, test_seed=test_seed)
    return _simulate(cfg, data, policy, hold)


def _simulate(cfg: TrainConfig, data, policy: torch.nn.Module, hold: int) -> dict:
    n = cfg.n_steps * hold
    ro = rollout(cfg, data, policy, data.test, n, record=True)
    assert ro.u is not None  # recorded
    cost = trajectory_cost(
        ro.theta, ro.x, ro.u, data.edges, cfg.env.cost_on, cfg.env.beta, cfg.n_steps
    )[0]
    return {
        "t": cfg.env.dt * torch.arange(n + 1, dtype=torch.float64),
        "r_phase": order_parameter(ro.theta).double().cpu(),
        "r_frequency": order_parameter(ro.x).double().cpu(),
        "u": ro.u.double().cpu(),
        "cost": finite_mean(cost),
    }


def run_status(run: str | os.PathLike) -> str:
    """Which policy a run folder holds: the end of a finished run, or the checkpoint's epoch."""
    run = Path(run)
    if (run / METRICS_FILE).exists():
        return "the finished run's policy"
    ckpt = load_checkpoint(run)
    if ckpt is None:
        return "an unfinished run's policy (no checkpoint)"
    unit = "batch" if "history" in ckpt else "epoch"
    return f"the policy of {unit} {ckpt['epoch']} (the run is unfinished: its last checkpoint)"


def evaluate_run(
    run: str | os.PathLike,
    out: str | os.PathLike | None = None,
    n_test: int | None = None,
    test_seed: int | None = None,
    hold_factor: int | None = None,
) -> list[Path]:
    """Re-simulate the run in ``run``; write ``eval.json`` and ``eval.png``, return their paths.

    ``eval.json``: the held-out cost ``J`` and r on both signals at ``T`` and at the end (mean,
    min), the control energy, beside the zero gain's and the best constant gain's (on a grid:
    droop's; :func:`train.direct.references`) on the same conditions; which policy was evaluated
    (``status``); ``eval.png``: the ``r(t)`` bands with the references' means.
    """
    out = Path(run) if out is None else Path(out)
    check_writable(out)  # before any work: a folder we can write
    cfg, policy = load_policy_and_config(run)
    hold = cfg.hold_factor if hold_factor is None else hold_factor
    sim = simulate(cfg, policy, n_test, test_seed, hold_factor)
    data = build_problem(cfg, n_test=n_test, test_seed=test_seed)
    refs = references(cfg, data)
    ref_policy = _reference_policy(cfg, data, refs)
    curves = {
        "zero gain": _simulate(cfg, data, ph_policy.ZeroGain(cfg.env.n_agents), hold),
        refs["reference"]: _simulate(cfg, data, ref_policy, hold),
    }
    k = cfg.n_steps
    u_T = sim["u"][:k]
    metrics = {
        "run": str(run),
        "status": run_status(run),
        "n_test": int(sim["r_phase"].shape[1]),
        "test_seed": cfg.resolved_test_seed(cfg.env) if test_seed is None else test_seed,
        "horizon": cfg.horizon,
        "hold_time": float(sim["t"][-1]),
        "test_cost": sim["cost"],
        "control_energy": float((cfg.env.dt * (u_T * u_T).sum(-1).sum(0)).mean()),
        **refs,
    }
    signal = "phase" if cfg.env.cost_on == "phase" else "frequency"
    metrics["r_final_test_mean"] = float(sim[f"r_{signal}"][k].mean())
    for sig in ("phase", "frequency"):
        r = sim[f"r_{sig}"]
        metrics |= {
            f"r_{sig}_final_mean": float(r[k].mean()),
            f"r_{sig}_final_min": float(r[k].min()),
            f"r_{sig}_hold_mean": float(r[-1].mean()),
            f"r_{sig}_hold_min": float(r[-1].min()),
        }
    json_path = out / "eval.json"
    write_json(json_path, metrics)
    png_path = out / "eval.png"
    title = f"{cfg.policy} on {cfg.env.topology}, N = {cfg.env.n_agents}"
    _figure(sim, curves, cfg, png_path, title=title)
    return [json_path, png_path]


def _reference_policy(cfg: TrainConfig, data, refs: dict) -> torch.nn.Module:
    value = float(refs["reference_value"])
    if data.problem.grid is not None:
        return ph_policy.Droop.from_kappa(data.problem.grid, value)
    return ph_policy.ConstantGain(cfg.env.n_agents, value)


def _figure(sim: dict, curves: dict, cfg: TrainConfig, path: Path, title: str) -> None:
    from .figures import pyplot, r_band

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharex=True)
    for ax, signal, label in zip(
        axes, ("phase", "frequency"), ("phases", "frequencies"), strict=True
    ):
        r_band(ax, sim["t"], sim[f"r_{signal}"], "tab:red", "held-out")
        for (name, ref), colour in zip(curves.items(), ("0.5", "k"), strict=True):
            ax.plot(
                ref["t"], ref[f"r_{signal}"].mean(1), color=colour, lw=1, label=f"{name} (mean)"
            )
        ax.axvline(cfg.horizon, color="k", lw=0.6, ls=":")
        ax.set_xlabel("t")
        ax.set_ylabel(f"r(t) on the {label}")
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

"""Paper-reproduction figures (``make figures``), from trained runs.

* :func:`fig_uncontrolled`: the uncontrolled network's ``r(t)`` (the paper's Fig. 1): the nominal
  coupling ``u = 1`` (``K = 0.1 K_c``) on the complete graph, first-order plant (phases) and
  second-order plant (frequencies), held-out initial conditions as a band.
* :func:`fig_closed_loop`: the closed loop's ``r(t)`` for the four topologies in a 2 x 2 figure (the
  paper's Fig. 2): the training initial condition(s), the held-out set as a band (min-max and
  10-90 %), up to ``hold_factor T``.
* :func:`fig_control`: the plant's gains ``u_i(t)`` of every agent on the training initial condition.

Every figure is recomputed from the checkpoints (``make figures``); nothing is copied.
"""

from __future__ import annotations

from pathlib import Path

from kuramoto_env.graphs import TOPOLOGIES
from ph_policy import ConstantGain
from train.config import get_preset
from train.direct import build_problem, load_run, train
from train.figures import pyplot, r_band, trajectories
from train.runio import METRICS_FILE

__all__ = [
    "fig_uncontrolled",
    "fig_closed_loop",
    "fig_control",
    "make_figures",
    "run_dir",
    "ensure_run",
]

_COLOURS = {
    "complete": "tab:grey",
    "erdos_renyi": "tab:blue",
    "square_lattice": "tab:green",
    "watts_strogatz": "tab:red",
}
_TITLES = {
    "complete": "complete graph",
    "erdos_renyi": "Erdos-Renyi G(N, 0.3)",
    "square_lattice": "square lattice",
    "watts_strogatz": "Watts-Strogatz (k=5, p=0.3)",
}


def run_dir(runs: Path, preset: str, policy: str, topology: str, plant: str = "second_order"):
    """Folder of one run in the results tree: ``runs/<preset>[-<plant>]/<policy>/<topology>``."""
    tag = preset if plant == "second_order" else f"{preset}-{plant}"
    return Path(runs) / tag / policy / topology


def ensure_run(
    runs: Path,
    preset: str,
    policy: str,
    topology: str,
    plant: str = "second_order",
    progress: bool = True,
    **overrides,
) -> Path:
    """Train the run if its folder has no ``metrics.json`` (resuming its checkpoint if any)."""
    out = run_dir(runs, preset, policy, topology, plant)
    cfg = get_preset(preset).replace(topology=topology, policy=policy, plant=plant, **overrides)
    if not (out / METRICS_FILE).exists():
        train(cfg, out=out, resume=(out / "config.json").exists(), progress=progress)
    return out


def fig_uncontrolled(path: Path, n_agents: int = 64, seed: int = 0, n_test: int = 256) -> Path:
    """Paper Fig. 1: ``r(t)`` of the uncontrolled network (``u = 1``) on the complete graph."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), sharex=True)
    for ax, plant, var in zip(
        axes, ("first_order", "second_order"), ("phase", "frequency"), strict=True
    ):
        cfg = get_preset("paper").replace(
            topology="complete", n_agents=n_agents, plant=plant, cost_on=var, seed=seed
        )
        cfg = cfg.replace(n_test=n_test)
        problem = build_problem(cfg)
        tr = trajectories(cfg, problem, ConstantGain(n_agents, 1.0), "test")
        r_band(ax, tr["t"], tr["r"], "black", "held-out")
        ax.axvline(cfg.horizon, color="k", lw=0.6, ls=":")
        ax.set_title(f"{plant.replace('_', '-')} plant, r on the {var}")
        ax.set_xlabel("t")
        ax.set_ylabel("r(t)")
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(
        f"Uncontrolled network (u = 1, K = 0.1 K_c), complete graph, N = {n_agents}", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _not_trained(ax, runs: Path, preset: str, topo: str) -> bool:
    """Mark ``ax`` "not trained" when the preset's pH run on ``topo`` has no metrics yet."""
    if (run_dir(runs, preset, "ph", topo) / METRICS_FILE).exists():
        return False
    ax.text(0.5, 0.5, "not trained", ha="center", va="center", transform=ax.transAxes)
    ax.set_title(_TITLES[topo], fontsize=10)
    return True


def fig_closed_loop(runs: Path, path: Path, preset: str = "paper") -> Path:
    """Paper Fig. 2: closed-loop ``r(t)``, four topologies in 2 x 2, held-out set as a band."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5))
    for ax, topo in zip(axes.flat, TOPOLOGIES, strict=True):
        if _not_trained(ax, runs, preset, topo):
            continue
        run = load_run(run_dir(runs, preset, "ph", topo))
        cfg, problem, policy = run.config, run.data, run.policy
        te = trajectories(cfg, problem, policy, "test")
        tr = trajectories(cfg, problem, policy, "train")
        c = _COLOURS[topo]
        r_band(ax, te["t"], te["r"], c, f"held-out ({cfg.n_test})")
        label = "training IC" if cfg.n_train == 1 else f"training ICs ({cfg.n_train})"
        ax.plot(tr["t"], tr["r"][:, 0], color=c, lw=1.6, label=label)
        if cfg.n_train > 1:
            ax.plot(tr["t"], tr["r"][:, 1:], color=c, lw=0.5, alpha=0.5)
        ax.axvline(cfg.horizon, color="k", lw=0.6, ls=":")
        ax.set_title(_TITLES[topo], fontsize=10)
        ax.set_xlabel("t")
        ax.set_ylabel("r(t) (frequencies)" if cfg.env.cost_on == "frequency" else "r(t)")
        lo = float(min(te["r"].min(), tr["r"].min()))
        ax.set_ylim(max(lo - 0.002, 0.0), 1.0005)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Closed loop with the trained pH controller, preset '{preset}'", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def fig_control(runs: Path, path: Path, preset: str = "paper") -> Path:
    """The plant's gains ``u_i(t) = -(G^T dH/dxi)_i`` on the training initial condition."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    for ax, topo in zip(axes.flat, TOPOLOGIES, strict=True):
        if _not_trained(ax, runs, preset, topo):
            continue
        run = load_run(run_dir(runs, preset, "ph", topo))
        cfg, problem, policy = run.config, run.data, run.policy
        tr = trajectories(cfg, problem, policy, "train")
        u = tr["u"][:, 0, :]  # (n, N): first training IC, all agents
        t = tr["t"][:-1]
        ax.step(t, u, where="post", color=_COLOURS[topo], lw=0.5, alpha=0.6)
        ax.step(t, u.mean(1), where="post", color="k", lw=1.2, label="mean over agents")
        ax.axvline(cfg.horizon, color="k", lw=0.6, ls=":")
        ax.axhline(0.0, color="k", lw=0.4)
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_title(_TITLES[topo], fontsize=10)
        ax.set_xlabel("t")
        ax.set_ylabel("plant gain u_i(t)")
        ax.legend(fontsize=7)
    fig.suptitle(f"Control u(t) of every agent (zero-order hold), preset '{preset}'", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def make_figures(runs: Path, out: Path, progress: bool = True) -> list[Path]:
    """All paper-reproduction figures; trains the missing ``paper`` pH runs first.

    The ``paper_multi`` and ``benchmark`` figures are drawn from whichever of their pH runs exist
    (``make results`` trains them); a graph without a run is marked "not trained".
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for topo in TOPOLOGIES:
        ensure_run(runs, "paper", "ph", topo, progress=progress)
    paths = [
        fig_uncontrolled(out / "uncontrolled.png"),
        fig_closed_loop(runs, out / "closed_loop_paper.png", "paper"),
        fig_control(runs, out / "control_paper.png", "paper"),
    ]
    if any((run_dir(runs, "paper_multi", "ph", t) / METRICS_FILE).exists() for t in TOPOLOGIES):
        paths.append(fig_closed_loop(runs, out / "closed_loop_paper_multi.png", "paper_multi"))
    if any((run_dir(runs, "benchmark", "ph", t) / METRICS_FILE).exists() for t in TOPOLOGIES):
        paths.append(fig_closed_loop(runs, out / "closed_loop_benchmark.png", "benchmark"))
        paths.append(fig_control(runs, out / "control_benchmark.png", "benchmark"))
    return paths

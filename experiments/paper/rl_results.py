"""The RL plan of ``docs/rl.md``: train the missing runs, write the table and the learning curves.

``python -m experiments.paper rl-results --runs runs/rl --direct-runs runs/results --out docs/rl.md`` trains
every run of :data:`RL_PLAN` whose folder lacks ``metrics.json`` (an interrupted run resumes from
its checkpoint), then rewrites the generated block of the markdown file (between
``<!-- BEGIN rl table -->`` and ``<!-- END rl table -->``; the prose around it is kept) and the
figure ``docs/figures/rl_learning_curves.png``. The direct-training rows are the direct trainer's
``benchmark`` preset runs (``runs/results/benchmark/<policy>/<topology>``), trained too when
missing; with ``--no-train`` only what exists is read (a missing row is "not run").
"""

from __future__ import annotations

import json
from pathlib import Path

from experiments.common import replace_block
from train.config import RLConfig, get_rl_preset
from train.rl import train_rl
from train.runio import METRICS_FILE

__all__ = [
    "RL_PLAN",
    "RL_FRAMES",
    "RL_TOPOLOGIES",
    "rl_run_dir",
    "ensure_rl_run",
    "write_rl_results",
]

RL_TOPOLOGIES = ("watts_strogatz", "square_lattice")
"""The graphs of the RL table."""

RL_ALGO_POLICIES = (
    ("mappo", "ph"),
    ("mappo", "centralised_mlp"),
    ("mappo", "distributed_mlp"),
    ("mappo", "gru"),
    ("ippo", "ph"),
    ("ippo", "distributed_mlp"),
)
"""The (algorithm, policy) pairs trained on every graph of the table."""

RL_PLAN = [(t, a, p) for t in RL_TOPOLOGIES for a, p in RL_ALGO_POLICIES]
"""Every run, as ``(topology, algo, policy)``, in order of priority."""

RL_FRAMES = 245_760
"""Frame budget of every run of the table (128 batches of 32 episodes of 60 steps); chosen from
``benchmarks/rl_throughput.py`` for about 5 minutes per run on the shared 2-core machine."""

POLICY_NAMES = {
    "ph": "pH (ours)",
    "centralised_mlp": "centralised MLP",
    "distributed_mlp": "distributed MLP",
    "gru": "distributed GRU",
}


def rl_run_dir(runs: Path, topology: str, algo: str, policy: str) -> Path:
    """Folder of one RL run: ``runs/<topology>/<algo>/<policy>``."""
    return Path(runs) / topology / algo / policy


def rl_config(topology: str, algo: str, policy: str, frames: int = RL_FRAMES) -> RLConfig:
    """The configuration of one run of the plan (the ``benchmark`` RL preset otherwise)."""
    return get_rl_preset("benchmark").replace(
        topology=topology, algo=algo, policy=policy, frames=frames
    )


def ensure_rl_run(
    runs: Path, topology: str, algo: str, policy: str, frames: int = RL_FRAMES, progress=True
) -> Path:
    """Train the run if its folder has no ``metrics.json`` (resuming its checkpoint if any)."""
    out = rl_run_dir(runs, topology, algo, policy)
    cfg = rl_config(topology, algo, policy, frames)
    if not (out / METRICS_FILE).exists():
        train_rl(cfg, out=out, resume=(out / "config.json").exists(), progress=progress)
    return out


def _load(path: Path) -> dict | None:
    path = Path(path) / "metrics.json"
    return json.loads(path.read_text()) if path.exists() else None


def _direct_dir(direct_runs: Path, topology: str, policy: str) -> Path:
    return Path(direct_runs) / "benchmark" / policy / topology


def _direct_frames(run: Path, metrics: dict) -> int:
    """Network steps the direct trainer simulated: epochs x training conditions x T / dt.

    Read from the run's own ``config.json`` (the preset may have changed since it ran).
    """
    cfg = json.loads((Path(run) / "config.json").read_text())
    return int(metrics["epochs"]) * int(cfg["n_train"]) * int(cfg["env"]["max_steps"])


def _row(topology: str, policy: str, method: str, m: dict | None, frames: int | None) -> str:
    name = POLICY_NAMES[policy]
    if m is None:
        return f"| {topology} | {name} | {method} | not run | | | | | |"
    return (
        f"| {topology} | {name} | {method} | {m['r_final_test_mean']:.5f} | "
        f"{m['r_final_test_min']:.5f} | {m['r_hold_test_mean']:.5f} | "
        f"{m['control_energy']:.3g} | {frames:,} | {m['train_seconds']:.0f} |"
    )


def rl_table(runs: Path, direct_runs: Path) -> str:
    """The markdown table: a row per topology, policy and method (MAPPO, IPPO, direct)."""
    head = (
        "| topology | policy | training | r(T) held-out mean | r(T) held-out min | "
        "r(5T) held-out mean | control energy | frames | wall s |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for topo in RL_TOPOLOGIES:
        for policy in POLICY_NAMES:
            for algo in ("mappo", "ippo"):
                if (algo, policy) not in RL_ALGO_POLICIES:
                    continue
                run = rl_run_dir(runs, topo, algo, policy)
                m = _load(run)
                rows.append(_row(topo, policy, algo.upper(), m, m and m["frames"]))
            run = _direct_dir(direct_runs, topo, policy)
            d = _load(run)
            rows.append(_row(topo, policy, "direct", d, d and _direct_frames(run, d)))
    cfg = get_rl_preset("benchmark")
    notes = (
        f"\n\n`benchmark` preset, N = {cfg.env.n_agents}, T = {cfg.horizon:g}, dt = {cfg.env.dt:g}; "
        f"held-out set of {cfg.n_test} initial conditions (seed {cfg.resolved_test_seed(cfg.env)}), "
        "deterministic policy, evaluated by `train.direct.evaluate` for every row. r is on the "
        f"{cfg.env.cost_on}; control energy is the held-out mean of int_0^T |u|^2 dt. frames: network "
        "steps simulated for training (RL: collected; direct: epochs x training conditions x T/dt, "
        "each through the differentiable rollout); wall s: the training loop's wall seconds on "
        "the shared 2-core machine (evaluation excluded)."
    )
    return head + "\n".join(rows) + notes


CONSTANT_GAINS = (0.0, 1.0, 5.0, 20.0, 50.0, 100.0)
"""The constant plant gains of :func:`constant_gain_table`."""


CONSTANT_ICS = 256
"""Held-out initial conditions of :func:`constant_gain_table` (the first of the held-out set)."""


def constant_gain_table() -> str:
    """Held-out r(T) and r(5T) of constant plant gains (no feedback) on the table's graphs.

    The scale of the gains that synchronise these networks, and a floor that a trained feedback
    policy should beat: every node applies the same gain ``g`` at every step
    (:class:`ph_policy.ConstantGain`), through the direct trainer's rollout, on the first
    :data:`CONSTANT_ICS` conditions of the table's held-out set (one thread).
    """
    import torch

    from kuramoto_env.physics import order_parameter
    from ph_policy import ConstantGain
    from train.direct import build_problem, rollout

    lines = [
        "| topology | constant gain | r(T) held-out mean | r(T) held-out min | r(5T) held-out mean |",
        "|---|---|---|---|---|",
    ]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for topo in RL_TOPOLOGIES:
            tcfg = rl_config(topo, "mappo", "ph").direct_config()
            problem = build_problem(tcfg)
            cond = problem.test.head(CONSTANT_ICS)
            n = tcfg.n_steps
            for gain in CONSTANT_GAINS:
                with torch.no_grad():
                    ro = rollout(
                        tcfg, problem, ConstantGain(tcfg.env.n_agents, gain), cond,
                        n * tcfg.hold_factor, record=True,
                    )  # fmt: skip
                r = order_parameter(ro.x if tcfg.env.cost_on == "frequency" else ro.theta)
                lines.append(
                    f"| {topo} | {gain:g} | {float(r[n].mean()):.5f} | {float(r[n].min()):.5f} | "
                    f"{float(r[-1].mean()):.5f} |"
                )
    finally:
        torch.set_num_threads(threads)
    return "\n".join(lines)


def fig_learning_curves(runs: Path, direct_runs: Path, path: Path) -> Path:
    """Held-out r(T) of the deterministic policy against frames, one panel per graph.

    Direct-training results (where run) are the dashed horizontal lines of the same colour.
    """
    from train.figures import pyplot

    plt = pyplot()
    colours = {
        "ph": "tab:red",
        "centralised_mlp": "tab:grey",
        "distributed_mlp": "tab:blue",
        "gru": "tab:green",
    }
    fig, axes = plt.subplots(1, len(RL_TOPOLOGIES), figsize=(11, 4), sharey=True)
    for ax, topo in zip(axes, RL_TOPOLOGIES, strict=True):
        for algo, policy in RL_ALGO_POLICIES:
            run = rl_run_dir(runs, topo, algo, policy)
            m = _load(run)
            if m is None:
                continue
            c = m["curve"]
            style = "-" if algo == "mappo" else ":"
            ax.plot(
                c["frames"],
                c["r_final_test_mean"],
                style,
                color=colours[policy],
                label=f"{POLICY_NAMES[policy]}, {algo.upper()}",
            )
        for policy, colour in colours.items():
            d = _load(_direct_dir(direct_runs, topo, policy))
            if d is not None:
                ax.axhline(
                    d["r_final_test_mean"],
                    ls="--",
                    color=colour,
                    lw=0.8,
                    label=f"{POLICY_NAMES[policy]}, direct",
                )
        ax.set_title(topo.replace("_", " "))
        ax.set_xlabel("frames (network steps)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("held-out mean r(T), deterministic policy")
    labelled = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            labelled.setdefault(label, handle)
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    if labelled:
        fig.legend(labelled.values(), labelled.keys(), loc="lower center", ncol=4, fontsize=7)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_rl_results(
    runs: Path,
    direct_runs: Path,
    out: Path,
    figures: Path,
    train_missing: bool = True,
    topologies: list[str] | None = None,
    frames: int = RL_FRAMES,
    progress: bool = True,
) -> list[Path]:
    """Train the missing runs of :data:`RL_PLAN`, then write the table and the figure.

    ``topologies`` restricts the runs trained (all when omitted); the table goes to ``out``, the
    learning curves to ``figures/rl_learning_curves.png``.
    """
    runs, direct_runs, out, figures = Path(runs), Path(direct_runs), Path(out), Path(figures)
    unknown = set(topologies or ()) - set(RL_TOPOLOGIES)
    if unknown:
        raise ValueError(f"unknown topologies {sorted(unknown)}; choose from {RL_TOPOLOGIES}")
    if train_missing:
        from .figures import ensure_run

        for topo, algo, policy in RL_PLAN:
            if not topologies or topo in topologies:
                ensure_rl_run(runs, topo, algo, policy, frames, progress=progress)
        for topo in RL_TOPOLOGIES:  # the direct rows: the benchmark preset's runs
            if not topologies or topo in topologies:
                for policy in dict.fromkeys(p for _, p in RL_ALGO_POLICIES):
                    ensure_run(direct_runs, "benchmark", policy, topo, progress=progress)
    text = out.read_text() if out.exists() else "# RL baselines\n"
    text = replace_block(text, "rl table", rl_table(runs, direct_runs))
    text = replace_block(text, "constant gains", constant_gain_table())
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    fig = fig_learning_curves(runs, direct_runs, figures / "rl_learning_curves.png")
    return [out, fig]

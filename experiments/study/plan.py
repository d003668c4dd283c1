"""The benchmark plan: train what is missing, choose on validation, read test once, write the page.

``python -m experiments.study results --runs results/study --out docs/results.md --figures docs/figures
--commit`` (``make results``) does, for every task of :data:`experiments.study.tasks.TASKS`:

1. trains every run of :func:`plan_entries` whose folder lacks ``metrics.json`` (an interrupted run resumes
   from its checkpoint): every policy on every graph and training seed by direct training, the
   RL runs of ``task.rl``, and the effort-weight sweep of ``task.betas``;
2. chooses the constant-gain reference on validation (:func:`choose_constant_gain`: the gain of
   ``task.gains`` of lowest validation cost; ``selection.json``);
3. evaluates every run and both references once on the test split (:func:`test_metrics`,
   ``test.json`` beside the run, reused afterwards);
4. rewrites the generated blocks (between ``<!-- BEGIN name -->`` and ``<!-- END name -->``; the
   prose around them is kept): the verdict of each task on the results page, the summary,
   tables and certificates on the task's own page (:func:`tables_page`), its checks on
   :func:`checks_page`, and the figures.

Folders: ``results/study/<task>/<topology>/<policy>/seed<k>`` (direct),
``.../<policy>-<algo>/seed<k>`` (RL), ``.../<policy>/beta<b>-seed<k>`` (effort sweep),
``.../zero`` and ``.../constant`` (references). ``--no-train`` only reads what exists: a missing
run is a "not run" cell, never a number. The folder is part of the repository: its
``.gitignore`` keeps checkpoints and logs out, and ``--commit`` commits each run's configuration,
metrics, policy file and test reading as they are written, so a study longer than one sitting
continues on another machine from a clone, and the tables regenerate from the committed results
alone (``--no-train``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from pathlib import Path

from experiments.common import (
    GitRecorder,
    cached,
    dispatch,
    fmt_range,
    parallel,
    relative_path,
    replace_block,
)
from kuramoto_env import ConfigError
from ph_policy import ConstantGain, DecayingGain, certificate, resolve_step
from train.config import RLConfig, config_from_json, shared_fields
from train.direct import train
from train.evaluation import load_policy_and_config
from train.figures import pyplot
from train.runio import CONFIG_FILE, METRICS_FILE, read_json

from .metrics import measure, split_cost
from .tasks import TASKS, TEST_SEED, VALIDATION_SEED, StudyTask, get_task

__all__ = [
    "Entry",
    "plan_entries",
    "run_dir",
    "ensure",
    "check_run",
    "choose_constant_gain",
    "test_metrics",
    "reference_metrics",
    "selected_gain",
    "sweep_table",
    "write_study",
]

TEST_FILE = "test.json"
SELECTION_FILE = "selection.json"

POLICY_NAMES = {
    "ph": "pH",
    "centralised_mlp": "centralised MLP",
    "distributed_mlp": "distributed MLP",
    "gru": "distributed GRU",
    "shared_ph": "shared pH",
    "ph_rest": "pH from rest",
    "ph_euler": "pH, Euler in its region",
}


@dataclass(frozen=True)
class Entry:
    """One trained model of the plan."""

    task: str
    topology: str
    policy: str
    seed: int
    algo: str = "direct"
    beta: float | None = None

    @property
    def label(self) -> str:
        """Row label: the policy and, for RL, the algorithm."""
        name = POLICY_NAMES[self.policy]
        return name if self.algo == "direct" else f"{name} ({self.algo.upper()})"


def plan_entries(tasks: list[str] | None = None) -> list[Entry]:
    """Every run, in order of priority: direct rows, then RL rows, then the effort sweep.

    The direct rows go graph by graph (every task's first graph, then every task's second, ...),
    all seeds of a graph together, so that a partial plan completes whole tables first. A task
    that reads another's baselines (``baselines_from``) brings those runs with it, once.
    """
    names = list(TASKS) if not tasks else tasks
    out: list[Entry] = []
    for i in range(max(len(get_task(n).topologies) for n in names)):
        for name in names:
            task = get_task(name)
            if i < len(task.topologies):
                topo = task.topologies[i]
                out += [Entry(t, topo, p, s) for s in task.seeds for t, p in task.rows()]
    for name in names:
        task = get_task(name)
        if task.rl is not None:
            topo, pols, algos = task.rl
            out += [Entry(name, topo, p, s, a) for a in algos for p in pols for s in task.seeds]
    for name in names:
        task = get_task(name)
        base = task.config.env.beta
        out += [
            Entry(name, task.pareto_topology, p, s, beta=b)
            for b in task.betas
            if b != base
            for p in task.pareto_policies
            for s in task.seeds
        ]
    return list(dict.fromkeys(out))


def run_dir(runs: Path, e: Entry) -> Path:
    """The folder of one run (module docstring)."""
    pol = e.policy if e.algo == "direct" else f"{e.policy}-{e.algo}"
    leaf = f"seed{e.seed}" if e.beta is None else f"beta{e.beta:g}-seed{e.seed}"
    return Path(runs) / e.task / e.topology / pol / leaf


def entry_config(e: Entry):
    """The trainer configuration of one entry (direct: TrainConfig; RL: RLConfig)."""
    cfg = get_task(e.task).run_config(e.topology, e.policy, e.seed, e.beta)
    if e.algo == "direct":
        return cfg
    return RLConfig(
        env=cfg.env, preset=cfg.preset, task=cfg.task, algo=e.algo, **shared_fields(cfg)
    )


def check_run(runs: Path, e: Entry) -> Path:
    """The entry's folder, checked against the plan.

    A ``config.json`` that is not the plan's configuration of the entry (a run of other settings,
    e.g. an older plan's) is an error naming the differing fields: such a run is never silently
    trained on or read.
    """
    out = run_dir(runs, e)
    if (out / CONFIG_FILE).exists():
        cfg = entry_config(e)
        old = config_from_json(read_json(out / CONFIG_FILE), source=str(out / CONFIG_FILE))
        if old != cfg:
            names = [
                f.name
                for f in dataclasses.fields(cfg)
                if getattr(old, f.name, None) != getattr(cfg, f.name)
            ]
            raise ConfigError(
                f"{out}: trained with other settings than the plan's (differs in {names}); "
                "move the folder away to train it again"
            )
    return out


def ensure(runs: Path, e: Entry, progress: bool = True) -> Path:
    """Train the entry if its folder has no ``metrics.json`` (resuming a checkpoint if any).

    The folder is checked first (:func:`check_run`).
    """
    out = check_run(runs, e)
    if not (out / METRICS_FILE).exists():
        cfg = entry_config(e)
        resume = (out / CONFIG_FILE).exists()
        if e.algo == "direct":
            train(cfg, out=out, resume=resume, progress=progress)
        else:
            from ..rl import train_rl  # torchrl is imported only for RL runs

            train_rl(cfg, out=out, resume=resume, progress=progress)
    return out


# --------------------------------------------------------------------------- references
def reference_config(task: StudyTask, topology: str, beta: float | None = None):
    return task.run_config(topology, "distributed_mlp", task.seeds[0], beta)


def choose_constant_gain(task: StudyTask, topology: str, beta: float | None = None) -> dict:
    """The constant gain of ``task.gains`` with the lowest cost on the *validation* split.

    Returns ``{"gain", "validation_cost": {gain: cost}}``. Reads no test condition.
    """
    cfg = reference_config(task, topology, beta)
    costs = {}
    for g in task.gains:
        costs[g] = split_cost(
            cfg, ConstantGain(cfg.env.n_agents, gain=g), VALIDATION_SEED, task.n_val
        )
    best = min(costs, key=lambda g: (costs[g], g))  # NaN never wins a min over finite costs
    return {"gain": best, "validation_cost": {f"{g:g}": c for g, c in costs.items()}}


SCHEDULE_TAUS = (0.03, 0.1, 0.3, 1.0)
"""Decay times of the schedule reference, as fractions of the horizon ``T``."""


def choose_schedule(
    task: StudyTask, topology: str, constant: dict, beta: float | None = None
) -> dict:
    """The open-loop schedule ``u = a exp(-t / tau)`` of lowest cost on the *validation* split.

    ``a`` from ``task.gains`` (each nonzero one), ``tau`` from :data:`SCHEDULE_TAUS` times the
    horizon, and ``tau = inf``: the constant gains, whose validation costs ``constant`` (the
    :func:`choose_constant_gain` record) already holds; so the best schedule is never worse on
    validation than the best constant gain. Returns ``{"gain", "tau" (None: constant),
    "validation_cost": {"a/tau": cost}}``. Reads no test condition.
    """
    cfg = reference_config(task, topology, beta)
    horizon = cfg.n_steps * cfg.env.dt
    costs = {(float(g), None): c for g, c in constant["validation_cost"].items()}
    for g in task.gains:
        if g == 0:
            continue
        for f in SCHEDULE_TAUS:
            policy = DecayingGain(cfg.env.n_agents, gain=g, tau=f * horizon)
            costs[(float(g), f * horizon)] = split_cost(cfg, policy, VALIDATION_SEED, task.n_val)
    finite = {k: c for k, c in costs.items() if math.isfinite(c)}
    gain, tau = min(finite or costs, key=lambda k: (costs[k], k[1] is not None, k[0]))
    return {
        "gain": gain,
        "tau": tau,
        "validation_cost": {
            f"{g:g}/{'inf' if t is None else f'{t:g}'}": c for (g, t), c in costs.items()
        },
    }


def schedule_policy(n_agents: int, selection: dict):
    """The reference of a :func:`choose_schedule` record (a constant gain where ``tau`` is None)."""
    if selection["tau"] is None:
        return ConstantGain(n_agents, gain=float(selection["gain"]))
    return DecayingGain(n_agents, gain=float(selection["gain"]), tau=float(selection["tau"]))


def schedule_setting(selection: dict) -> str:
    """The chosen schedule: ``u = a exp(-t / tau)`` (or ``constant u = a``)."""
    a = float(selection["gain"])
    if selection["tau"] is None:
        return f"constant u = {a:g}"
    return f"u = {a:g} exp(-t / {float(selection['tau']):.3g})"


def schedule_label(selection: dict) -> str:
    """The schedule's row label: ``best schedule: <setting>``."""
    return f"best schedule: {schedule_setting(selection)}"


def _selection(runs: Path, task: StudyTask, topology: str, beta: float | None = None) -> dict:
    """:func:`choose_constant_gain`, computed once (``constant/selection.json``)."""
    tag = "" if beta is None else f"-beta{beta:g}"
    path = Path(runs) / task.name / topology / f"constant{tag}" / SELECTION_FILE
    return cached(path, lambda: choose_constant_gain(task, topology, beta))


def selected_gain(runs: Path, task: StudyTask, topology: str, beta: float | None = None) -> float:
    """The constant gain chosen on validation for a graph of a task (computed once, then read)."""
    return float(_selection(runs, task, topology, beta)["gain"])


def reference_metrics(
    runs: Path, task: StudyTask, topology: str, beta: float | None = None
) -> dict:
    """Test metrics of the zero gain and of the constant gain chosen on validation."""
    tag = "" if beta is None else f"-beta{beta:g}"
    base = Path(runs) / task.name / topology
    sel = _selection(runs, task, topology, beta)
    cfg = reference_config(task, topology, beta)
    n = cfg.env.n_agents

    def on_test(gain):
        return lambda: {"gain": gain, **measure(cfg, ConstantGain(n, gain), TEST_SEED, task.n_test)}

    zero = cached(base / f"zero{tag}" / TEST_FILE, on_test(0.0))
    const = cached(base / f"constant{tag}" / TEST_FILE, on_test(float(sel["gain"])))
    chosen = cached(
        base / f"schedule{tag}" / SELECTION_FILE,
        lambda: choose_schedule(task, topology, sel, beta),
    )

    def schedule_on_test():
        m = measure(cfg, schedule_policy(n, chosen), TEST_SEED, task.n_test)
        return {"gain": chosen["gain"], "tau": chosen["tau"], **m}

    schedule = cached(base / f"schedule{tag}" / TEST_FILE, schedule_on_test)
    return {
        "zero": zero,
        "constant": const,
        "selection": sel,
        "schedule": schedule,
        "schedule_selection": chosen,
    }


def test_metrics(runs: Path, e: Entry) -> dict | None:
    """The entry's numbers on the test split (computed once, then read from ``test.json``).

    ``None`` while the run is missing or unfinished. Also carries the run's training time and its
    training solver failures (from ``metrics.json``; ``None`` where the trainer does not count them).
    """
    out = check_run(runs, e)
    if not (out / METRICS_FILE).exists():
        return None
    task = get_task(e.task)

    def compute():
        cfg, policy = load_policy_and_config(out)
        m = measure(cfg, policy, TEST_SEED, task.n_test)
        if hasattr(policy, "epsilon") and hasattr(policy, "hamiltonian"):  # a pH controller
            m["controller_step"] = resolve_step(policy)
            m["certificate"] = certify(cfg, policy)
        train_m = read_json(out / METRICS_FILE)
        m["train_seconds"] = train_m.get("train_seconds", math.nan)
        # None for runs whose trainer did not yet record training's solves (older RL runs)
        m["training_dg_failed_steps"] = train_m.get("training_dg_failed_steps")
        return m

    return cached(out / TEST_FILE, compute)


CERTIFICATE_RESTARTS = 4
CERTIFICATE_ITERATIONS = 30


def certify(cfg, policy) -> dict:
    """:func:`ph_policy.certificate` of a trained pH controller over the task's horizon, ``|y| = 1``.

    Its own step, from its zero start; the measured ``y -> u`` gain beside ``1/epsilon`` and the
    bound with the stored energy, and ``dt max|lambda|``. The input signal is found by ascent from
    starts drawn with the test seed (no training or validation condition is involved).
    """
    return certificate(
        policy,
        cfg.n_steps,
        cfg.env.dt,
        restarts=CERTIFICATE_RESTARTS,
        iterations=CERTIFICATE_ITERATIONS,
        seed=TEST_SEED,
    ).as_dict()


def validation_cost(runs: Path, e: Entry) -> float | None:
    """The run's cost ``J`` on the validation split, computed once (``validation.json``).

    ``None`` while the run is missing or unfinished.
    """
    path = run_dir(runs, e) / "validation.json"
    if not (run_dir(runs, e) / METRICS_FILE).exists():
        return None
    task = get_task(e.task)

    def compute():
        cfg, policy = load_policy_and_config(run_dir(runs, e))
        return {"cost": split_cost(cfg, policy, VALIDATION_SEED, task.n_val)}

    return cached(path, compute)["cost"]


# --------------------------------------------------------------------------- tables
def _rows(runs: Path, task: StudyTask, topology: str) -> list[tuple[str, list[dict], int]]:
    """``(label, per-seed test metrics, planned seeds)`` per row: references first."""
    ref = reference_metrics(runs, task, topology)
    gain = ref["constant"]["gain"]
    rows = [
        ("zero gain", [ref["zero"]], 1),
        (f"constant gain u = {gain:g}", [ref["constant"]], 1),
        (schedule_label(ref["schedule_selection"]), [ref["schedule"]], 1),
    ]
    kinds = [(t, "direct", p) for t, p in task.rows()]
    if task.rl is not None and task.rl[0] == topology:
        kinds += [(task.name, a, p) for a in task.rl[2] for p in task.rl[1]]
    for name, algo, pol in kinds:
        ms = [test_metrics(runs, Entry(name, topology, pol, s, algo)) for s in task.seeds]
        done = [m for m in ms if m is not None]
        label = Entry(name, topology, pol, 0, algo).label
        steps = {
            (m["controller_step"], m["certificate"]["covered"])
            for m in done
            if m.get("controller_step")
        }
        if steps:  # a pH row says its controller step and whether a certificate covers it
            label += f", {' / '.join(step_cell(*st) for st in sorted(steps))}"
        rows.append((label, done, len(task.seeds)))
    return rows


RELATIVE = "relative_cost"
"""The column key of ``J`` divided by the zero gain's ``J`` on the same graph and test split."""

_MAIN = [
    ("cost J", "cost", 4),
    ("J / zero gain", RELATIVE, 3),
    ("r phase T", "r_phase_T_mean", 4),
    ("r phase 5T", "r_phase_hold_mean", 4),
    ("worst r phase T", "r_phase_T_min", 3),
    ("r freq T", "r_frequency_T_mean", 4),
    ("r freq 5T", "r_frequency_hold_mean", 4),
    ("worst r freq T", "r_frequency_T_min", 3),
]
_CHECKS = [
    ("energy", "control_energy", 3),
    ("max abs(u)", "u_max_abs", 3),
    ("sign flips", "u_sign_flip_rate", 2),
    ("diverged", "diverged", 2),
    ("accurate J", "accurate_cost", 4),
    ("accurate r phase 5T", "accurate_r_phase_hold_mean", 4),
    ("accurate r freq 5T", "accurate_r_frequency_hold_mean", 4),
    ("1st-order r phase 5T", "first_order_r_phase_hold_mean", 4),
    ("1st-order r freq 5T", "first_order_r_frequency_hold_mean", 4),
    ("DG failed / steps", None, 0),
]


def _relative(rows) -> list[tuple[str, list[dict], int]]:
    """``rows`` with every metrics dict given :data:`RELATIVE` (the first row is the zero gain)."""
    zero = rows[0][1][0]["cost"] if rows and rows[0][1] else None
    if not zero:
        return rows
    return [(label, [{**m, RELATIVE: m["cost"] / zero} for m in ms], n) for label, ms, n in rows]


def _table(runs: Path, task: StudyTask, topology: str, columns) -> tuple[str, list[str]]:
    rows = _relative(_rows(runs, task, topology))
    cols = [c for c in columns if c[1] is None or any(c[1] in m for _, ms, _ in rows for m in ms)]
    head = "| policy | seeds | " + " | ".join(c[0] for c in cols) + " |\n"
    head += "|---" * (len(cols) + 2) + "|\n"
    lines, missing = [], []
    for label, ms, planned in rows:
        if not ms:
            missing.append(label)
            continue
        cells = []
        for _, key, digits in cols:
            if key is None:
                failed = sum(m.get("dg_failed_steps", 0) for m in ms)
                steps = sum(m.get("dg_steps", 0) for m in ms)
                cells.append(f"{failed} / {steps}" if steps else "-")
            else:
                cells.append(fmt_range([m.get(key) for m in ms], digits))
        seeds = f"{len(ms)}" if planned == 1 else f"{len(ms)} of {planned}"
        lines.append(f"| {label} | {seeds} | " + " | ".join(cells) + " |")
    return head + "\n".join(lines), missing


def step_cell(step: str, covered: bool) -> str:
    """The controller step a pH row ran and whether it is certified, for its label.

    Certified: the discrete-gradient step, or Euler inside its region (``ph_policy.euler_region``).
    """
    name = {"discrete_gradient": "DG", "euler": "Euler", "rk4": "RK4"}.get(step, step)
    return f"{name} step, {'certified' if covered else 'not certified'}"


def verdict(runs: Path, task: StudyTask, topology: str) -> str:
    """The pH controller against the best baseline, constant gain and schedule (on validation).

    "lower" / "higher" only where the seed ranges of the test cost do not overlap (and, against
    the constant gain, where pH's whole range lies on one side); otherwise "within the spread".
    """
    ref = reference_metrics(runs, task, topology)
    ph = [test_metrics(runs, Entry(task.name, topology, "ph", s)) for s in task.seeds]
    ph = [m["cost"] for m in ph if m is not None]
    base_val, owner = {}, {}
    for name, pol in task.rows():
        if pol == "ph" or pol in task.variants:
            continue
        v = [validation_cost(runs, Entry(name, topology, pol, s)) for s in task.seeds]
        v = [c for c in v if c is not None]
        if len(v) == len(task.seeds):
            base_val[pol], owner[pol] = sum(v) / len(v), name
    if len(ph) < len(task.seeds) or not base_val:
        return f"| {task.name} | {topology} | incomplete | | | | | | |"
    best = min(base_val, key=base_val.get)
    base = [test_metrics(runs, Entry(owner[best], topology, best, s))["cost"] for s in task.seeds]
    const = ref["constant"]["cost"]

    def compare(a, b):
        if max(a) < min(b):
            return "pH lower"
        if min(a) > max(b):
            return "pH higher"
        return "within the spread"

    sched = ref["schedule"]["cost"]
    label = schedule_setting(ref["schedule_selection"])
    return (
        f"| {task.name} | {topology} | {fmt_range(ph, 4)} | {POLICY_NAMES[best]}: {fmt_range(base, 4)} | "
        f"{compare(ph, base)} | u = {ref['constant']['gain']:g}: {const:.4f} | "
        f"{compare(ph, [const])} | {label}: {sched:.4f} | {compare(ph, [sched])} |"
    )


def verdict_table(runs: Path, tasks: list[StudyTask]) -> str:
    head = (
        "| task | graph | pH test cost | best baseline (chosen on validation) | pH vs baseline | "
        "best constant gain (chosen on validation) | pH vs constant | "
        "best open-loop schedule (chosen on validation) | pH vs schedule |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
    )
    return head + "\n".join(verdict(runs, t, topo) for t in tasks for topo in t.topologies)


# --------------------------------------------------------------------------- figures
def fig_pareto(runs: Path, task: StudyTask, path: Path) -> Path | None:
    """Disagreement cost against control energy on test, per policy and effort weight."""
    if not task.betas:
        return None
    plt = pyplot()
    topo = task.pareto_topology
    fig, ax = plt.subplots(figsize=(6, 4))
    colours = {
        "ph": "tab:red",
        "distributed_mlp": "tab:blue",
        "centralised_mlp": "tab:green",
        "gru": "tab:orange",
    }
    base = task.config.env.beta
    done = set()
    for pol in task.pareto_policies:
        xs, ys, xe, ye = [], [], [], []
        for b in task.betas:
            ms = [
                test_metrics(runs, Entry(task.name, topo, pol, s, beta=None if b == base else b))
                for s in task.seeds
            ]
            ms = [m for m in ms if m is not None]
            if not ms:
                continue
            done.add(b)
            e = [m["control_energy"] for m in ms]
            d = [m["cost"] - m["effort"] for m in ms]
            xs.append(sum(e) / len(e))
            ys.append(sum(d) / len(d))
            xe.append([xs[-1] - min(e), max(e) - xs[-1]])
            ye.append([ys[-1] - min(d), max(d) - ys[-1]])
        if xs:
            ax.errorbar(
                xs,
                ys,
                xerr=list(zip(*xe, strict=True)),
                yerr=list(zip(*ye, strict=True)),
                marker="o",
                color=colours.get(pol, "k"),
                label=POLICY_NAMES[pol],
                capsize=2,
            )
    # the constant-gain family: one point per gain of the grid (a description, not a choice)
    cfg = reference_config(task, topo)
    pts = cached(
        Path(runs) / task.name / topo / "constant-family" / TEST_FILE,
        lambda: {
            f"{g:g}": measure(
                cfg, ConstantGain(cfg.env.n_agents, g), TEST_SEED, task.n_test, checks=False
            )
            for g in task.gains
            if g > 0
        },
    )
    family = [pts[g] for g in sorted(pts, key=float)]  # JSON keys: sort by the gain's value
    e = [m["control_energy"] for m in family]
    d = [m["cost"] - m["effort"] for m in family]
    ax.plot(e, d, "k.--", lw=0.8, label="constant gains")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("control energy int |u|^2 dt (test mean)")
    ax.set_ylabel("disagreement part of J (test mean)")
    shown = ", ".join(f"{b:g}" for b in sorted(done)) or "none trained yet"
    ax.set_title(f"{task.name}, {topo}: trained at effort weights {shown}", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig_r_bundles(runs: Path, task: StudyTask, path: Path) -> Path:
    """Test-mean r(t) on the cost's signal up to 5T: one line per training seed, per policy."""
    plt = pyplot()
    signal = task.config.env.cost_on
    cfg = task.config
    fig, axes = plt.subplots(1, len(task.topologies), figsize=(4.2 * len(task.topologies), 3.4))
    axes = [axes] if len(task.topologies) == 1 else list(axes)
    colours = [
        "k",
        "0.55",
        "tab:red",
        "tab:green",
        "tab:blue",
        "tab:purple",
        "tab:orange",
        "tab:brown",
    ]
    for ax, topo in zip(axes, task.topologies, strict=True):
        for (label, ms, _), colour in zip(_rows(runs, task, topo), colours, strict=False):
            for i, m in enumerate(ms):
                r = m[f"curve_r_{signal}"]
                t = [cfg.env.dt * k for k in range(len(r))]
                ax.plot(t, r, color=colour, lw=1, alpha=0.8, label=label if i == 0 else None)
        ax.axvline(cfg.horizon, color="k", lw=0.6, ls=":")
        ax.set_title(topo, fontsize=9)
        ax.set_xlabel("t")
        ax.set_ylabel(
            f"test-mean r(t) on the {'frequencies' if signal == 'frequency' else 'phases'}"
        )
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{task.name}: one line per training seed", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- the page
def _settings(task: StudyTask) -> str:
    cfg = task.config
    return (
        f"Training: {cfg.n_train} condition(s) per seed, seeds {list(task.seeds)}, {cfg.epochs} "
        f"epochs, lr {cfg.lr:g} ({cfg.lr_schedule}), batch {cfg.batch_size or cfg.n_train}; "
        f"validation {task.n_val} conditions (seed {VALIDATION_SEED}), test {task.n_test} "
        f"conditions (seed {TEST_SEED}); N = {cfg.env.n_agents}, plant `{cfg.env.plant}` "
        f"({cfg.env.integrator}), dt = {cfg.env.dt:.4g}, T = {cfg.horizon:g}, 5T = "
        f"{cfg.horizon * cfg.hold_factor:g}, beta = {cfg.env.beta:g}; pH: epsilon = "
        f"{cfg.epsilon:g}, step `{cfg.controller_step}`."
    )


def certificate_table(runs: Path, task: StudyTask, topology: str) -> str:
    """Per pH row: Theorem 2's bound beside the measured ``y -> u`` gain and ``dt max|lambda|``.

    Mean [min, max] over the training seeds (:func:`certify`); "gain <= bound" counts the seeds
    whose measured gain is within the bound with the stored energy (a covered step must keep it);
    "Euler region theta" is :func:`ph_policy.euler_region`'s ``theta`` (forward Euler at the task's
    ``dt`` certified below 1).
    """
    head = (
        "| controller | seeds | 1/epsilon | stored energy H(xi0) - min H | bound with it "
        "| measured gain, abs(y) = 1 | gain <= bound | dt max abs(lambda) | Euler region theta |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for label, ms, _ in _rows(runs, task, topology):
        certs = [m["certificate"] for m in ms if "certificate" in m]
        if not certs:
            continue
        kept = sum(c["gain"] <= c["bound"] * (1 + 1e-6) for c in certs)
        cells = [
            fmt_range([c["plain_bound"] for c in certs], 4),
            fmt_range([c["stored_energy"] for c in certs], 4),
            fmt_range([c["bound"] for c in certs], 4),
            fmt_range([c["gain"] for c in certs], 4),
            f"{kept} of {len(certs)}",
            fmt_range([c["dt_stiffness"] for c in certs], 3),
            fmt_range([c.get("euler_theta") for c in certs], 3),
        ]
        lines.append(f"| {label} | {len(certs)} | " + " | ".join(cells) + " |")
    return head + "\n".join(lines) if lines else ""


def _checks_block(runs: Path, task: StudyTask) -> str:
    """The checks of every row of a task, per graph (:func:`checks_page`)."""
    parts = []
    for topo in task.topologies:
        checks, _ = _table(runs, task, topo, _CHECKS)
        parts += [f"**{topo}**: test split, mean [min, max] over training seeds.", "", checks, ""]
    return "\n".join(parts).rstrip()


def _full_block(runs: Path, task: StudyTask) -> str:
    """The main metrics and certificates of every row of a task (the task's page)."""
    parts = [task.summary, "", _settings(task)]
    for topo in task.topologies:
        main, missing = _table(runs, task, topo, _MAIN)
        parts += ["", f"**{topo}**: test split, mean [min, max] over training seeds.", ""]
        parts += [main]
        cert = certificate_table(runs, task, topo)
        if cert:
            parts += ["", "Theorem 2 per pH controller (`ph_policy.certificate`):", "", cert]
        if missing:
            parts += ["", f"Not run yet (0 of {len(task.seeds)} seeds): {', '.join(missing)}."]
    return "\n".join(parts)


def _compact_table(runs: Path, task: StudyTask) -> str:
    """One row per policy, per graph the test cost and the cost relative to the zero gain's."""
    per_topo = {t: _relative(_rows(runs, task, t)) for t in task.topologies}
    grouped = ("constant gain", "best schedule")  # their settings differ by graph

    def key_of(label: str) -> str:
        return next((g for g in grouped if label.startswith(g)), label)

    labels: list[str] = []
    for rows in per_topo.values():
        for label, _, _ in rows:
            if key_of(label) not in labels:
                labels.append(key_of(label))
    head = "| policy | " + " | ".join(f"{t}: J | J / zero" for t in task.topologies) + " |"
    lines = [head, "|---" * (2 * len(task.topologies) + 1) + "|"]
    for key in labels:
        cells = []
        for rows in per_topo.values():
            found = [(label, ms) for label, ms, _ in rows if key_of(label) == key]
            if not found:  # not in this graph's plan
                cells += ["-", ""]
                continue
            if not found[0][1]:
                cells += ["not run", ""]
                continue
            label, ms = found[0]
            cost = fmt_range([m["cost"] for m in ms], 4)
            if key in grouped:
                cost = f"{label.removeprefix(key).strip(': ')}: {cost}"
            cells += [cost, fmt_range([m.get(RELATIVE) for m in ms], 3)]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def sweep_table(runs: Path, task: StudyTask) -> str:
    """Test cost ``J`` at every effort weight of the sweep (``task.betas``, on ``pareto_topology``).

    Per weight: the zero gain, the constant gain chosen on validation *at that weight*, and every
    policy trained at that weight (mean [min, max] over the training seeds; "not run" while a
    policy has no finished seed); ``"-"`` for a task without a sweep.
    """
    if not task.betas:
        return "-"
    topo, base = task.pareto_topology, task.config.env.beta
    pols = task.pareto_policies
    head = "| beta | zero gain | constant gain (chosen on validation) | "
    head += " | ".join(POLICY_NAMES[p] for p in pols) + " |\n" + "|---" * (3 + len(pols)) + "|\n"
    lines = []
    for b in task.betas:
        beta = None if b == base else b
        ref = reference_metrics(runs, task, topo, beta)
        cells = [f"{ref['zero']['cost']:.4f}"]
        cells.append(f"u = {ref['constant']['gain']:g}: {ref['constant']['cost']:.4f}")
        for pol in pols:
            ms = [test_metrics(runs, Entry(task.name, topo, pol, s, beta=beta)) for s in task.seeds]
            ms = [m["cost"] for m in ms if m is not None]
            cells.append(fmt_range(ms, 4) if ms else "not run")
        lines.append(f"| {b:g} | " + " | ".join(cells) + " |")
    return head + "\n".join(lines)


def _task_block(runs: Path, task: StudyTask, figures: Path, out: Path) -> tuple[str, list[Path]]:
    parts = [task.summary, "", _compact_table(runs, task)]
    written = []
    fig = fig_r_bundles(runs, task, figures / f"study_{task.name}_r.png")
    written.append(fig)
    parts += ["", f"![r(t) on the test split, {task.name}]({relative_path(fig, out)})"]
    pareto = fig_pareto(runs, task, figures / f"study_{task.name}_pareto.png")
    if pareto is not None:
        written.append(pareto)
        parts += [
            "",
            f"Effort sweep ({task.pareto_topology}): test cost `J` at each effort weight `beta`.",
            "",
            sweep_table(runs, task),
            "",
            f"![effort sweep, {task.name}]({relative_path(pareto, out)})",
        ]
    return "\n".join(parts), written


def tables_page(out: Path, task: str) -> Path:
    """The page of one task beside the results page: its tables and certificates."""
    return Path(out).with_name(f"results_{task}.md")


def checks_page(out: Path, task: str) -> Path:
    """The page of one task's checks (effort, sign flips, the accurate plant, the solver)."""
    return Path(out).with_name(f"results_{task}_checks.md")


def write_study(
    runs: Path,
    out: Path,
    figures: Path,
    tasks: list[str] | None = None,
    train_missing: bool = True,
    progress: bool = True,
    max_runs: int | None = None,
    workers: int = 1,
    engine: str = "processes",
    address: str | None = None,
    commit: bool = False,
) -> list[Path]:
    """Steps 1-4 of the module docstring; returns the files written.

    ``max_runs`` trains at most that many missing runs (in :func:`plan_entries`'s order) before writing;
    ``workers > 1`` trains them in that many processes (one thread each, without progress bars);
    ``engine="ray"`` dispatches them as Ray tasks instead, locally or on the cluster at ``address``
    (:func:`experiments.common.dispatch`). ``commit=True`` commits each run's small outputs to
    git as it finishes and again with its test reading, then the references and the validation
    readings (:class:`experiments.common.GitRecorder`; ``runs`` must be in a git work tree).
    """
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"--workers must be an integer >= 1, got {workers!r}")
    runs, out, figures = Path(runs), Path(out), Path(figures)
    names = list(TASKS) if not tasks else tasks
    for name in names:
        get_task(name)
    record = GitRecorder(runs) if commit else None

    def recorded(what: str):
        if record is None:
            return lambda e: None
        return lambda e: record([run_dir(runs, e)], f"Results: {run_dir(Path(), e)} {what}")

    if train_missing:
        missing = [e for e in plan_entries(names) if not (run_dir(runs, e) / METRICS_FILE).exists()]
        missing = missing if max_runs is None else missing[:max_runs]
        if parallel(workers, engine, len(missing)):
            job = functools.partial(ensure, runs, progress=False)
            dispatch(job, missing, workers, engine, address, on_done=recorded("trained"))
        else:
            for e in missing:
                ensure(runs, e, progress=progress)
                recorded("trained")(e)
    todo = [
        e
        for e in plan_entries(names)
        if (run_dir(runs, e) / METRICS_FILE).exists()
        and not (run_dir(runs, e) / TEST_FILE).exists()
    ]
    if parallel(workers, engine, 2):  # every run is trained: read the test split of each
        job = functools.partial(test_metrics, runs)
        dispatch(job, todo, workers, engine, address, on_done=recorded("tested"))
    else:
        for e in todo:
            test_metrics(runs, e)
            recorded("tested")(e)
    text = out.read_text() if out.exists() else "# Results\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    written, pages = [], []
    for name in names:  # the results page has the verdicts; each task's page its tables
        page = tables_page(out, name)
        body, figs = _task_block(runs, get_task(name), figures, page)
        full = page.read_text() if page.exists() else _TABLES_HEAD.format(task=name)
        full = replace_block(full, f"summary {name}", body)
        page.write_text(replace_block(full, f"task {name}", _full_block(runs, get_task(name))))
        checks = checks_page(out, name)
        text_c = checks.read_text() if checks.exists() else _CHECKS_HEAD.format(task=name)
        checks.write_text(
            replace_block(text_c, f"checks {name}", _checks_block(runs, get_task(name)))
        )
        written += figs
        pages += [page, checks]
    for name in names:
        text = replace_block(text, f"verdict {name}", verdict_table(runs, [get_task(name)]))
    out.write_text(text)
    if record is not None:  # the references and validation readings of the tables
        folders = [runs / name for name in names] + [run_dir(runs, e) for e in plan_entries(names)]
        record(folders, f"Results: references of {', '.join(names)}")
    return [out, *pages, *written]


_TABLES_HEAD = """# Results of {task}

The test tables of the benchmark's task `{task}` ([results.md](results.md)), generated by
`make results`: first one row per policy and graph, then per graph the main metrics and the
certificates of the pH controllers; the checks (control energy, sign flips, divergence, the
accurate-plant and first-order checks, the discrete-gradient solver's record) are on
[results_{task}_checks.md](results_{task}_checks.md).

<!-- BEGIN summary {task} -->
<!-- END summary {task} -->
"""

_CHECKS_HEAD = """# Results of {task}: the checks

Per graph and policy of the benchmark's task `{task}` ([results_{task}.md](results_{task}.md)),
generated by `make results`: control energy, `max |u|`, sign flips, divergence, the accurate
plant (10 RK4 steps per period under zero-order hold), the first-order model driven by the same
controller, and the discrete-gradient solver's failed solves.
"""

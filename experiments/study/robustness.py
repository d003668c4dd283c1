r"""What the guarantee buys: the benchmark's trained controllers under stress (docs/robustness.md).

``python -m experiments.study robustness`` (``make robustness``) takes the trained runs of one benchmark task
(:mod:`experiments.study.plan`; missing runs are trained first) and simulates every closed loop of every
graph of the task, for each training seed, under the scenarios below, from the first
:attr:`Budget.n_conditions` conditions of the task's **test** split (no choice is made on these
numbers; the references are the zero gain and the constant gain chosen on validation by
:func:`experiments.study.plan.choose_constant_gain`):

``nominal``
    the task as trained, for comparison;
``pulse``
    a plant disturbance ``w`` (added to ``x'`` of eq. (passive_kuramoto), to ``theta'`` of eq.
    (kuramoto)) on the first :data:`PULSE_STEPS` periods, ``w(t) = a d / sqrt(t_p)`` with ``d`` a
    random unit vector of ``R^N`` per condition, so that ``sqrt(int |w|^2 dt) = a`` (:data:`PULSE`);
``noise``
    persistent white disturbance, ``w_k ~ N(0, s^2)`` per node, held over each period
    (:data:`NOISE`);
``measurement``
    noise on the observation, ``y_k = x_k + v_k`` with ``v_k ~ N(0, s^2)`` (:data:`MEASUREMENT`);
``worst``
    the worst disturbance found by :func:`ph_policy.analysis.l2_gain` for each closed loop
    (:func:`kuramoto_loop`, from the synchronised state, over ``T``) at amplitude ``a``
    (:data:`WORST`): the loop's empirical gain, and the same signal applied from the test conditions;
``long``
    the horizon :data:`LONG` times the training one, without disturbance;
``weights``
    every trained weight tensor ``p`` replaced by ``p + s rms(p) n`` with ``n ~ N(0, 1)`` entrywise
    (``rms(p)`` replaced by 1 for an all-zero tensor), at scale ``s`` (:data:`PERTURB`), one draw
    per seed; the perturbed loop's empirical gain at amplitude 1, and, for the pH controller, its
    empirical ``y -> u`` gain times ``epsilon`` (at most 1 by Theorem 2, whatever the weights);
``transfer``
    the controllers of the task's first graph moved to graphs of another size
    (:data:`TRANSFER_SIZES`) and the task's other topologies, each target being the task's problem
    on that graph (its own ``K = coupling_scale K_c``) from its own test conditions. Only policies
    that can run on another graph move: the weight-shared pH controller
    (:class:`~ph_policy.SharedPortHamiltonianController`, trained here on the first graph with the
    task's settings), the distributed MLP and GRU where the target's degrees fit their padded
    neighbourhood (:meth:`~ph_policy.DistributedMLP.on_graph`), and the constant gains.

Every cell reports, at the end of the scenario's horizon, the order parameter on phases and on
frequencies (mean and worst over the conditions), ``max |x|`` over the run and the fraction of
conditions that diverged (a non-finite state, or one above :data:`~experiments.study.metrics.DIVERGED`).
Disturbances, noise and perturbations are drawn from generators seeded by :data:`STRESS_SEED` and
the scenario (the same draws for every policy).

What Theorem 2 covers here: the pH controller's ``y -> u`` map has L2 gain ``<= 1/epsilon`` plus the
stored-energy term ``H(xi_0) - min H`` for any weights. On the Kuramoto plants the control is a gain
on the coupling (``u`` multiplies the neighbour sum), so the plant is not a passive system from
``u`` to ``y`` and the theorem bounds the controller only, not the closed loop ``w -> y``: the
closed-loop columns are measurements, with no bound to compare them against. The power-grid plant
(docs/grids.md), where ``u`` is injected additively, is where the passivity theorem bounds the
closed loop.
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

from experiments.common import aggregate, cached, dispatch, parallel, relative_path, replace_block
from kuramoto_env.physics import order_parameter
from ph_policy import ConstantGain, ZeroGain
from ph_policy.analysis import l2_gain, stiffness
from train.closed_loop import LoopSystem, closed_loop_rollout
from train.direct import build_problem
from train.evaluation import load_policy_and_config
from train.figures import pyplot
from train.runio import METRICS_FILE, read_json

from .metrics import DIVERGED
from .plan import POLICY_NAMES, Entry, ensure, reference_config, run_dir, selected_gain
from .tasks import TEST_SEED, StudyTask, get_task

__all__ = [
    "Budget",
    "kuramoto_loop",
    "SCENARIOS",
    "perturb_weights",
    "scenario_rows",
    "stressed_rollout",
    "transfer_rows",
    "write_robustness",
]

STRESS_SEED = 70_000
"""Seed of the disturbances, noise and weight perturbations (not a split seed)."""
PULSE = (0.3, 1.0, 3.0)
"""L2 norms ``sqrt(int |w|^2 dt)`` of the pulse disturbance (per condition)."""
PULSE_STEPS = 5
"""Periods the pulse lasts."""
NOISE = (0.1, 0.3, 1.0)
"""Standard deviations of the persistent disturbance ``w_k`` (per node and period)."""
MEASUREMENT = (0.03, 0.1, 0.3)
"""Standard deviations of the measurement noise on ``y``."""
WORST = (0.3, 1.0, 3.0)
"""Amplitudes of the worst-case disturbance."""
LONG = 10
"""The long horizon, in training horizons."""
PERTURB = (0.1, 0.3, 1.0, 3.0)
"""Relative scales of the weight noise."""
TRANSFER_SIZES = (16, 256)
"""Network sizes of the transfer scenario (on the first graph's topology)."""
TRANSFER_POLICIES = ("shared_ph", "distributed_mlp", "gru")
"""Trained policies of the transfer scenario (each can run on another graph)."""

SCENARIOS = {
    "nominal": (0.0,),
    "pulse": PULSE,
    "noise": NOISE,
    "measurement": MEASUREMENT,
    "worst": WORST,
    "long": (float(LONG),),
    "weights": PERTURB,
}
"""Every scenario of :func:`scenario_rows` with its levels."""
IO_STEPS = ("euler", "discrete_gradient")
"""The pH controller's steps whose ``y -> u`` gain is measured."""


_SCENARIO_INDEX = {name: i for i, name in enumerate(SCENARIOS)}
_REFERENCES = ("zero", "constant")
_NAMES = {**POLICY_NAMES, "zero": "zero gain", "constant": "constant gain"}


@dataclass(frozen=True)
class Budget:
    """How much compute a study spends.

    Attributes:
        n_conditions: test conditions per scenario (the first draws of the test seed).
        gain_restarts, gain_iterations: of :func:`ph_policy.analysis.l2_gain` for each closed
            loop (``worst``) and each perturbed loop (``weights``).
        curve_level: index of the level of ``pulse`` whose mean ``r(t)`` is stored (the figure).
        perturbed_io_steps: the steps of :data:`IO_STEPS` whose ``y -> u`` gain is measured for
            perturbed pH weights (the trained weights get both). The discrete-gradient solve on
            strongly perturbed weights needs many period halvings and dominates the study's time.
    """

    n_conditions: int = 64
    gain_restarts: int = 3
    gain_iterations: int = 20
    curve_level: int = 1
    perturbed_io_steps: tuple[str, ...] = IO_STEPS


# --------------------------------------------------------------------------- simulation
@torch.no_grad()
def stressed_rollout(
    cfg,
    data,
    policy: nn.Module,
    n_steps: int,
    w: Tensor | None = None,
    noise: Tensor | None = None,
    cond=None,
) -> tuple[Tensor, Tensor]:
    """The closed loop of ``cfg`` (:func:`train.closed_loop.closed_loop_rollout`) under stress.

    The policy's ``cfg.controller_step``, the plant's ``cfg.env.integrator``; ``w_k``
    (``(n_steps, *B, N)`` or ``(n_steps, N)``, held over period ``k``) is added to the plant's
    input and the policy sees ``y_k = x_k + v_k`` with ``v = noise`` of the same shape. Starts from
    the test conditions of ``data`` unless ``cond`` is given.

    Returns:
        ``theta`` and ``x`` of shape ``(n_steps + 1, *B, N)``.
    """
    env = cfg.env
    cond = data.test if cond is None else cond
    shape = (n_steps, *cond.theta0.shape)
    per_step = {}
    for name, t in (("w", w), ("noise", noise)):
        if t is not None:
            if t.shape[0] < n_steps:
                raise ValueError(f"{name} has {t.shape[0]} steps, fewer than n_steps = {n_steps}")
            per_step[name] = t[:n_steps].expand(shape)
    ro = closed_loop_rollout(
        policy,
        data.plant.replace(integrator=env.integrator),
        cond.theta0,
        cond.x0,
        env.dt,
        n_steps,
        controller_step=cfg.controller_step,
        record=True,
        **per_step,
    )
    return ro.theta, ro.x


def _summary(theta: Tensor, x: Tensor) -> dict:
    """The cell's numbers from a trajectory ``(n + 1, B, N)`` (module docstring)."""
    bad = ~(torch.isfinite(theta) & torch.isfinite(x)).all(-1).all(0)
    bad |= (theta.abs().amax((0, -1)) > DIVERGED) | (x.abs().amax((0, -1)) > DIVERGED)
    out = {"diverged": float(bad.double().mean())}
    for signal, z in (("phase", theta[-1]), ("frequency", x[-1])):
        r = order_parameter(z)
        r = torch.where(torch.isfinite(r) & ~bad, r, torch.zeros_like(r))  # diverged: r = 0
        out[f"r_{signal}"] = float(r.mean())
        out[f"r_{signal}_min"] = float(r.min())
    finite = torch.where(torch.isfinite(x), x.abs(), torch.full_like(x, math.inf))
    out["x_max"] = float(finite.max())
    return out


def _generator(scenario: str, level: int) -> torch.Generator:
    return torch.Generator().manual_seed(STRESS_SEED + 100 * _SCENARIO_INDEX[scenario] + level)


def _normal(shape, gen: torch.Generator, like: Tensor) -> Tensor:
    return torch.randn(shape, generator=gen, dtype=torch.float64).to(like)


def perturb_weights(policy: nn.Module, scale: float, gen: torch.Generator) -> nn.Module:
    """A copy of ``policy`` with every parameter ``p`` replaced by ``p + scale rms(p) n``.

    ``n ~ N(0, 1)`` entrywise from ``gen``; ``rms(p)`` is taken as 1 for an all-zero tensor. For the
    pH controller every value of its parameters keeps Theorem 2's structure (``J`` skew,
    ``Lambda`` positive, ``alpha`` recomputed from ``G``); for the others it is just other weights.
    """
    out = copy.deepcopy(policy)
    with torch.no_grad():
        for p in out.parameters():
            rms = float(p.double().pow(2).mean().sqrt()) if p.numel() else 0.0
            p.add_(scale * (rms if rms > 0 else 1.0) * _normal(p.shape, gen, p))
    return out


def kuramoto_loop(cfg, data, policy: nn.Module) -> LoopSystem:
    """The closed loop as a system from the plant disturbance ``w`` to the frequency disagreement.

    From the synchronised state ``theta = x = 0`` with the policy's initial state; the output is
    ``x_{k+1} - mean_i x_{k+1, i}`` (the part of ``x`` the controller acts on; a common-mode ``w``
    only shifts every frequency alike and does not change ``r``). :func:`ph_policy.analysis.l2_gain`
    estimates its gain (from below).
    """
    like = data.test.x0
    rest = (like.new_zeros(like.shape[-1]), like.new_zeros(like.shape[-1]))
    return LoopSystem(
        policy,
        data.plant.replace(integrator=cfg.env.integrator),
        rest,
        cfg.controller_step,
        output=lambda theta, x: x - x.mean(-1, keepdim=True),
    )


def _loop_gain(cfg, problem, policy, amplitude: float, budget: Budget, iterations=None):
    loop = kuramoto_loop(cfg, problem, policy)
    return l2_gain(
        loop,
        cfg.n_steps,
        cfg.env.dt,
        amplitude=amplitude,
        restarts=budget.gain_restarts,
        iterations=budget.gain_iterations if iterations is None else iterations,
        seed=STRESS_SEED,
    )


def _io_gains(cfg, policy: nn.Module, budget: Budget, steps: tuple[str, ...] = IO_STEPS) -> dict:
    """``{"io_<step>": ratio * epsilon}`` of the pH controller's ``y -> u`` map, for both steps.

    Theorem 2 (continuous time) and its discrete-gradient counterpart give ``<= 1`` for any
    weights; forward Euler only approaches it as ``dt -> 0``. With ``"dt_lambda_max"``, ``dt``
    times :func:`ph_policy.stiffness` (``max |lambda|`` of the linearisation at ``xi = 0``).
    Empty for a policy without ``epsilon``.
    """
    if not hasattr(policy, "epsilon"):
        return {}
    out = {"dt_lambda_max": cfg.env.dt * stiffness(copy.deepcopy(policy).double())}
    for method in steps:
        est = l2_gain(
            policy,
            cfg.n_steps,
            cfg.env.dt,
            method=method,
            restarts=budget.gain_restarts,
            iterations=budget.gain_iterations,
            seed=STRESS_SEED,
        )
        out[f"io_{method}"] = est.ratio * float(policy.epsilon)
    return out


# --------------------------------------------------------------------------- one graph
def _scenario_cells(cfg, problem, policy, budget: Budget, trained: bool) -> dict:
    """Every scenario of :data:`SCENARIOS` for one closed loop: ``{scenario: [cell per level]}``."""
    n, steps, dt = budget.n_conditions, cfg.n_steps, cfg.env.dt
    like = problem.test.x0
    shape = (steps, n, like.shape[-1])
    run = functools.partial(stressed_rollout, cfg, problem)
    out: dict[str, list] = {}
    out["nominal"] = [{**_summary(*run(policy, steps)), **_io_gains(cfg, policy, budget)}]
    cells = []
    for i, a in enumerate(PULSE):
        d = _normal((n, like.shape[-1]), _generator("pulse", i), like)
        d = d / d.norm(dim=-1, keepdim=True)
        w = like.new_zeros(shape)
        w[:PULSE_STEPS] = a * d / math.sqrt(PULSE_STEPS * dt)
        theta, x = run(policy, steps, w=w)
        cell = _summary(theta, x)
        if i == budget.curve_level:
            cell["curve_r_frequency"] = [float(v) for v in order_parameter(x).mean(-1)]
            cell["curve_r_phase"] = [float(v) for v in order_parameter(theta).mean(-1)]
        cells.append(cell)
    out["pulse"] = cells
    out["noise"] = [
        _summary(*run(policy, steps, w=s * _normal(shape, _generator("noise", i), like)))
        for i, s in enumerate(NOISE)
    ]
    out["measurement"] = [
        _summary(*run(policy, steps, noise=s * _normal(shape, _generator("measurement", i), like)))
        for i, s in enumerate(MEASUREMENT)
    ]
    cells = []
    for a in WORST:
        est = _loop_gain(cfg, problem, policy, a, budget)
        w = est.signal.squeeze(-1)[:, None, :].expand(steps, n, like.shape[-1])
        cells.append({"gain": est.ratio, **_summary(*run(policy, steps, w=w))})
    out["worst"] = cells
    out["long"] = [_summary(*run(policy, LONG * steps))]
    cells = []
    for i, s in enumerate(PERTURB):
        if not trained:  # a reference has no weights: the nominal loop
            cells.append(dict(out["nominal"][0]))
            continue
        moved = perturb_weights(policy, s, _generator("weights", i))
        cell = _summary(*run(moved, steps))
        cell["gain"] = _loop_gain(cfg, problem, moved, 1.0, budget).ratio
        cells.append({**cell, **_io_gains(cfg, moved, budget, budget.perturbed_io_steps)})
    out["weights"] = cells
    return out


def _loops(runs: Path, task: StudyTask, topology: str):
    """``(name, seed, cfg, policy)`` of every closed loop of a graph: trained seeds, references."""
    for policy in task.policies:
        for seed in task.seeds:
            path = run_dir(runs, Entry(task.name, topology, policy, seed))
            if (path / METRICS_FILE).exists():
                cfg, pol = load_policy_and_config(path)
                yield policy, seed, cfg, pol
    cfg = reference_config(task, topology)
    n = cfg.env.n_agents
    yield "zero", None, cfg, ZeroGain(n)
    yield "constant", None, cfg, ConstantGain(n, selected_gain(runs, task, topology))


def scenario_rows(runs: Path, task: StudyTask, topology: str, budget: Budget = Budget()) -> dict:
    """Every scenario on one graph: ``{name: {"seeds": [...], scenario: [[cell per level] per seed]}}``."""
    rows: dict[str, dict] = {}
    for name, seed, cfg, policy in _loops(runs, task, topology):
        problem = build_problem(cfg, n_test=budget.n_conditions, test_seed=TEST_SEED)
        cells = _scenario_cells(cfg, problem, policy, budget, name not in _REFERENCES)
        row = rows.setdefault(name, {"seeds": []})
        row["seeds"].append(seed)
        for scenario, value in cells.items():
            row.setdefault(scenario, []).append(value)
    return rows


def transfer_rows(runs: Path, task: StudyTask, budget: Budget = Budget()) -> dict:
    """The ``transfer`` scenario: ``{target: {name: [cell per seed] or reason}}``.

    Targets are ``"<topology> N=<n>"``; the source is the task's first graph at its own size.
    """
    source = task.topologies[0]
    n0 = task.config.env.n_agents
    targets = [(source, n0)] + [(source, n) for n in TRANSFER_SIZES]
    targets += [(t, n0) for t in task.topologies[1:]]
    trained = []
    for policy in TRANSFER_POLICIES:
        for seed in task.seeds:
            path = ensure(runs, Entry(task.name, source, policy, seed), progress=False)
            trained.append((policy, seed, *load_policy_and_config(path)))
    gain = selected_gain(runs, task, source)
    out: dict[str, dict] = {}
    for topo, n in targets:
        key = f"{topo} N={n}"
        cfg = reference_config(task, source).replace(topology=topo, n_agents=n)
        problem = build_problem(cfg, n_test=budget.n_conditions, test_seed=TEST_SEED)
        cells: dict[str, list] = {}
        for policy, _, run_cfg, pol in trained:
            try:
                moved = pol.on_graph(problem.problem.comm_graph)
            except ValueError as err:
                cells[policy] = str(err)
                continue
            tcfg = run_cfg.replace(topology=topo, n_agents=n)
            cells.setdefault(policy, []).append(
                _summary(*stressed_rollout(tcfg, problem, moved, cfg.n_steps))
            )
        for name, ref in (("zero", ZeroGain(n)), ("constant", ConstantGain(n, gain))):
            cells[name] = [_summary(*stressed_rollout(cfg, problem, ref, cfg.n_steps))]
        out[key] = cells
    return out


# --------------------------------------------------------------------------- the study
def _study_dir(runs: Path, task: StudyTask) -> Path:
    return Path(runs) / "robustness" / task.name


def _job(runs: Path, task_name: str, budget: Budget, item: str) -> None:
    """One process's share: a graph's scenarios, or ``"transfer"``."""
    task = get_task(task_name)
    base = _study_dir(runs, task)
    if item == "transfer":
        cached(base / "transfer.json", lambda: transfer_rows(runs, task, budget))
    else:
        cached(base / f"{item}.json", lambda: scenario_rows(runs, task, item, budget))


def _agg(cells: list[dict], key: str) -> tuple[float, float, float]:
    """Mean, min and max of ``key`` over the cells that have it (NaN when none does)."""
    return aggregate([c.get(key) for c in cells])


def _fmt(cells: list[dict], key: str, digits: int = 4) -> str:
    mean, lo, hi = _agg(cells, key)
    if math.isnan(mean):
        return "-"
    spec = f".{digits}f" if key.startswith("r_") or key == "diverged" else f".{digits}g"
    if len(cells) == 1 or lo == hi:
        return f"{mean:{spec}}"
    return f"{mean:{spec}} [{lo:{spec}}, {hi:{spec}}]"


_COLUMNS = (
    ("r phase", "r_phase"),
    ("r frequency", "r_frequency"),
    ("worst r frequency", "r_frequency_min"),
    ("max abs x", "x_max"),
    ("diverged", "diverged"),
)


def _scenario_table(rows: dict, scenario: str, level: int, gain: bool) -> str:
    cols = list(_COLUMNS)
    if gain:
        cols.append(("closed-loop gain", "gain"))
    head = "| policy | " + " | ".join(c for c, _ in cols) + " |"
    lines = [head, "|" + "---|" * (len(cols) + 1)]
    for name, row in rows.items():
        cells = [per_seed[level] for per_seed in row[scenario]]
        lines.append(
            f"| {_NAMES.get(name, name)} | " + " | ".join(_fmt(cells, k) for _, k in cols) + " |"
        )
    return "\n".join(lines)


def _scenario_blocks(task: StudyTask, graphs: dict[str, dict]) -> str:
    parts = []
    for scenario, levels in SCENARIOS.items():
        for i, level in enumerate(levels):
            if scenario not in ("nominal", "long") and i != len(levels) - 1:
                continue  # the strongest level in the tables; every level in the figure
            title = {
                "nominal": "Nominal (the task as trained)",
                "pulse": f"Pulse disturbance, `|w|_2 = {level:g}` over {PULSE_STEPS} periods",
                "noise": f"Persistent disturbance, `w_k ~ N(0, {level:g}^2)`",
                "measurement": f"Measurement noise, `v_k ~ N(0, {level:g}^2)` on `y`",
                "worst": f"Worst disturbance found for each loop, `|w|_2 = {level:g}`",
                "long": f"Horizon {level:g} T, no disturbance",
                "weights": f"Weight noise at relative scale {level:g}",
            }[scenario]
            parts += [f"#### {title}", ""]
            for topo, rows in graphs.items():
                parts += [f"*{topo}*", ""]
                parts.append(_scenario_table(rows, scenario, i, scenario in ("worst", "weights")))
                parts.append("")
    return "\n".join(parts).rstrip()


def _transfer_table(transfer: dict) -> str:
    names = [*TRANSFER_POLICIES, *_REFERENCES]
    lines = ["| target | " + " | ".join(_NAMES.get(n, n) for n in names) + " |"]
    lines.append("|" + "---|" * (len(names) + 1))
    for target, cells in transfer.items():
        row = []
        for n in names:
            c = cells.get(n)
            if isinstance(c, str):
                row.append("cannot run: " + c.split(";")[0])
            elif c:
                r = _fmt(c, "r_frequency")
                div = _agg(c, "diverged")[0]
                row.append(r + (f" (diverged {div:.2f})" if div > 0 else ""))
            else:
                row.append("-")
        lines.append(f"| {target} | " + " | ".join(row) + " |")
    return "\n".join(lines)


_COLOURS = {
    "ph": "C0",
    "centralised_mlp": "C1",
    "distributed_mlp": "C2",
    "gru": "C3",
    "zero": "0.5",
    "constant": "k",
}


def fig_pulse(task: StudyTask, graphs: dict[str, dict], path: Path, budget: Budget) -> Path:
    """Mean ``r(t)`` on frequencies under the middle pulse: one panel per graph, a line per seed."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(graphs), figsize=(4 * len(graphs), 3.2), squeeze=False)
    dt = task.config.env.dt
    for ax, (topo, rows) in zip(axes[0], graphs.items(), strict=True):
        for name, row in rows.items():
            for j, per_seed in enumerate(row["pulse"]):
                curve = per_seed[budget.curve_level].get("curve_r_frequency")
                if curve is None:
                    continue
                t = [dt * k for k in range(len(curve))]
                label = _NAMES.get(name, name) if j == 0 else None
                ax.plot(t, curve, color=_COLOURS.get(name, "C4"), lw=1, label=label)
        ax.axvspan(0, PULSE_STEPS * dt, color="0.9")
        ax.set_title(topo)
        ax.set_xlabel("t")
    axes[0][0].set_ylabel("mean r on frequencies")
    axes[0][-1].legend(fontsize=7)
    amp = PULSE[budget.curve_level]
    fig.suptitle(f"{task.name}: pulse |w|_2 = {amp:g} (shaded), test conditions, every seed")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig_levels(task: StudyTask, graphs: dict[str, dict], path: Path) -> Path:
    """The final r against each scenario's level, and the closed-loop gain against weight noise.

    One column per graph; a line per policy (seed mean) with its seed range shaded.
    """
    plt = pyplot()
    panels = [
        ("pulse", "r_frequency", "pulse |w|_2"),
        ("noise", "r_frequency", "disturbance std"),
        ("measurement", "r_frequency", "measurement noise std"),
        ("worst", "gain", "worst-case |w|_2: closed-loop gain"),
        ("weights", "r_frequency", "weight noise scale"),
        ("weights", "gain", "weight noise scale: closed-loop gain"),
    ]
    fig, axes = plt.subplots(
        len(panels), len(graphs), figsize=(3.6 * len(graphs), 2.4 * len(panels)), squeeze=False
    )
    for col, (topo, rows) in enumerate(graphs.items()):
        for r_i, (scenario, key, xlabel) in enumerate(panels):
            ax = axes[r_i][col]
            levels = SCENARIOS[scenario]
            for name, row in rows.items():
                stats = [_agg([s[i] for s in row[scenario]], key) for i in range(len(levels))]
                if all(math.isnan(m) for m, _, _ in stats):
                    continue
                colour = _COLOURS.get(name, "C4")
                ax.plot(
                    levels,
                    [m for m, _, _ in stats],
                    "o-",
                    color=colour,
                    ms=3,
                    lw=1,
                    label=_NAMES.get(name, name),
                )
                ax.fill_between(
                    levels,
                    [lo for _, lo, _ in stats],
                    [hi for _, _, hi in stats],
                    color=colour,
                    alpha=0.2,
                    lw=0,
                )
            ax.set_xscale("log")
            ax.set_xticks(levels, [f"{v:g}" for v in levels])
            ax.minorticks_off()
            if key == "gain":
                ax.set_yscale("log")
            ax.set_xlabel(xlabel, fontsize=8)
            if col == 0:
                ax.set_ylabel("gain" if key == "gain" else "r frequency at T", fontsize=8)
            if r_i == 0:
                ax.set_title(topo)
    axes[0][-1].legend(fontsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _io_table(graphs: dict[str, dict]) -> str:
    """The pH controller's ``y -> u`` gain times ``epsilon``: worst over seeds, both steps."""
    lines = ["| graph | weights | " + " | ".join(f"{m} step" for m in IO_STEPS)]
    lines[0] += " | dt max abs lambda |"
    lines.append("|" + "---|" * (len(IO_STEPS) + 3))
    for topo, rows in graphs.items():
        row = rows.get("ph")
        if row is None:
            continue
        cases = [("trained", "nominal", 0)]
        cases += [(f"noise {s:g}", "weights", i) for i, s in enumerate(PERTURB)]
        for label, scenario, i in cases:
            cells = [per_seed[i] for per_seed in row[scenario]]
            worst = [max(c.get(f"io_{m}", math.nan) for c in cells) for m in IO_STEPS]
            worst.append(max(c.get("dt_lambda_max", math.nan) for c in cells))
            text = ["not measured" if math.isnan(v) else f"{v:.4g}" for v in worst]
            lines.append(f"| {topo} | {label} | " + " | ".join(text) + " |")
    return "\n".join(lines)


def write_robustness(
    runs: Path,
    out: Path,
    figures: Path,
    task_name: str = "paper-v1",
    topologies: tuple[str, ...] | None = None,
    budget: Budget = Budget(),
    workers: int = 1,
    engine: str = "processes",
    address: str | None = None,
) -> list[Path]:
    """Train what is missing, run every scenario (cached per graph), rewrite the page's blocks.

    ``topologies``: the task's graphs to stress (default all; the transfer targets are always the
    task's other graphs). The generated blocks of ``out`` (``<!-- BEGIN robustness <task> ...
    -->``) are replaced, the prose around them kept; they show every graph of the task whose
    scenarios are cached, so that graphs can be run by separate calls (with different budgets).
    ``workers``, ``engine``, ``address``: how the runs and the graphs' scenarios are dispatched
    (:func:`experiments.common.dispatch`). Returns the files written.
    """
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"--workers must be an integer >= 1, got {workers!r}")
    task = get_task(task_name)
    topologies = task.topologies if not topologies else tuple(topologies)
    unknown = sorted(set(topologies) - set(task.topologies))
    if unknown:
        raise ValueError(f"{task.name} is not run on {unknown}; its graphs are {task.topologies}")
    runs, out, figures = Path(runs), Path(out), Path(figures)
    source = task.topologies[0]
    needed = [
        Entry(task.name, t, p, s) for t in topologies for p in task.policies for s in task.seeds
    ]
    needed += [Entry(task.name, source, p, s) for p in TRANSFER_POLICIES for s in task.seeds]
    missing = [e for e in needed if not (run_dir(runs, e) / METRICS_FILE).exists()]
    if parallel(workers, engine, len(missing)):
        dispatch(functools.partial(ensure, runs, progress=False), missing, workers, engine, address)
    for e in missing:
        ensure(runs, e, progress=False)
    for t in {*topologies, source}:  # the constant gain is chosen before the processes need it
        selected_gain(runs, task, t)
    items = [*topologies, "transfer"]
    job = functools.partial(_job, runs, task.name, budget)
    if parallel(workers, engine, len(items)):
        dispatch(job, items, workers, engine, address)
    for item in items:
        job(item)
    base = _study_dir(runs, task)
    # every graph of the task whose scenarios exist (this call's and earlier calls')
    graphs = {
        t: read_json(base / f"{t}.json") for t in task.topologies if (base / f"{t}.json").exists()
    }
    transfer = read_json(base / "transfer.json")
    written = [
        fig_pulse(task, graphs, figures / f"robustness_{task.name}_pulse.png", budget),
        fig_levels(task, graphs, figures / f"robustness_{task.name}_levels.png"),
    ]
    cfg = task.config
    head = (
        f"Task `{task.name}` (N = {cfg.env.n_agents}, plant `{cfg.env.plant}`, dt = "
        f"{cfg.env.dt:.4g}, T = {cfg.horizon:g}, pH epsilon = {cfg.epsilon:g}, trained with the "
        f"`{cfg.controller_step}` step): the first {budget.n_conditions} conditions of the test "
        f"split (seed {TEST_SEED}), training seeds {list(task.seeds)}, mean [min, max] over seeds "
        f"of the mean over conditions; references without seeds. Empirical gains: "
        f"{budget.gain_restarts} restarts x {budget.gain_iterations} Adam steps of "
        f"`ph_policy.analysis.l2_gain` (lower bounds of the gain)."
    )
    tag = f"robustness {task.name}"
    text = out.read_text() if out.exists() else "# Robustness\n"
    text = replace_block(text, f"{tag} setup", head)
    text = replace_block(text, f"{tag} io", _io_table(graphs))
    pages = []
    for topo, rows in graphs.items():  # a page per graph: every scenario's table
        page = tables_page(out, task.name, topo)
        body = page.read_text() if page.exists() else _TABLES_HEAD.format(task=task.name, topo=topo)
        body = replace_block(body, f"{tag} {topo} tables", _scenario_blocks(task, {topo: rows}))
        page.parent.mkdir(parents=True, exist_ok=True)
        page.write_text(body)
        pages.append(page)
    links = "\n".join(
        f"- [{topo}]({relative_path(p, out)})" for topo, p in zip(graphs, pages, strict=True)
    )
    text = replace_block(text, f"{tag} tables", f"Every scenario's table, per graph:\n\n{links}")
    text = replace_block(text, f"{tag} transfer", _transfer_table(transfer))
    figs = "\n\n".join(
        [
            f"![r(t) under a pulse disturbance, {task.name}]({relative_path(written[0], out)})",
            f"![r and gains against stress level, {task.name}]({relative_path(written[1], out)})",
        ]
    )
    text = replace_block(text, f"{tag} figures", figs)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return [out, *pages, *written]


def tables_page(out: Path, task: str, topology: str) -> Path:
    """The page beside ``out`` with every scenario's table of one graph of a task."""
    return Path(out).with_name(f"robustness_{task}_{topology}.md")


_TABLES_HEAD = """# Robustness of {task} on {topo}: every scenario

The stress scenarios of [robustness.md](robustness.md) for the task `{task}` on the graph `{topo}`,
generated by `make robustness`: mean [min, max] over the training seeds of the mean over the test
conditions, at the strongest level of each scenario.
"""

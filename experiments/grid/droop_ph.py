r"""pH beside a learned droop channel on the grid, against droop and per-machine droop, under stress.

The controller (:class:`DroopPH`) is the ``grid`` preset's pH controller (discrete-gradient step)
plus a static channel, a per-machine droop ``k_i = k_i^0 exp(l_i)`` with learned ``l_i``::

    u_c = G^T dH/dxi + k * y          (the plant receives -u_c; y = theta', rad/s)

Both parts are passive (the pH part for any weights, eq. (Controller); the droop part because
``k_i >= 0`` for every ``l_i``), so the sum is, and the swing loop's dissipation inequality holds
with the droop's damping added to the machines' (``S`` the swing storage, ``H`` the controller's)::

    d(S + H)/dt <= w^T y - sum_i (D_i + k_i) y_i^2 - epsilon |u_pH|^2 <= w^T y - delta_k |y|^2,
    delta_k = min_i (D_i + k_i),

which gives the closed-loop gain bound of :func:`train.metrics.swing_gain` with ``delta_k`` in
place of ``min_i D_i`` (:func:`ph_policy.analysis.theorem2_bound`): a bound that takes the
droop's damping into account, for droop, per-machine droop and :class:`DroopPH` alike.

For one grid task the script trains, with the recipe of
:func:`experiments.grid.references.train_policy` (Adam, cosine schedule, clipping, the kept
epoch of lowest validation cost; learning rate chosen on validation from
:data:`~experiments.grid.common.LRS` with seed 0, then seeds 0-2):

- the per-machine droop (:class:`~experiments.grid.references.LearnedDroop`),
- the plain pH controller,
- :class:`DroopPH`, its droop started at the uniform droop chosen on validation,
- :class:`DroopPH` with a floor, its droop kept at or above that uniform droop,
- the distributed MLP (the ``grid`` preset's, the unstructured baseline; no passivity bound),

and evaluates them and the uniform droop on the test split under the scenarios of
:data:`SCENARIOS` (the test conditions with their events scaled: nominal, twice and three times
the event, and the event with its sign reversed, a loss of load instead of generation: an
over-frequency event that training never saw), and the nominal event switched on at a random
period of the horizon's first half (:func:`delayed_event`). Per scenario: mean ``J``, the worst mean-frequency
nadir and peak (Hz), and the share of conditions with a machine more than 2 Hz from nominal, or
whose state is not finite. Seed 0's closed-loop gain of every loop is measured against both bounds.
Every trained policy is kept (:func:`policy_path`); ``--stress`` runs the kept ones, without
training, on :data:`EXTRA`: the plant with its transfer conductances (the lossy model), a line
outage, perturbed weights and communication links down.

    python -m experiments.grid.droop_ph --task grid39-trip-v1            # results/grid/<task>.json
    python -m experiments.grid.droop_ph --stress grid39-trip-v1          # the kept policies, EXTRA
    python -m experiments.grid.droop_ph --render docs/grid_references.md  # the tables, from the files
    python -m experiments.grid.droop_ph --render-stress docs/grid_stress.md  # the --stress tables
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import os
import platform
import time
from pathlib import Path

import networkx as nx
import torch
from torch import Tensor, nn

from experiments.common import replace_block
from ph_policy import DistributedMLP, Droop, PortHamiltonianController
from ph_policy.analysis import theorem2_bound

from .common import GRID_TASKS, LRS, TRAIN_SEEDS, GridStudy
from .references import EPOCHS, WIDE_KAPPAS, LearnedDroop, train_policy

SCENARIOS = {"nominal": 1.0, "event x2": 2.0, "event x3": 3.0, "sign reversed": -1.0}
"""The test events' scale per scenario."""
RANDOM_TIME = "random time"
"""The scenario of the nominal events switched on at a random time (:func:`delayed_event`)."""
STRESS_SEED = 7
"""Seed of the random event times."""
BEYOND_HZ = 2.0
"""A machine this far from nominal frequency (Hz) counts as an excursion."""
FLOOR_START = -4.0
"""``l_i`` at the start of a floored channel (``k = k^0 (1 + e^-4)``, about ``1.018 k^0``)."""
RESULTS = Path("results/grid")
"""Where each task's numbers are kept (one JSON file per task, committed)."""
POLICY_DIR = "policies"
"""Under :data:`RESULTS`: ``<task>/<policy>-seed<k>.pt``, each trained policy's ``state_dict``."""


class DroopPH(nn.Module):
    """A pH controller plus a learned per-machine droop channel (module docstring).

    Args:
        ph: the :class:`~ph_policy.PortHamiltonianController` (trained with this module).
        k0: the droop gains ``k^0`` the channel starts from, ``(N,)``, ``>= 0``.
        floor: keep ``k_i >= k_i^0`` (``k_i = k_i^0 (1 + exp(l_i))``, started at ``l_i`` =
            :data:`FLOOR_START`, about ``1.02 k^0``): the channel cannot fall below the droop.
    """

    def __init__(self, ph: nn.Module, k0: Tensor, floor: bool = False):
        super().__init__()
        self.ph, self.floor = ph, bool(floor)
        self.register_buffer("k0", torch.as_tensor(k0, dtype=torch.float64))
        start = FLOOR_START if self.floor else 0.0
        self.log_k = nn.Parameter(torch.full_like(self.k0, start))
        self.state_dim, self.step_method = ph.state_dim, ph.step_method

    def gains(self) -> Tensor:
        """``k_i = k_i^0 exp(l_i)``, or with the floor ``k_i = k_i^0 (1 + exp(l_i)) >= k_i^0``."""
        factor = torch.exp(self.log_k)
        return self.k0 * (1.0 + factor if self.floor else factor)

    def structure(self):
        """The pH part's structure (computed once per rollout)."""
        return self.ph.structure()

    def initial_state(self, *args, **kwargs) -> Tensor:
        """The pH part's initial state."""
        return self.ph.initial_state(*args, **kwargs)

    def hamiltonian(self, xi: Tensor) -> Tensor:
        """The pH part's ``H`` (the droop channel stores nothing)."""
        return self.ph.hamiltonian(xi)

    def step(self, state, y, dt, method=None, structure=None):
        """The pH step with the droop's output added."""
        xi, u = self.ph.step(state, y, dt, method=method, structure=structure)
        return xi, u + self.gains().to(y)[:, None] * y

    def dynamics(self, state, y, structure=None):
        """The pH dynamics with the droop's output added."""
        xi_dot, u = self.ph.dynamics(state, y, structure)
        return xi_dot, u + self.gains().to(y)[:, None] * y


def scaled(cond, factor: float):
    """The conditions with their event scaled by ``factor``."""
    return dataclasses.replace(cond, w=None if cond.w is None else factor * cond.w)


def delayed_event(study: GridStudy, cond) -> Tensor | None:
    """The event of each condition switched on at a random period of the horizon's first half.

    ``(n_steps, S, N)``: the held event (or the fluctuation) times ``1[k >= k_s]``, ``k_s`` drawn
    uniformly from ``0 .. n_steps // 2`` per condition by a generator seeded with
    :data:`STRESS_SEED` (the same starts for every policy).
    """
    n = study.n_steps
    w = cond.disturbance(n, study.dt)
    if w is None:
        return None
    if w.dim() == 2:
        w = w.expand(n, *w.shape)
    gen = torch.Generator().manual_seed(STRESS_SEED)
    start = torch.randint(0, n // 2 + 1, (len(cond),), generator=gen)
    on = (torch.arange(n)[:, None] >= start[None, :]).to(w.dtype)
    return w * on[..., None]


def _summary(m: dict) -> dict:
    """One scenario's numbers from :func:`train.metrics.grid_metrics` of every condition."""
    finite = torch.isfinite(m["cost"])
    beyond = (m["max_dev_hz"] > BEYOND_HZ) | ~finite
    mean_cost = float(m["cost"].mean())
    return {
        "cost": mean_cost if math.isfinite(mean_cost) else None,
        "nadir_hz": float(m["nadir_hz"][finite].min()) if finite.any() else None,
        "beyond": float(beyond.double().mean()),
        "not_finite": float((~finite).double().mean()),
    }


@torch.no_grad()
def scenario_metrics(study: GridStudy, policy) -> dict:
    """Every scenario's numbers on the test split (module docstring)."""
    test = study.data.test
    runs = {name: study.metrics(policy, scaled(test, f)) for name, f in SCENARIOS.items()}
    runs[RANDOM_TIME] = study.metrics(policy, test, w=delayed_event(study, test))
    return {name: _summary(m) for name, m in runs.items()}


def _check_recorded(study: GridStudy, policy, recorded: dict, what: str) -> None:
    """Raise ``RuntimeError`` unless ``policy``'s nominal test ``J`` is exactly ``recorded``'s."""
    got = _summary(study.metrics(policy, study.data.test))["cost"]
    if got != recorded["nominal"]["cost"]:
        raise RuntimeError(
            f"{study.task.name}: {what} gives test J {got!r}, the file records "
            f"{recorded['nominal']['cost']!r}"
        )


def noisy(policy: nn.Module, sigma: float, seed: int = STRESS_SEED) -> nn.Module:
    """A copy of ``policy`` with every trained number multiplied by ``1 + sigma * e``, ``e ~ N(0, 1)``.

    Every parameter (the pH weights, the MLP's) and the gains of every droop channel
    (:class:`~ph_policy.Droop`'s ``gains``, :class:`DroopPH`'s ``k0``, which scales its learned
    gains); the channels' log-factors are left alone, so a droop gain is perturbed once. One
    generator seeded with ``seed``, in ``state_dict`` order. The pH part keeps its certificate for
    any weights; a droop gain stays ``>= 0`` while ``1 + sigma e > 0``.
    """
    out = copy.deepcopy(policy)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in out.state_dict(keep_vars=True).items():
            leaf = name.rsplit(".", 1)[-1]
            trained = isinstance(t, nn.Parameter) and leaf not in ("log_k", "log_factor")
            if trained or leaf in ("gains", "k0"):
                e = torch.randn(t.shape, generator=gen, dtype=torch.float64).to(t)
                t.mul_(1.0 + sigma * e)
    return out


WEIGHT_NOISE = (0.1, 0.3)
"""The relative weight noise ``sigma`` of the stress scenarios (:func:`noisy`)."""
LINK_FAILURE = 0.2
"""The share of communication links down in the ``links down`` scenario (:func:`failed_links`)."""


def failed_links(graph: nx.Graph, share: float, seed: int = STRESS_SEED) -> list[tuple[int, int]]:
    """``round(share |E|)`` links of ``graph`` drawn without replacement by a seeded generator."""
    edges = sorted(tuple(sorted(e)) for e in graph.edges())
    k = round(share * len(edges))
    pick = torch.randperm(len(edges), generator=torch.Generator().manual_seed(seed))[:k]
    return [edges[i] for i in sorted(pick.tolist())]


def links_down(policy: nn.Module, graph: nx.Graph, failed) -> nn.Module:
    """``policy`` with the communication links ``failed`` down (both directions).

    The pH controller loses the blocks ``G_ij`` and ``G_ji`` of each link (agent ``i`` neither
    hears ``y_j`` nor sends ``dH_i`` to ``j``): a pH controller of other weights, its structure
    (``alpha``) recomputed from the remaining ``G``, so Theorem 2 still holds. The distributed
    MLP runs on the graph without those links (:meth:`~ph_policy.DistributedMLP.on_graph`: the
    neighbour is seen as absent, through the mask). The droops do not communicate.
    """
    if isinstance(policy, Droop):
        return policy
    if isinstance(policy, DroopPH):
        out = copy.deepcopy(policy)
        out.ph = links_down(policy.ph, graph, failed)
        return out
    if isinstance(policy, PortHamiltonianController):
        out = copy.deepcopy(policy)
        pairs = {(a, b) for a, b in failed} | {(b, a) for a, b in failed}
        down = [(int(r), int(c)) in pairs for r, c in zip(out.row, out.col, strict=True)]
        with torch.no_grad():
            out.G[torch.tensor(down)] = 0.0
        return out
    if isinstance(policy, DistributedMLP):
        kept = graph.copy()
        kept.remove_edges_from(failed)
        return policy.on_graph(kept)
    raise TypeError(f"no communication fault for a {type(policy).__name__}")


EXTRA = (
    "lossy",
    "lossy, event x2",
    "line trip",
    *(f"weights {s:.0%}" for s in WEIGHT_NOISE),
    f"links {LINK_FAILURE:.0%} down",
    "no communication",
    "no communication, 5 ms",
)
"""The scenarios run on the kept policies (:func:`stress_task`): the nominal events on the lossy
plant (:meth:`GridStudy.lossy_plant`), twice the event there, the nominal events with the most
loaded line tripped (:meth:`GridStudy.tripped_plant`), with the weights perturbed by
:data:`WEIGHT_NOISE`, with :data:`LINK_FAILURE` of the communication links down, with every
link down (:func:`links_down`), and with every link down at a sampling period :data:`FINER`
times shorter (the same horizon, the same events; the controller's step at the shorter period):
whether a failure comes from the sampling or from the continuous-time loop."""
FINER = 10
"""The sampling period of the last scenario is the task's divided by this (50 ms -> 5 ms)."""


@torch.no_grad()
def extra_metrics(study: GridStudy, policy: nn.Module, lossy, tripped, names=EXTRA) -> dict:
    """The numbers of the scenarios ``names`` of :data:`EXTRA` on the test split for one policy.

    ``lossy``, ``tripped``: the plants of those scenarios.
    """
    test = study.data.test
    graph = study.data.comm_graph
    noise = dict(zip(EXTRA[3:5], WEIGHT_NOISE, strict=True))
    links = dict(zip(EXTRA[5:7], (LINK_FAILURE, 1.0), strict=True))
    out = {}
    for name in names:
        if name == "lossy":
            m = study.metrics(policy, test, plant=lossy)
        elif name == "lossy, event x2":
            m = study.metrics(policy, scaled(test, 2.0), plant=lossy)
        elif name == "line trip":
            m = study.metrics(policy, test, plant=tripped)
        elif name in noise:
            m = study.metrics(noisy(policy, noise[name]), test)
        elif name in links:
            m = study.metrics(links_down(policy, graph, failed_links(graph, links[name])), test)
        elif name == "no communication, 5 ms":
            alone = links_down(policy, graph, failed_links(graph, 1.0))
            m = study.metrics(alone, test, study.n_steps * FINER, dt=study.dt / FINER)
        else:
            raise ValueError(f"unknown stress scenario {name!r}; choose from {EXTRA}")
        out[name] = _summary(m)
    return out


def _recorded(name: str, results_dir: Path) -> tuple[dict, GridStudy, Tensor]:
    """The results file of task ``name``, its study, and the uniform droop's gains it chose."""
    path = results_dir / f"{name}.json"
    if not path.exists():
        raise FileNotFoundError(f"no results for {name} at {path}: run --task {name} first")
    results = json.loads(path.read_text())
    study = GridStudy.of(name)
    return results, study, Droop.from_kappa(study.grid, results["kappa"]).gains


def restore_policies(name: str, results_dir: Path = RESULTS, policies=None) -> None:
    """Train again the kept policies of a task whose numbers are there but whose files are not.

    Each label of ``policies`` in ``results_dir/<task>.json`` is trained with seeds 0-2 at the
    learning rate that file records (no search: the choice was made on validation when the file
    was written), with the file's epochs, and kept (:func:`policy_path`). The numbers are not
    written again: each retrained policy's nominal test cost must equal the recorded one,
    exactly, or a ``RuntimeError`` says which differs (the training is bitwise reproducible).
    """
    results, study, k0 = _recorded(name, results_dir)
    for label in POLICIES if policies is None else policies:
        entry = results["policies"][label]
        for seed, recorded in zip(TRAIN_SEEDS, entry["scenarios"], strict=True):
            policy = make_policy(study, label, seed, k0)
            trained = train_policy(study, policy, seed, entry["lr"], results["epochs"])[0]
            _check_recorded(study, trained, recorded, f"{label} seed {seed} retrained")
            save_policy(policy_path(results_dir, name, label, seed), trained)
        print(f"{name}: {label} restored (lr {entry['lr']:g})", flush=True)


def stress_task(name: str, results_dir: Path = RESULTS) -> dict:
    """:data:`EXTRA` for every kept policy of task ``name``: no training, the files of ``--task``.

    Reads ``results_dir/<task>.json`` and the policies of :func:`policy_path` (each must give
    the nominal test cost the file records, exactly, or a ``RuntimeError`` says which does not),
    adds each policy's ``"extra"`` (one entry per seed; the uniform droop: one; only the
    scenarios the file does not have yet) and the tripped line, and returns the updated results.
    """
    results, study, k0 = _recorded(name, results_dir)
    lossy = study.lossy_plant()
    tripped, line = study.tripped_plant()
    results["tripped_line"] = line
    for label, entry in results["policies"].items():
        if label == "droop":
            kept = [Droop(k0)]
        else:
            seeds = TRAIN_SEEDS[: len(entry["scenarios"])]
            kept = [
                load_policy(study, label, s, k0, policy_path(results_dir, name, label, s))
                for s in seeds
            ]
        for seed, p, recorded in zip(TRAIN_SEEDS, kept, entry["scenarios"], strict=False):
            _check_recorded(study, p, recorded, f"the kept {label} of seed {seed}")
        done = entry.get("extra", [{} for _ in kept])
        for have, p in zip(done, kept, strict=True):
            missing = [n for n in EXTRA if n not in have]
            have.update(extra_metrics(study, p, lossy, tripped, missing))
        entry["extra"] = done
    return results


def gain_check(study: GridStudy, policy, gains: Tensor | None, iterations: int) -> dict:
    """The measured closed-loop gain against the passivity bound, with and without the droop's damping."""
    g = study.gain(policy, iterations=iterations)
    damping = study.damping
    delta_k = float((damping + (0 if gains is None else gains)).min())
    tight = theorem2_bound(delta_k, 1.0, g["storage_drop"])
    return {"gain": g["gain"], "bound": g["bound"], "bound_with_droop": tight}


POLICIES = (
    "per-machine droop",
    "pH",
    "pH + droop channel",
    "pH + droop floor",
    "distributed MLP",
)
"""The trained policies, in the tables' order."""
PASSIVE = {"droop", "per-machine droop", "pH", "pH + droop channel", "pH + droop floor"}
"""The policies the passivity bound covers (the MLP has none)."""


def policy_path(results: Path, task: str, label: str, seed: int) -> Path:
    """Where the trained ``label`` of ``task`` and ``seed`` is kept (:data:`POLICY_DIR`)."""
    slug = label.replace(" + ", "-").replace(" ", "-").lower()
    return results / POLICY_DIR / task / f"{slug}-seed{seed}.pt"


def make_policy(study: GridStudy, label: str, seed: int, k0: Tensor) -> nn.Module:
    """The untrained policy ``label`` of :data:`POLICIES` for ``seed``, its droop from ``k0``."""
    if label == "per-machine droop":
        return LearnedDroop(k0)
    if label == "pH":
        return study.policy("ph", seed)
    if label in ("pH + droop channel", "pH + droop floor"):
        return DroopPH(study.policy("ph", seed), k0, floor=label == "pH + droop floor")
    if label == "distributed MLP":
        return study.policy("distributed_mlp", seed)
    raise ValueError(f"unknown policy {label!r}; choose one of {POLICIES}")


def save_policy(path: Path, policy: nn.Module) -> None:
    """Write ``policy``'s ``state_dict`` to ``path`` atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(policy.state_dict(), tmp)
    os.replace(tmp, path)


def load_policy(study: GridStudy, label: str, seed: int, k0: Tensor, path: Path) -> nn.Module:
    """The trained ``label`` kept at ``path`` (:func:`save_policy`), ready to evaluate."""
    if not path.exists():
        raise FileNotFoundError(f"no trained policy at {path}: run --task {study.task.name} first")
    state = torch.load(path, weights_only=True)
    policy = Droop(torch.zeros_like(k0)) if label == "per-machine droop" else None
    if policy is None:
        policy = make_policy(study, label, seed, k0)
    policy.load_state_dict(state)
    return policy.eval()


def run_task(
    name: str,
    epochs: int,
    iterations: int,
    policies=POLICIES,
    previous=None,
    results_dir: Path = RESULTS,
) -> dict:
    """Train, test and stress the ``policies`` of one task (module docstring).

    ``previous``: an earlier result of the same task and epochs whose other policies are kept.
    Each trained policy is written to :func:`policy_path` under ``results_dir``.
    """
    t0 = time.perf_counter()
    study = GridStudy.of(name)
    kappa, _ = study.choose_droop(WIDE_KAPPAS)
    droop = Droop.from_kappa(study.grid, kappa)
    k0 = droop.gains

    def maker(label):
        return lambda seed: make_policy(study, label, seed, k0)

    makers = {label: maker(label) for label in POLICIES}
    results: dict = {"task": name, "kappa": kappa, "epochs": epochs, "policies": {}}
    if previous is not None:
        if (previous["task"], previous["epochs"], previous["kappa"]) != (name, epochs, kappa):
            raise ValueError(f"{name}: the kept results are of other settings; run every policy")
        results["policies"] = previous["policies"]
    results["policies"]["droop"] = {"scenarios": [scenario_metrics(study, droop)]}
    results["policies"]["droop"]["gain"] = gain_check(study, droop, k0, iterations)
    for label in policies:
        make = makers[label]
        by_lr = {
            lr: train_policy(study, make(TRAIN_SEEDS[0]), TRAIN_SEEDS[0], lr, epochs) for lr in LRS
        }
        lr = min(by_lr, key=lambda v: by_lr[v][1])
        trained = {TRAIN_SEEDS[0]: by_lr[lr][0]}
        for seed in TRAIN_SEEDS[1:]:
            trained[seed] = train_policy(study, make(seed), seed, lr, epochs)[0]
        for seed, p in trained.items():
            save_policy(policy_path(results_dir, name, label, seed), p)
        first = trained[TRAIN_SEEDS[0]]
        channel = first.gains if isinstance(first, Droop) else None
        if isinstance(first, DroopPH):
            channel = first.gains().detach()
        entry = {
            "lr": lr,
            "validation_by_lr": {str(k): v[1] for k, v in by_lr.items()},
            "scenarios": [scenario_metrics(study, p) for p in trained.values()],
            "gain": gain_check(study, first, channel, iterations),
        }
        if channel is not None:
            entry["droop_factor"] = [float((channel / k0).min()), float((channel / k0).max())]
        results["policies"][label] = entry
        results["policies"] = {
            k: results["policies"][k] for k in ("droop", *POLICIES) if k in results["policies"]
        }
        print(f"{name}: {label} done (lr {lr:g}), {time.perf_counter() - t0:.0f} s", flush=True)
    results["seconds"] = time.perf_counter() - t0
    return results


def _cell(values: list, digits: int = 4, pct: bool = False) -> str:
    v = [x for x in values if x is not None]
    if not v:
        return "not finite"
    f = (lambda x: f"{100 * x:.0f} %") if pct else (lambda x: f"{x:.{digits}g}")
    if len(v) == 1 or max(v) == min(v):
        return f(v[0])
    return f"{f(sum(v) / len(v))} [{f(min(v))}, {f(max(v))}]"


def render(results: list[dict]) -> str:
    """The tables of the page (one per task), from :func:`run_task`'s results."""
    parts = []
    for r in results:
        lines = [
            f"**{r['task']}** (uniform droop kappa = {r['kappa']:g} chosen on validation; "
            f"trained policies: mean [min, max] over seeds 0-2, {r['epochs']} epochs):",
            "",
            "| policy | lr | " + " | ".join(f"{s}: J" for s in (*SCENARIOS, RANDOM_TIME)) + " | "
            "x2: worst nadir (Hz) | x2: beyond 2 Hz | reversed: beyond 2 Hz | "
            "gain (seed 0) | bound, min D | bound, min (D + k) |",
            "|---" * (len(SCENARIOS) + 9) + "|",
        ]
        ordered = [(k, r["policies"][k]) for k in ("droop", *POLICIES) if k in r["policies"]]
        for label, p in ordered:
            sc = p["scenarios"]
            cells = [_cell([s[name]["cost"] for s in sc]) for name in SCENARIOS]
            timed = [s[RANDOM_TIME]["cost"] for s in sc if RANDOM_TIME in s]
            cells.append(_cell(timed) if timed else "not run")
            cells.append(_cell([s["event x2"]["nadir_hz"] for s in sc], 3))
            cells.append(_cell([s["event x2"]["beyond"] for s in sc], pct=True))
            cells.append(_cell([s["sign reversed"]["beyond"] for s in sc], pct=True))
            g = p["gain"]
            cells.append(f"{g['gain']:.3g}")
            if label in PASSIVE:
                cells += [f"{g['bound']:.3g}", f"{g['bound_with_droop']:.3g}"]
            else:
                cells += ["none (not passive)", "none"]
            lr = f"{p['lr']:g}" if "lr" in p else "-"
            lines.append(f"| {label} | {lr} | " + " | ".join(cells) + " |")
        factors = [
            f"{label}: {p['droop_factor'][0]:.2f}-{p['droop_factor'][1]:.2f}"
            for label, p in ordered
            if "droop_factor" in p
        ]
        lines += [
            "",
            "Learned droop gains over the uniform droop's (seed 0): " + "; ".join(factors),
        ]
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


def render_stress(results: list[dict]) -> str:
    """The tables of :data:`EXTRA` (one per task with :func:`stress_task`'s numbers)."""
    parts = []
    for r in results:
        ordered = [(k, r["policies"][k]) for k in ("droop", *POLICIES) if k in r["policies"]]
        if ordered and all("extra" in p for _, p in ordered):
            parts.append("\n".join([f"**{r['task']}**", "", *_extra_table(r, ordered)]))
    return "\n\n".join(parts) if parts else "No task has been run with `--stress` yet."


def _extra_table(r: dict, ordered: list) -> list[str]:
    """The kept policies' table of :data:`EXTRA` (:func:`stress_task`)."""
    lines = [
        f"The kept policies (mean [min, max] over seeds 0-2); {r['tripped_line']} tripped:",
        "",
        "| policy | nominal: J | " + " | ".join(f"{s}: J" for s in EXTRA) + " | "
        "lossy x2: beyond 2 Hz | line trip: beyond 2 Hz | weights 30%: beyond 2 Hz | "
        + " | ".join(f"{n}: beyond 2 Hz" for n in EXTRA[6:])
        + " |",
        "|---" * (2 * len(EXTRA) - 1) + "|",
    ]

    def column(p, name, key, pct=False):
        if not all(name in s for s in p["extra"]):
            return "not run"
        return _cell([s[name][key] for s in p["extra"]], pct=pct)

    for label, p in ordered:
        cells = [_cell([s["nominal"]["cost"] for s in p["scenarios"]])]
        cells += [column(p, name, "cost") for name in EXTRA]
        for name in ("lossy, event x2", "line trip", "weights 30%", *EXTRA[6:]):
            cells.append(column(p, name, "beyond", pct=True))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=GRID_TASKS, default=None, help="train and test one task")
    parser.add_argument("--epochs", type=int, default=EPOCHS)
    parser.add_argument("--gain-iterations", type=int, default=15)
    parser.add_argument("--results", type=Path, default=RESULTS, help="one JSON file per task")
    parser.add_argument(
        "--stress",
        choices=GRID_TASKS,
        default=None,
        help="evaluate the kept policies of one task on the extra scenarios (no training)",
    )
    parser.add_argument(
        "--restore",
        choices=GRID_TASKS,
        default=None,
        help="train again the kept policies of a task at its recorded learning rates",
    )
    parser.add_argument("--render", default=None, help="write the tables into this page")
    parser.add_argument(
        "--render-stress", default=None, help="write the --stress tables into this page"
    )
    parser.add_argument(
        "--policies",
        nargs="+",
        choices=POLICIES,
        default=list(POLICIES),
        help="train only these (the task's file keeps the others)",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    if not (args.task or args.stress or args.restore or args.render or args.render_stress):
        parser.error("give --task, --restore, --stress or --render / --render-stress")
    if args.task is not None:
        path = args.results / f"{args.task}.json"
        previous = None
        if set(args.policies) != set(POLICIES) and path.exists():
            previous = json.loads(path.read_text())
        r = run_task(
            args.task, args.epochs, args.gain_iterations, args.policies, previous, args.results
        )
        _write_json(path, r)
        print(render([r]))
    if args.restore is not None:
        restore_policies(args.restore, args.results, args.policies)
    if args.stress is not None:
        r = stress_task(args.stress, args.results)
        _write_json(args.results / f"{args.stress}.json", r)
        print(render_stress([r]))
    files = sorted(args.results.glob("*.json"), key=lambda p: GRID_TASKS.index(p.stem))
    results = [json.loads(f.read_text()) for f in files]
    machine = f"{platform.machine()}, torch {torch.__version__}, one thread"
    if args.render_stress is not None:
        body = (
            f"Generated by `python -m experiments.grid.droop_ph --render-stress "
            f"{args.render_stress}` from `{args.results}/` ({machine}); each task's numbers by "
            "`python -m experiments.grid.droop_ph --stress <task>` from the policies that "
            "`--task <task>` kept.\n\n" + render_stress(results) + "\n"
        )
        page = Path(args.render_stress)
        old = page.read_text() if page.exists() else ""
        page.write_text(replace_block(old, "stress", body))
    if args.render is not None:
        body = (
            f"Generated by `python -m experiments.grid.droop_ph --render {args.render}` from "
            f"`{args.results}/` ({machine}); each task's file by "
            "`python -m experiments.grid.droop_ph --task <task>`.\n\n" + render(results) + "\n"
        )
        page = Path(args.render)
        old = page.read_text() if page.exists() else ""
        page.write_text(replace_block(old, "droop_ph", body))


if __name__ == "__main__":
    main()

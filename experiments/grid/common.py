r"""What the grid studies share: one registered grid task, its references, its runs and its choices.

The plant is the swing equation on a Kron-reduced grid (``docs/grids.md``), the tasks are the
registered ``grid*-v1`` tasks of ``kuramoto_env.tasks`` (a trip, a load step or a fluctuating load
with every condition, their splits), the training is the direct trainer with the ``grid`` preset
(``train.config.PRESETS["grid"]``, moved to the task) and the references are no control
(:class:`ph_policy.ZeroGain`) and droop (:class:`ph_policy.Droop`). :class:`GridStudy` binds them
for one task: the conditions of each split, the policies, the closed loop, the frequency metrics
(:func:`train.metrics.grid_metrics`) and the passivity bound (:func:`train.metrics.swing_gain`).

Every choice (the droop gain, the learning rate, the kept epoch) reads training or validation data
only; the test split is read for the tables.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import networkx as nx
import torch
from torch import Tensor, nn

import ph_policy
from kuramoto_env import Conditions
from kuramoto_env.graphs import edge_list
from kuramoto_env.plant import Plant
from kuramoto_env.power_grid import grid_from_pandapower, transfer_conductances
from kuramoto_env.tasks import TASKS, VALIDATION_SEED, Task, TaskData, get_task
from train.closed_loop import Rollout, closed_loop_rollout
from train.config import PRESETS, RLConfig, TrainConfig, from_task
from train.direct import build_problem, make_policy
from train.direct import train as train_direct
from train.metrics import grid_metrics, storage, swing_gain

__all__ = [
    "GRID_TASKS",
    "TRAIN_SEEDS",
    "LRS",
    "KAPPAS",
    "POLICIES",
    "RL_ALGOS",
    "GridStudy",
    "perturbed",
]

GRID_TASKS = tuple(name for name, t in TASKS.items() if t.env.grid_event != "none")
"""The registered grid tasks with an event."""
TRAIN_SEEDS = (0, 1, 2)
"""Seeds of the trained policies (training conditions and initial parameters)."""
LRS = (1e-2, 3e-2, 1e-1, 3e-1)
"""Adam's learning rates tried on validation for each trained policy (:meth:`GridStudy.choose_lr`)."""
KAPPAS = (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0)
"""The droop values tried on validation: ``kappa = 1 / R`` (``R`` the droop in p.u. of rating)."""
POLICIES = ("none", "droop", "ph", "distributed_mlp")
RL_ALGOS = ("mappo", "ippo")


@dataclass
class GridStudy:
    """One grid task's problem, splits, policies and closed loop (module docstring).

    Attributes:
        task: the registered task.
        data: its network and splits (training split of seed 0).
        settings: the ``grid`` preset on the task (the trainer's recipe).
    """

    task: Task
    data: TaskData
    settings: TrainConfig

    @classmethod
    def of(cls, name: str, **settings) -> GridStudy:
        """The study of the registered grid task ``name`` (``settings`` change the recipe)."""
        task = get_task(name)
        if task.env.plant != "swing":
            raise ValueError(f"{name} is not a grid task; grid tasks: {GRID_TASKS}")
        cfg = from_task(name, base=PRESETS["grid"], **settings)
        return cls(task, build_problem(cfg), cfg)

    # ------------------------------------------------------------------ the plant
    @property
    def n_agents(self) -> int:
        """Machines ``N``."""
        return self.data.problem.n_agents

    @property
    def grid(self):
        """The :class:`kuramoto_env.GridModel`."""
        return self.data.problem.grid

    @property
    def dt(self) -> float:
        """Sampling period (s)."""
        return self.task.env.dt

    @property
    def n_steps(self) -> int:
        """Periods of the horizon."""
        return self.task.env.max_steps

    @property
    def horizon(self) -> float:
        """``T`` (s)."""
        return self.task.horizon

    @property
    def inertia(self) -> Tensor:
        """``M`` ``(N,)``."""
        return self.data.problem.inertia

    @property
    def damping(self) -> Tensor:
        """``D`` ``(N,)``."""
        return self.data.problem.damping

    def lossy_plant(self) -> Plant:
        """The closed loop's plant with the transfer conductances kept (``docs/grids.md``).

        The lossless plant plus ``-sum_j G'_ij [cos(theta_ij) - cos(theta*_ij)]``
        (:func:`kuramoto_env.power_grid.transfer_conductances`): the same operating point, the
        more accurate model; no passivity bound covers it.
        """
        plant = self.data.plant
        losses = transfer_conductances(
            self.grid, plant.edges, plant.edges.weight.device, plant.edges.weight.dtype
        )
        return plant.replace(losses=losses)

    def tripped_plant(self) -> tuple[Plant, str]:
        """The plant after the outage of the most loaded line, and the line's name.

        The task's case with that line out of service, through the same power flow and reduction
        (:func:`kuramoto_env.power_grid.grid_from_pandapower`, the task's machine parameters); the
        most loaded line (pandapower's ``loading_percent``) whose outage leaves every machine
        connected and the power flow converging. Returns the post-outage plant (its ``K`` and
        ``P``; the same machines, ``M`` and ``D``) and ``"line a-b"`` (the case's bus numbers).
        Run from the task's conditions (near the pre-outage operating point), the loop must move
        to the new operating point while it meets the event: the line trips when the event
        starts. Needs pandapower.
        """
        import pandapower
        import pandapower.networks

        case = self.task.env.grid
        params = dict(self.grid.params)
        net = getattr(pandapower.networks, case)()
        pandapower.runpp(net, numba=False)
        order = net.res_line.loading_percent.sort_values(ascending=False).index
        for line in order:
            trial = copy.deepcopy(net)
            trial.line.at[line, "in_service"] = False
            try:
                model = grid_from_pandapower(trial, name=case, **params)
            except Exception:  # noqa: BLE001 - a non-converging outage: try the next line
                continue
            if model.n_nodes != self.n_agents or not nx.is_connected(model.graph()):
                continue
            break
        else:
            raise RuntimeError(f"{case}: no line outage keeps the power flow converging")
        plant = self.data.plant
        weight = plant.edges.weight
        edges = edge_list(model.graph(), device=weight.device, dtype=weight.dtype)
        power = torch.tensor(model.power, dtype=weight.dtype, device=weight.device)
        buses = net.bus.name if "name" in net.bus else net.bus.index + 1
        a, b = net.line.from_bus[line], net.line.to_bus[line]
        return plant.replace(edges=edges, omega=power), f"line {buses[a]}-{buses[b]}"

    def conditions(self, split: str, seed: int = 0) -> Conditions:
        """The conditions of a split (the training split of training seed ``seed``)."""
        if split == "train":
            return self.data.train if seed == 0 else build_problem(self.config(seed=seed)).train
        return self.data.validation if split == "validation" else self.data.test

    # ------------------------------------------------------------------ policies and runs
    def config(self, policy: str = "ph", seed: int = 0, **changes) -> TrainConfig:
        """The trainer configuration of one run; its held-out set is the validation split.

        The validation cost is checked every ``max(1, epochs // 10)`` epochs and at the end.
        """
        cfg = self.settings.replace(
            policy=policy,
            seed=seed,
            test_seed=VALIDATION_SEED,
            n_test=self.task.n_val,
            preset=self.task.name,
            **changes,
        )
        return cfg.replace(val_every=max(1, cfg.epochs // 10))

    def policy(self, name: str, seed: int = 0, kappa: float = 0.0, **changes) -> nn.Module:
        """The policy ``name`` of :data:`POLICIES`: a reference, or an untrained one (float64)."""
        if name == "none":
            return ph_policy.ZeroGain(self.n_agents)
        if name == "droop":
            return ph_policy.Droop.from_kappa(self.grid, kappa)
        if name not in ("ph", "distributed_mlp"):
            raise ValueError(f"unknown grid policy {name!r}; choose one of {POLICIES}")
        return make_policy(self.config(name, seed, **changes), self.data.comm_graph)

    def rollout(
        self,
        policy: nn.Module,
        cond: Conditions,
        n_steps: int | None = None,
        controller_step: str | None = None,
        record: bool = False,
        dt: float | None = None,
        disturbed: bool = True,
        plant: Plant | None = None,
        w: Tensor | None = None,
    ) -> Rollout:
        """The closed loop from ``cond`` with its event (``disturbed``) at the sampling period ``dt``.

        ``plant``: another plant than the task's (:meth:`lossy_plant`, :meth:`tripped_plant`);
        ``w``: another disturbance than the conditions' events (held ``(S, N)`` or per period
        ``(n_steps, S, N)``).
        """
        dt = self.dt if dt is None else dt
        n = self.n_steps if n_steps is None else n_steps
        return closed_loop_rollout(
            policy,
            self.data.plant if plant is None else plant,
            cond.theta0,
            cond.x0,
            dt,
            n,
            controller_step=controller_step,
            w=w if w is not None else cond.disturbance(n, dt) if disturbed else None,
            cost_on="deviation",
            beta=self.task.env.beta,
            record=record,
        )

    @torch.no_grad()
    def metrics(
        self,
        policy: nn.Module,
        cond: Conditions,
        n_steps: int | None = None,
        controller_step: str | None = None,
        plant: Plant | None = None,
        dt: float | None = None,
        w: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """:func:`train.metrics.grid_metrics` of every condition.

        On ``plant`` (default the task's), at the sampling period ``dt`` (default the task's),
        under ``w`` (default the conditions' events; :meth:`rollout`).
        """
        dt = self.dt if dt is None else dt
        ro = self.rollout(
            policy, cond, n_steps, controller_step, record=True, dt=dt, plant=plant, w=w
        )
        return grid_metrics(ro, self.inertia, dt)

    def mean_metrics(self, policy: nn.Module, cond: Conditions, controller_step: str | None = None):
        """The means over the conditions of :meth:`metrics`."""
        return {
            k: float(v.mean()) for k, v in self.metrics(policy, cond, None, controller_step).items()
        }

    def choose_droop(self, kappas=KAPPAS) -> tuple[float, dict[float, float]]:
        """The droop ``kappa`` of lowest mean validation cost ``J``, and the cost of each ``kappa``."""
        costs = {}
        for kappa in kappas:
            droop = self.policy("droop", kappa=kappa)
            c = float(self.metrics(droop, self.data.validation)["cost"].mean())
            costs[float(kappa)] = c if math.isfinite(c) else math.inf
        best = min(costs, key=costs.get)
        return best, costs

    def train(
        self, name: str, seed: int, epochs: int | None = None, lr: float | None = None
    ) -> tuple[nn.Module, dict]:
        """Direct training of ``ph`` or ``distributed_mlp`` (:func:`train.direct.train`).

        The ``grid`` preset's recipe (Adam, cosine schedule, full batch, the parameters of the
        lowest validation cost); ``lr`` and ``epochs`` default to the preset's. Returns the policy
        and ``{"losses", "validation", "best_epoch", "best_validation"}``.
        """
        changes = {k: v for k, v in (("epochs", epochs), ("lr", lr)) if v is not None}
        cfg = self.config(name, seed, **changes)
        policy, m = train_direct(cfg, progress=False)
        validation = {int(epoch): cost for epoch, cost in m["validation_costs"]}
        info = {"losses": m["losses"], "validation": validation, "best_epoch": m["best_epoch"]}
        return policy, {**info, "best_validation": m["best_validation_cost"]}

    def choose_lr(
        self, name: str, lrs=LRS, epochs: int | None = None, seed: int = TRAIN_SEEDS[0]
    ) -> tuple[float, dict[float, float], tuple[nn.Module, dict]]:
        """Adam's learning rate of ``name`` chosen on validation: one run of ``seed`` per ``lr``.

        Returns the chosen ``lr``, every ``lr``'s validation cost of the kept epoch, and the chosen
        run (so that seed need not be trained again).
        """
        runs = {float(lr): self.train(name, seed, epochs, lr=lr) for lr in lrs}
        costs = {lr: run[1]["best_validation"] for lr, run in runs.items()}
        best = min(costs, key=costs.get)
        return best, costs, runs[best]

    def rl_config(self, name: str, seed: int, frames: int, algo: str = "mappo", **ppo) -> RLConfig:
        """The :class:`~train.config.RLConfig` of an RL run of ``name`` on the task's env.

        The env draws a new event at every reset with the law of the training split (its generator
        seeded with the training seed); the policy is the direct trainer's (the ``grid`` preset's
        architecture). Rewards are the env's local ones, scaled so that an episode's summed return
        is ``-N J``; ``ppo`` overrides PPO's settings (``lr``, ``init_log_std``, ...).
        """
        if algo not in RL_ALGOS:
            raise ValueError(f"algo must be one of {RL_ALGOS}, got {algo!r}")
        if name not in ("ph", "distributed_mlp"):
            raise ValueError(f"RL trains 'ph' or 'distributed_mlp', got {name!r}")
        cfg = self.config(name, seed)
        settings = {"num_envs": 32, "minibatch_envs": 8, "lr": cfg.lr, "init_log_std": -1.0}
        settings.update(ppo)
        shared = {f: getattr(cfg, f) for f in ("policy", "epsilon", "state_dim", "hamiltonian")}
        shared |= {f: getattr(cfg, f) for f in ("alpha_bound", "bias", "amplitude", "init_scale")}
        shared |= {f: getattr(cfg, f) for f in ("controller_step", "hidden")}
        return RLConfig(
            env=cfg.env.replace(seed=self.task.split_seed("train", seed)),
            preset=self.task.name,
            task=self.task.name,
            algo=algo,
            frames=frames,
            n_test=16,
            curve_ics=16,
            eval_every=10**6,
            fine_check=False,
            **shared,
            **settings,
        )

    def train_rl(self, name: str, seed: int, frames: int, algo: str = "mappo", **ppo):
        """RL training (``train.rl.train_rl``) of ``name``; the deterministic policy and metrics."""
        from train.rl import train_rl

        return train_rl(self.rl_config(name, seed, frames, algo, **ppo), progress=False)

    # ------------------------------------------------------------------ the guarantee
    def gain(
        self, policy: nn.Module, controller_step: str | None = None, n_steps=None, dt=None, **kw
    ):
        """:func:`train.metrics.swing_gain` of the loop (the task's ``dt`` and horizon by default)."""
        dt = self.dt if dt is None else dt
        n = self.n_steps if n_steps is None else n_steps
        return swing_gain(self.data, policy, dt, n, controller_step, **kw)

    @torch.no_grad()
    def simulate(
        self,
        policy: nn.Module,
        cond: Conditions,
        n_steps: int,
        controller_step: str | None = None,
        disturbed: bool = True,
        dt: float | None = None,
    ) -> dict[str, Tensor]:
        """Frequencies ``(n + 1, S, N)`` and storage ``S + H`` ``(n + 1, S)`` along the loop."""
        dt = self.dt if dt is None else dt
        ro = closed_loop_rollout(
            policy,
            self.data.plant,
            cond.theta0,
            cond.x0,
            dt,
            n_steps,
            controller_step=controller_step,
            w=cond.disturbance(n_steps, dt) if disturbed else None,
            cost_on="deviation",
            record=True,
            backend="generic",
        )
        state = torch.cat([ro.theta[..., None], ro.x[..., None], ro.policy_state], dim=-1)
        return {"x": ro.x, "storage": storage(self.data, policy, state)}


def perturbed(policy: nn.Module, factor: float) -> nn.Module:
    """A copy of ``policy`` with every parameter multiplied by ``factor``.

    For the pH controller any value of its weights keeps Theorem 2's structure (``J`` skew,
    ``Lambda`` positive, ``alpha`` recomputed from ``G``); for the MLP it is just other weights.
    """
    out = copy.deepcopy(policy)
    with torch.no_grad():
        for p in out.parameters():
            p.mul_(factor)
    return out

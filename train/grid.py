r"""Frequency control of a power grid (the swing plant): tasks, references, direct training, metrics.

The plant is the swing equation on a Kron-reduced grid (``docs/grids.md``; ``kuramoto_env``'s
``plant="swing"``), for the machines ``i = 1..N``::

    M_i theta_i'' + D_i theta_i' = P_i - sum_j K_ij sin(theta_i - theta_j) + u_i + w_i,   y_i = theta_i'

in seconds, radians, rad/s and per unit of the system base (100 MVA). The loop is the trainers'
(:func:`train.rollout.closed_loop_rollout`): a policy fed with ``y`` outputs ``u_c`` and the plant
receives ``u = plant_gain(u_c) = -u_c`` (negative feedback; droop ``u = -k y`` is ``u_c = k y``),
RK4 for the plant at ``dt`` with ``u`` held over the step (zero-order hold).

Tasks (:data:`TASKS`, named and versioned; a change of any number makes a new version). Each initial
condition comes with its own disturbance from ``t = 0``:

- ``trip``: machine ``i`` (uniform over the machines with ``P_g,i > 0``) loses its mechanical
  power, ``w_i = -P_g,i``, held (it stays connected with its inertia, as in
  ``benchmarks/grid_droop.py``);
- ``load``: a load step of ``U(load_low, load_high)`` p.u. at machine ``i``'s bus, ``w_i = -step``, held;
- ``fluctuation``: a sustained sinusoidal load at machine ``i``'s bus, amplitude ``a ~ U(load_low,
  load_high)`` p.u., frequency ``f ~ U(freq_low, freq_high)`` Hz and phase ``phi ~ U(0, 2 pi)``:
  ``w_i(t_k) = -a sin(2 pi f t_k + phi)``, held over each period (zero mean: no net power to make up);

plus ``theta(0) = theta* + N(0, theta_std^2)`` rad and ``x(0) ~ N(0, x_std^2)`` rad/s. The training
set of seed ``s`` is drawn with seed ``s`` (the benchmark's seeds 0, 1, 2), the validation set with
:data:`train.study.tasks.VALIDATION_SEED` and the test set with :data:`train.study.tasks.TEST_SEED`;
every choice (the droop gain, the training's kept epoch) reads training or validation data only.

Objective (``cost_on="deviation"``), the trainer's cost: ``J = mean (1/n_steps) sum_k (1/N)
[|x_k|^2 + beta |u_{k-1}|^2]``. Metrics on test (:func:`metrics`): ``int |theta'|^2 dt``
((rad/s)^2 s), the nadir of the inertia-weighted mean frequency deviation (Hz), the largest rate of
change of that mean (Hz/s) and the effort ``int |u|^2 dt`` (p.u.^2 s).

The guarantee (``docs/grids.md``): with the storage ``S`` of the grid and ``H`` of a pH controller,
``d(S + H)/dt <= w^T y - delta |y|^2 - epsilon |u_c|^2`` with ``delta = min_i D_i``, so the L2 gain
``w -> y`` is at most ``1 / delta`` for every weight of the controller (locally, in continuous
time). :class:`ClosedLoop` exposes the loop with input ``w`` and output ``y`` in the interface of
:func:`ph_policy.analysis.l2_gain`, which estimates that gain from below (:func:`closed_loop_gain`).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, fields, replace

import torch
from torch import Tensor, nn

import ph_policy
from kuramoto_env import KuramotoConfig, KuramotoProblem, new_generator
from kuramoto_env.config import GRID_EVENTS
from kuramoto_env.events import draw_event as draw_grid_event
from kuramoto_env.physics import swing_storage
from kuramoto_env.power_grid import MACHINE_DATA
from ph_policy.analysis import l2_gain, theorem2_bound

from .closed_loop import LoopSystem, Rollout, closed_loop_rollout
from .study.tasks import SPLITS, split_seed

__all__ = [
    "GridTask",
    "TASKS",
    "get_task",
    "SPLITS",
    "TRAIN_SEEDS",
    "KAPPAS",
    "POLICIES",
    "EVENTS",
    "Droop",
    "GridProblem",
    "Conditions",
    "build",
    "draw_conditions",
    "make_policy",
    "grid_rollout",
    "metrics",
    "choose_droop",
    "train_policy",
    "choose_lr",
    "LRS",
    "train_policy_rl",
    "rl_config",
    "RL_ALGOS",
    "perturbed",
    "closed_loop",
    "closed_loop_gain",
    "storage",
    "simulate",
    "split_seed",
    "METRICS",
]

TRAIN_SEEDS = (0, 1, 2)
"""Seeds of the trained policies (training conditions and initial parameters)."""
LRS = (1e-2, 3e-2, 1e-1, 3e-1)
"""Adam's learning rates tried on validation for each trained policy (:func:`choose_lr`)."""
KAPPAS = (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0)
"""The droop values tried on validation: ``kappa = 1 / R`` (``R`` the droop in p.u. of rating)."""
POLICIES = ("none", "droop", "ph", "distributed_mlp")
EVENTS = ("trip", "load", "fluctuation")
"""The disturbance of each condition (module docstring)."""
ENV_EVENTS = tuple(e for e in GRID_EVENTS if e != "none")
"""The events the envs draw themselves (``KuramotoConfig.grid_event``): all but the fluctuation."""


@dataclass(frozen=True)
class GridTask:
    """A grid frequency-control task (module docstring).

    Attributes:
        name: the versioned name (``grid39-trip-v1``).
        grid: ``"case9"``, ``"case39"`` or ``"case118"``.
        machine_data: ``"uniform"`` (the documented defaults) or ``"published"`` (each machine's
            own ``H`` and ``x'_d``, case39; ``kuramoto_env.power_grid.PUBLISHED_MACHINES``).
        event: ``"trip"``, ``"load"`` or ``"fluctuation"``.
        load_low, load_high: the range of the load step (``event="load"``) or of the fluctuation's
            amplitude (``event="fluctuation"``), p.u.
        freq_low, freq_high: the range of the fluctuation's frequency (Hz).
        theta_std: std of the initial angle perturbation around ``theta*`` (rad).
        x_std: std of the initial frequency deviation (rad/s).
        dt: sampling period (s); ``n_steps``: periods (``T = n_steps dt``).
        beta: weight of ``|u|^2`` (p.u.^2) against ``|theta'|^2`` ((rad/s)^2) in the cost.
        n_train, n_validation, n_test: conditions per split.
        comm_threshold: the communication graph keeps the couplings ``K_ij >= c max K`` plus a
            maximum spanning tree (``kuramoto_env`` ``grid_params``).
        epsilon: the pH controller's output strict passivity index (its gain ``<= 1/epsilon``).
        init_scale: std of the pH controller's initial ``G`` and ``A``.
        hidden: width of the distributed MLP.
        epochs, lr: the direct training (Adam, cosine schedule, full batch).
    """

    name: str
    grid: str
    event: str = "trip"
    machine_data: str = "uniform"
    load_low: float = 1.0
    load_high: float = 5.0
    freq_low: float = 0.2
    freq_high: float = 2.0
    theta_std: float = 0.02
    x_std: float = 0.05
    dt: float = 0.05
    n_steps: int = 100
    beta: float = 10.0
    n_train: int = 32
    n_validation: int = 64
    n_test: int = 256
    comm_threshold: float = 0.2
    epsilon: float = 0.1
    init_scale: float = 0.3
    hidden: int = 32
    epochs: int = 100
    lr: float = 1e-2

    def __post_init__(self) -> None:
        if self.machine_data not in MACHINE_DATA:
            choices = " or ".join(map(repr, MACHINE_DATA))
            raise ValueError(f"machine_data must be {choices}, got {self.machine_data!r}")
        if self.event not in EVENTS:
            raise ValueError(f"event must be one of {EVENTS}, got {self.event!r}")
        if not 0 < self.freq_low <= self.freq_high:
            raise ValueError(
                f"need 0 < freq_low <= freq_high, got {self.freq_low}, {self.freq_high}"
            )
        if not 0 < self.load_low <= self.load_high:
            raise ValueError(
                f"need 0 < load_low <= load_high, got {self.load_low}, {self.load_high}"
            )
        for name in ("dt", "epsilon", "init_scale", "lr"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("n_steps", "n_train", "n_validation", "n_test", "hidden", "epochs"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        for name in ("theta_std", "x_std", "beta", "comm_threshold"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")

    @property
    def horizon(self) -> float:
        """``T = n_steps dt`` (s)."""
        return self.n_steps * self.dt

    def replace(self, **changes) -> GridTask:
        """A copy with ``changes`` (for tests and quick runs; a changed task is another task)."""
        return replace(self, **changes)

    def _grid_params(self) -> dict:
        params = {"comm_threshold": self.comm_threshold}
        if self.machine_data != "uniform":
            params["machine_data"] = self.machine_data
        return params

    def env_config(self, seed: int = 0) -> KuramotoConfig:
        """The ``kuramoto_env`` configuration of the task's plant (any front-end takes it).

        A ``trip`` or ``load`` task's envs draw its event at every reset with the law of
        :func:`draw_conditions` (``grid_event``); a ``fluctuation`` has no env counterpart (the
        envs' ``noise_std`` is a white disturbance instead), so its envs run without the event.
        """
        return KuramotoConfig(
            plant="swing",
            grid=self.grid,
            grid_event=self.event if self.event in ENV_EVENTS else "none",
            load_step_low=self.load_low,
            load_step_high=self.load_high,
            grid_params=self._grid_params(),
            cost_on="deviation",
            integrator="rk4",
            dt=self.dt,
            max_steps=self.n_steps,
            theta_scale=self.theta_std,
            x_std=self.x_std,
            beta=self.beta,
            action_low=-10.0,
            action_high=10.0,
            divergence_threshold=100.0,
            dtype="float64",
            seed=seed,
        )


TASKS: dict[str, GridTask] = {
    "grid39-trip-v1": GridTask("grid39-trip-v1", "case39", event="trip"),
    "grid39-load-v1": GridTask("grid39-load-v1", "case39", event="load"),
    "grid39-fluct-v1": GridTask("grid39-fluct-v1", "case39", event="fluctuation"),
    "grid39pub-trip-v1": GridTask("grid39pub-trip-v1", "case39", machine_data="published"),
    "grid118-trip-v1": GridTask("grid118-trip-v1", "case118", event="trip"),
    "grid9-trip-v1": GridTask("grid9-trip-v1", "case9", event="trip", comm_threshold=0.0),
}
"""The grid tasks by name (module docstring)."""


def get_task(name: str) -> GridTask:
    """The task called ``name``."""
    if name not in TASKS:
        raise ValueError(f"unknown grid task {name!r}; choose one of {tuple(TASKS)}")
    return TASKS[name]


@dataclass
class Conditions:
    """Initial conditions and their disturbances.

    ``theta0``, ``x0`` (rad, rad/s) and ``w`` (p.u.), each ``(S, N)``; the event's machine
    ``machine``, ``(S,)``. ``w`` is held from ``t = 0`` unless ``freq_hz`` and ``phase`` (``(S,)``)
    are given (``fluctuation``): then ``w`` is the amplitude and the disturbance of period ``k`` is
    ``w sin(2 pi freq_hz k dt + phase)`` (:meth:`disturbance`).
    """

    theta0: Tensor
    x0: Tensor
    w: Tensor
    machine: Tensor
    freq_hz: Tensor | None = None
    phase: Tensor | None = None

    def __len__(self) -> int:
        return self.theta0.shape[0]

    def head(self, n: int) -> Conditions:
        """The first ``n`` conditions."""
        values = (getattr(self, f.name) for f in fields(self))
        return Conditions(*(None if t is None else t[:n] for t in values))

    def disturbance(self, n_steps: int, dt: float) -> Tensor:
        """``w`` of every period: ``(S, N)`` when held, ``(n_steps, S, N)`` when it fluctuates."""
        if self.freq_hz is None:
            return self.w
        t = dt * torch.arange(n_steps, dtype=self.w.dtype)[:, None]  # (n_steps, 1)
        wave = torch.sin(2 * math.pi * self.freq_hz * t + self.phase)  # (n_steps, S)
        return wave[..., None] * self.w


@dataclass
class GridProblem:
    """The task's plant: network, ``P``, ``M``, ``D``, ``theta*`` (float64) and its edge list."""

    task: GridTask
    network: KuramotoProblem

    @property
    def grid(self):
        """The :class:`~kuramoto_env.power_grid.GridModel`."""
        return self.network.grid

    @property
    def n_agents(self) -> int:
        """Number of machines ``N``."""
        return self.network.n_agents

    @property
    def power(self) -> Tensor:
        """The injections ``P`` ``(N,)`` (p.u.), float64."""
        return torch.tensor(self.grid.power, dtype=torch.float64)

    @property
    def plant(self):
        """The swing plant (:class:`kuramoto_env.Plant`, RK4)."""
        return self.network.plant(self.power, 1.0)


def build(task: GridTask) -> GridProblem:
    """The plant of ``task`` (float64, CPU)."""
    return GridProblem(task, KuramotoProblem(task.env_config()))


def draw_conditions(problem: GridProblem, split: str, seed: int = 0) -> Conditions:
    """The conditions of a split, from their own generator (module docstring).

    Draw order: the event's machine, then (``load``, ``fluctuation``) the sizes, then the angles,
    then the frequencies, then (``fluctuation``) the frequencies and phases of the fluctuations.
    ``seed`` is the training seed (ignored for validation and test).
    """
    task = problem.task
    n = {"train": task.n_train, "validation": task.n_validation, "test": task.n_test}[split]
    gen = new_generator(split_seed(split, seed))
    n_agents = problem.n_agents
    # a fluctuation's amplitude has the law of a load step; only producing machines trip
    event = "trip" if task.event == "trip" else "load"
    machine, w = draw_grid_event(problem.grid, event, (n,), gen, task.load_low, task.load_high)
    theta = task.theta_std * torch.randn(n, n_agents, generator=gen, dtype=torch.float64)
    theta = theta + torch.tensor(problem.grid.theta_star, dtype=torch.float64)
    x = task.x_std * torch.randn(n, n_agents, generator=gen, dtype=torch.float64)
    if task.event != "fluctuation":
        return Conditions(theta, x, w, machine)
    draw = torch.rand(2, n, generator=gen, dtype=torch.float64)
    freq = task.freq_low + (task.freq_high - task.freq_low) * draw[0]
    return Conditions(theta, x, w, machine, freq, 2 * math.pi * draw[1])


class Droop(nn.Module):
    """Droop, the primary frequency control ``u_i = -k_i y_i`` (``k_i >= 0``, p.u. per rad/s).

    In the loop's sign convention (the plant receives ``plant_gain(u_c) = -u_c``) its output is
    ``u_c = k y``. Static (``state_dim = 0``), with the closed-loop interface of :mod:`ph_policy`
    (``initial_state``, ``structure``, ``step``, ``dynamics``). As a controller it is
    ``min k``-output strictly passive and raises the plant's ``delta`` to ``min_i (D_i + k_i)``.

    Args:
        gains: ``(N,)`` the ``k_i`` (finite, ``>= 0``).
    """

    input_dim = 1
    state_dim = 0

    def __init__(self, gains: Tensor):
        super().__init__()
        gains = torch.as_tensor(gains, dtype=torch.float64)
        if gains.dim() != 1 or not bool(torch.isfinite(gains).all()) or bool((gains < 0).any()):
            raise ValueError("droop gains must be a finite, non-negative (N,) vector")
        self.register_buffer("gains", gains)
        self.n_agents = gains.shape[0]

    @classmethod
    def from_kappa(cls, grid, kappa: float) -> Droop:
        """``k_i = kappa S_i / (2 pi f_0 S_base)`` (``kappa = 1 / R``; ``benchmarks/grid_droop.py``)."""
        if not (math.isfinite(kappa) and kappa >= 0):
            raise ValueError(f"kappa must be a finite number >= 0, got {kappa!r}")
        rating = torch.tensor(grid.rating_mva, dtype=torch.float64)
        return cls(kappa * rating / (2 * math.pi * grid.f_hz * grid.base_mva))

    def initial_state(self, batch_shape=(), device=None, dtype=None) -> Tensor:
        """The empty state ``(*batch_shape, N, 0)``."""
        dtype = self.gains.dtype if dtype is None else dtype
        return torch.zeros((*tuple(batch_shape), self.n_agents, 0), device=device, dtype=dtype)

    def structure(self) -> None:
        """Nothing to cache."""
        return None

    def dynamics(self, state: Tensor, y: Tensor, structure=None) -> tuple[Tensor, Tensor]:
        """``(empty state_dot, u_c = k y)``."""
        return state, self.gains.to(y)[:, None] * y

    def step(self, state, y, dt, method="euler", structure=None) -> tuple[Tensor, Tensor]:
        """``(state, u_c = k y_k)``; ``method`` is accepted for interface parity."""
        return self.dynamics(state, y)


def make_policy(problem: GridProblem, name: str, seed: int = 0, kappa: float = 0.0) -> nn.Module:
    """The policy ``name`` of :data:`POLICIES` on the task's communication graph, float64.

    ``none`` (:class:`ph_policy.ZeroGain`: no control), ``droop`` (:class:`Droop` at ``kappa``),
    ``ph`` (:class:`ph_policy.PortHamiltonianController`, eq. Controller) or ``distributed_mlp``
    (:class:`ph_policy.DistributedMLP`, shared weights), seeded with ``seed``.
    """
    task, n = problem.task, problem.n_agents
    graph = problem.network.comm_graph
    if name == "none":
        return ph_policy.ZeroGain(n)
    if name == "droop":
        return Droop.from_kappa(problem.grid, kappa)
    kw = {"seed": seed, "dtype": torch.float64}
    if name == "ph":
        return ph_policy.PortHamiltonianController(
            graph, state_dim=2, epsilon=task.epsilon, init_scale=task.init_scale, **kw
        )
    if name == "distributed_mlp":
        return ph_policy.DistributedMLP(graph, hidden=task.hidden, **kw)
    raise ValueError(f"unknown grid policy {name!r}; choose one of {POLICIES}")


def grid_rollout(
    problem: GridProblem,
    policy: nn.Module,
    cond: Conditions,
    n_steps: int | None = None,
    record: bool = False,
    policy_method: str = "euler",
) -> Rollout:
    """The closed loop from ``cond`` with its disturbances (:func:`train.closed_loop.closed_loop_rollout`)."""
    task = problem.task
    n = task.n_steps if n_steps is None else n_steps
    return closed_loop_rollout(
        policy,
        problem.plant,
        cond.theta0,
        cond.x0,
        task.dt,
        n,
        controller_step=policy_method,
        w=cond.disturbance(n, task.dt),
        cost_on="deviation",
        beta=task.beta,
        record=record,
    )


METRICS = ("cost", "deviation", "nadir_hz", "rocof_hz_s", "effort", "max_dev_hz", "first_injection")
"""Per-condition metrics of :func:`metrics` (module docstring)."""


@torch.no_grad()
def metrics(
    problem: GridProblem,
    policy: nn.Module,
    cond: Conditions,
    n_steps: int | None = None,
    policy_method: str = "euler",
) -> dict[str, Tensor]:
    """The metrics of each condition, ``(S,)`` each (:data:`METRICS`).

    ``cost``: the trainer's ``J`` of that condition; ``deviation``: ``dt sum_{k>=1} |x_k|^2``;
    ``nadir_hz``: ``min_k xbar_k / 2 pi`` with ``xbar = sum M_i x_i / sum M``; ``rocof_hz_s``:
    ``max_k |xbar_{k+1} - xbar_k| / (2 pi dt)``; ``effort``: ``dt sum_k |u_k|^2``; ``max_dev_hz``:
    ``max_k,i |x_i| / 2 pi``; ``first_injection``: ``sum_i u_i`` of the first step (p.u.), the
    injection before the controller has seen the event (it sets the first step's rate of change).
    """
    dt = problem.task.dt
    ro = grid_rollout(problem, policy, cond, n_steps, record=True, policy_method=policy_method)
    m = problem.network.inertia
    mean = (ro.x * m).sum(-1) / m.sum()  # (n + 1, S)
    to_hz = 1.0 / (2 * math.pi)
    return {
        "cost": ro.cost_per_ic,
        "deviation": dt * (ro.x[1:] ** 2).sum((0, -1)),
        "nadir_hz": mean.amin(0) * to_hz,
        "rocof_hz_s": (mean.diff(dim=0).abs().amax(0) / dt) * to_hz,
        "effort": ro.energy,
        "max_dev_hz": ro.x.abs().amax((0, -1)) * to_hz,
        "first_injection": ro.u[0].sum(-1),
    }


def choose_droop(problem: GridProblem, kappas=KAPPAS) -> tuple[float, dict[float, float]]:
    """The droop ``kappa`` of lowest mean validation cost ``J``, and the cost of each ``kappa``.

    Reads the validation conditions only (drawn here).
    """
    val = draw_conditions(problem, "validation")
    costs = {}
    for kappa in kappas:
        c = float(metrics(problem, make_policy(problem, "droop", kappa=kappa), val)["cost"].mean())
        costs[float(kappa)] = c if math.isfinite(c) else math.inf
    best = min(costs, key=costs.get)
    return best, costs


def train_policy(
    problem: GridProblem,
    name: str,
    seed: int,
    epochs: int | None = None,
    progress=None,
    lr: float | None = None,
) -> tuple[nn.Module, dict]:
    """Direct training of ``ph`` or ``distributed_mlp`` on the training set of ``seed``.

    Adam (cosine schedule, full batch) on ``J`` by backpropagation through the rollout
    (:func:`grid_rollout`); the run ends with the parameters of the epoch of lowest validation cost
    (evaluated every ``max(1, epochs // 10)`` epochs and at the end). ``lr``: Adam's initial
    learning rate (default the task's). Returns the policy and
    ``{"losses", "validation", "best_epoch", "best_validation"}``.
    """
    task = problem.task
    epochs = task.epochs if epochs is None else epochs
    lr = task.lr if lr is None else lr
    if not (isinstance(lr, (int, float)) and math.isfinite(lr) and lr > 0):
        raise ValueError(f"lr must be a finite number > 0, got {lr!r}")
    policy = make_policy(problem, name, seed=seed)
    train_set = draw_conditions(problem, "train", seed)
    val = draw_conditions(problem, "validation")
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs)
    every = max(1, epochs // 10)
    losses, record = [], {}
    best = (math.inf, -1, copy.deepcopy(policy.state_dict()))
    for epoch in range(epochs + 1):
        if epoch % every == 0 or epoch == epochs:
            with torch.no_grad():
                v = float(grid_rollout(problem, policy, val).cost)
            record[epoch] = v
            if math.isfinite(v) and v < best[0]:
                best = (v, epoch, copy.deepcopy(policy.state_dict()))
        if epoch == epochs:
            break
        cost = grid_rollout(problem, policy, train_set).cost
        opt.zero_grad(set_to_none=True)
        cost.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
        opt.step()
        sched.step()
        losses.append(float(cost.detach()))
        if progress is not None:
            progress(epoch, losses[-1])
    policy.load_state_dict(best[2])
    info = {"losses": losses, "validation": record, "best_epoch": best[1]}
    return policy, {**info, "best_validation": best[0]}


def choose_lr(
    problem: GridProblem,
    name: str,
    lrs=LRS,
    epochs: int | None = None,
    seed: int = TRAIN_SEEDS[0],
) -> tuple[float, dict[float, float], tuple[nn.Module, dict]]:
    """Adam's learning rate of ``name`` chosen on validation: one run of ``seed`` per ``lr``.

    Returns the ``lr`` of the lowest validation cost of the kept epoch, every ``lr``'s cost, and
    the chosen run (``(policy, info)`` of :func:`train_policy`, so that seed need not be trained
    again). Reads no test condition.
    """
    runs = {float(lr): train_policy(problem, name, seed, epochs, lr=lr) for lr in lrs}
    costs = {lr: run[1]["best_validation"] for lr, run in runs.items()}
    best = min(costs, key=costs.get)
    return best, costs, runs[best]


RL_ALGOS = ("mappo", "ippo")
"""The RL trainers of :func:`train_policy_rl` (``train.rl``)."""


def rl_config(task: GridTask, name: str, seed: int, frames: int, algo: str = "mappo", **ppo):
    """The :class:`~train.config.RLConfig` of an RL run of ``name`` on the task's env.

    The env is :meth:`GridTask.env_config` seeded with the training seed, so every reset draws a
    new event with the law of the training set (``trip`` and ``load`` tasks only); the policy is
    the one :func:`make_policy` builds (``epsilon``, ``init_scale``, ``hidden`` of the task).
    Rewards are the env's local ones, scaled so that an episode's summed return is ``-N J`` (the
    task's cost); ``ppo`` overrides PPO's settings (``lr``, ``init_log_std``, ...).
    """
    from .config import RLConfig

    if task.event not in ENV_EVENTS:
        raise ValueError(f"RL needs an event the envs draw {ENV_EVENTS}, got {task.event!r}")
    if algo not in RL_ALGOS:
        raise ValueError(f"algo must be one of {RL_ALGOS}, got {algo!r}")
    if name not in ("ph", "distributed_mlp"):
        raise ValueError(f"RL trains 'ph' or 'distributed_mlp', got {name!r}")
    settings = {"num_envs": 32, "minibatch_envs": 8, "lr": task.lr, "init_log_std": -1.0}
    settings.update(ppo)
    return RLConfig(
        env=task.env_config(seed=split_seed("train", seed)),
        preset=task.name,
        policy=name,
        algo=algo,
        epsilon=task.epsilon,
        state_dim=2,
        init_scale=task.init_scale,
        hidden=task.hidden,
        frames=frames,
        n_test=16,
        curve_ics=16,
        eval_every=10**6,
        fine_check=False,
        **settings,
    )


def train_policy_rl(
    problem: GridProblem, name: str, seed: int, frames: int, algo: str = "mappo", **ppo
) -> tuple[nn.Module, dict]:
    """RL training (``train.rl.train_rl``) of ``name`` on the task's env; the trained policy.

    Returns the deterministic policy (the Gaussian's mean) after the last batch and the run's
    metrics. Reads no validation or test condition.
    """
    from .rl import train_rl

    return train_rl(rl_config(problem.task, name, seed, frames, algo, **ppo), progress=False)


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


def storage(problem: GridProblem, policy: nn.Module, state: Tensor) -> Tensor:
    """``S + H`` of a :func:`closed_loop` state ``(*B, N, 2 + n)`` (``H = 0`` without a Hamiltonian)."""
    net = problem.network
    theta, x, xi = state[..., 0], state[..., 1], state[..., 2:]
    s = swing_storage(theta, x, net.theta_star, net.edges, net.inertia)
    if hasattr(policy, "hamiltonian"):
        s = s + policy.hamiltonian(xi)
    return s


def closed_loop(
    problem: GridProblem, policy: nn.Module, policy_method: str = "euler"
) -> LoopSystem:
    """The closed loop as a system from the disturbance ``w`` to the frequency ``y = theta'``.

    From the operating point ``(theta*, 0)`` with the policy's initial state
    (:class:`train.closed_loop.LoopSystem`); :func:`ph_policy.analysis.l2_gain` estimates its gain.
    """
    theta_star = problem.network.theta_star
    rest = (theta_star, torch.zeros_like(theta_star))
    return LoopSystem(policy, problem.plant, rest, policy_method)


def closed_loop_gain(
    problem: GridProblem,
    policy: nn.Module,
    amplitude: float = 1.0,
    n_steps: int | None = None,
    restarts: int = 3,
    iterations: int = 30,
    seed: int = 0,
    policy_method: str = "euler",
    dt: float | None = None,
) -> dict:
    """The measured L2 gain ``w -> y`` of the closed loop against the passivity bound.

    The ratio ``|y| / |w|`` maximised by :func:`ph_policy.analysis.l2_gain` over disturbances of
    norm ``amplitude`` (p.u. s^(1/2)) from the operating point, a lower bound of the gain. The bound
    (``docs/grids.md``): ``d(S + H)/dt <= w^T y - delta |y|^2`` with ``delta = min_i D_i`` gives
    ``|y| / |w| <= (1 + sqrt(1 + 4 delta D / |w|^2)) / (2 delta)`` (:func:`~ph_policy.analysis.
    theorem2_bound` with ``epsilon = delta``), ``D = (S + H)(0) - (S + H)(T)`` the storage released
    along the worst signal found, which is ``1 / delta`` when ``D <= 0``. It holds for any passive
    controller (droop, the pH controller with any weights) in continuous time; the MLP has no
    bound. ``dt``: the sampling period (default the task's), ``n_steps`` periods.
    """
    loop = closed_loop(problem, policy, policy_method)
    n = problem.task.n_steps if n_steps is None else n_steps
    dt = problem.task.dt if dt is None else dt
    est = l2_gain(
        loop, n, dt, amplitude=amplitude, restarts=restarts, iterations=iterations, seed=seed
    )
    delta = float(problem.network.damping.min())
    with torch.no_grad():
        state = loop.initial_state((1,))
        s0 = float(storage(problem, policy, state)[0])
        structure = loop.structure()
        for k in range(n):
            state, _ = loop.step(state, est.signal[None, k], dt, structure=structure)
        s_end = float(storage(problem, policy, state)[0])
    drop = s0 - s_end
    return {
        "gain": est.ratio,
        "bound": theorem2_bound(delta, amplitude, drop),
        "bound_zero_drop": 1.0 / delta,
        "storage_drop": drop,
        "amplitude": amplitude,
    }


@torch.no_grad()
def simulate(
    problem: GridProblem,
    policy: nn.Module,
    cond: Conditions,
    n_steps: int,
    policy_method: str = "euler",
    w: bool = True,
    dt: float | None = None,
) -> dict[str, Tensor]:
    """The closed loop from ``cond``: frequencies and storage at every step.

    With the disturbances of ``cond`` (``w=True``) or without. ``dt``: the sampling period
    (default the task's; a finer one approaches the continuous-time loop of the guarantee).

    Returns ``{"x": (n + 1, S, N), "storage": (n + 1, S)}`` (``storage`` relative to the grid's
    operating point ``theta*``: a Lyapunov function of the unforced loop only).
    """
    dt = problem.task.dt if dt is None else dt
    ro = closed_loop_rollout(
        policy,
        problem.plant,
        cond.theta0,
        cond.x0,
        dt,
        n_steps,
        controller_step=policy_method,
        w=cond.disturbance(n_steps, dt) if w else None,
        cost_on="deviation",
        record=True,
        backend="generic",
    )
    state = torch.cat([ro.theta[..., None], ro.x[..., None], ro.policy_state], dim=-1)
    return {"x": ro.x, "storage": storage(problem, policy, state)}

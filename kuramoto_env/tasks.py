r"""The task registry: every named problem, its train / validation / test splits, and its env ids.

A :class:`Task` is a named, versioned problem: a :class:`~kuramoto_env.KuramotoConfig` (the
network, the initial-condition law, a grid's event, the step, the horizon, the cost) and the
protocol of its data (how many conditions each split holds and the seeds that draw them). A version
never changes once results are published under it: a changed problem gets a new version. Training
settings (optimiser, epochs, policies) are not part of a task: they belong to the trainers' presets
(``train.config``) and to the experiments that use a task.

Every task is registered with Gymnasium and PettingZoo (parallel and AEC) under the id
``kuramoto/<name>`` (:attr:`Task.env_id`), so ``gym.make("kuramoto/effort-v1")`` and
``pettingzoo.make("parallel", "kuramoto/grid39-trip-v1")`` build its env; keyword arguments of
``make`` override fields of its configuration.

Splits (:meth:`Task.data`, :func:`draw_splits`). Every condition of a split is drawn with the
task's law (:meth:`~kuramoto_env.KuramotoProblem.draw_conditions`: a grid's event, then the initial
state) by the generator of one seed:

- training: the training seed ``s`` (one per trained model; it also initialises the model's
  parameters). If the task does not fix ``omega`` (``env.omega_seed`` is ``None``, the ``*-v0``
  presets' problems), ``omega`` is the first draw of that generator and the training conditions
  follow it, so each training seed has its own network;
- validation: :attr:`Task.val_seed` (``None``: ``s + 20_000``), selection only;
- test: :attr:`Task.test_seed` (``None``: ``s + 10_000``), read once per policy.

The tasks with a fixed network (``omega_seed`` set) draw validation and test from the fixed seeds
:data:`VALIDATION_SEED` and :data:`TEST_SEED`, shared by every training seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from .config import ConfigError, KuramotoConfig
from .events import Conditions
from .plant import Plant
from .problem import KuramotoProblem, new_generator
from .validation import require_count

__all__ = [
    "Task",
    "TaskData",
    "TASKS",
    "SPLITS",
    "VALIDATION_SEED",
    "TEST_SEED",
    "ENV_NAMESPACE",
    "get_task",
    "draw_splits",
]

VALIDATION_SEED = 50_000
"""Seed of the validation conditions of every task with a fixed network."""
TEST_SEED = 90_000
"""Seed of the test conditions of every task with a fixed network; used by no trainer default."""
SPLITS = ("train", "validation", "test")
ENV_NAMESPACE = "kuramoto"
"""The namespace of the registered env ids, ``kuramoto/<task name>``."""


@dataclass(frozen=True)
class Task:
    """A named problem and the protocol of its splits (module docstring).

    Attributes:
        name: ``<name>-v<version>``; the env id is ``kuramoto/<name>``.
        env: the problem (any front-end takes it; its ``seed`` is left ``None``).
        summary: one paragraph: what the task asks and why.
        n_train, n_val, n_test: conditions per split (``n_val = 0``: no validation split).
        val_seed, test_seed: the seeds of the validation and test splits; ``None``: the training
            seed plus 20,000, resp. 10,000.
    """

    name: str
    env: KuramotoConfig
    summary: str = ""
    n_train: int = 32
    n_val: int = 256
    n_test: int = 256
    val_seed: int | None = VALIDATION_SEED
    test_seed: int | None = TEST_SEED

    def __post_init__(self) -> None:
        if not isinstance(self.env, KuramotoConfig):
            raise ConfigError(f"{self.name}: env must be a KuramotoConfig")
        require_count("n_train", self.n_train, 1)
        require_count("n_test", self.n_test, 1)
        require_count("n_val", self.n_val, 0)
        if self.env.max_steps is None:
            raise ConfigError(f"{self.name}: a task needs a horizon (max_steps)")

    @property
    def env_id(self) -> str:
        """The Gymnasium and PettingZoo id, ``kuramoto/<name>``."""
        return f"{ENV_NAMESPACE}/{self.name}"

    @property
    def horizon(self) -> float:
        """``T = max_steps dt``."""
        assert self.env.max_steps is not None  # checked in __post_init__
        return self.env.max_steps * self.env.dt

    def replace(self, **changes) -> Task:
        """A copy with ``changes``; names of ``env`` fields go to ``env``.

        A changed task is another task: give it another name before publishing anything under it.
        """
        own = {f for f in self.__dataclass_fields__}
        env_changes = {k: v for k, v in changes.items() if k not in own}
        mine = {k: v for k, v in changes.items() if k in own}
        if env_changes:
            mine["env"] = mine.get("env", self.env).replace(**env_changes)
        return Task(**{**{f: getattr(self, f) for f in own}, **mine})

    def split_seed(self, split: str, seed: int = 0) -> int:
        """The seed that draws ``split`` for training seed ``seed``."""
        if split not in SPLITS:
            raise ConfigError(f"unknown split {split!r}; choose one of {SPLITS}")
        if split == "train":
            return seed
        fixed = self.val_seed if split == "validation" else self.test_seed
        return seed + (20_000 if split == "validation" else 10_000) if fixed is None else fixed

    def data(self, seed: int = 0, device=None, dtype=None) -> TaskData:
        """Every split of training seed ``seed`` (module docstring).

        On ``device`` in ``dtype`` (default the env's).
        """
        env = self.env
        if device is not None or dtype is not None:
            env = env.replace(
                device=env.device if device is None else str(device),
                dtype=env.dtype if dtype is None else dtype,
            )
        return draw_splits(
            env,
            seed,
            self.n_train,
            self.n_val,
            self.n_test,
            self.split_seed("validation", seed),
            self.split_seed("test", seed),
        )


@dataclass
class TaskData:
    """A task's network, its plant and its splits for one training seed.

    Attributes:
        problem: the :class:`~kuramoto_env.KuramotoProblem` (graphs, laws, the grid's model); its
            configuration has ``omega_seed`` set, so every env built from it has this network.
        omega64: ``omega (N,)`` in float64 on the CPU (a grid's injections ``P``).
        k_c: the critical coupling ``K_c`` (NaN on a grid).
        plant: the :class:`~kuramoto_env.plant.Plant` (device and dtype of the env).
        train, validation, test: the splits' :class:`~kuramoto_env.events.Conditions` on the
            plant's device and dtype (``validation`` is ``None`` without one).
    """

    problem: KuramotoProblem
    omega64: Tensor
    k_c: float
    plant: Plant
    train: Conditions
    validation: Conditions | None
    test: Conditions

    @property
    def coupling(self) -> float:
        """``K / N`` (a grid's factor on ``K_ij``)."""
        return float(self.plant.coupling)

    @property
    def omega(self) -> Tensor:
        """``omega (N,)`` as the physics takes it (the plant's)."""
        assert self.plant.omega is not None  # draw_splits builds the plant with omega
        return self.plant.omega

    @property
    def edges(self):
        """The coupling graph's :class:`~kuramoto_env.EdgeList` (the plant's)."""
        return self.plant.edges

    @property
    def graph(self):
        """The coupling graph (networkx)."""
        return self.problem.graph

    @property
    def comm_graph(self):
        """The communication graph (networkx): the pattern of a distributed policy."""
        return self.problem.comm_graph


def draw_splits(
    env: KuramotoConfig,
    seed: int,
    n_train: int,
    n_val: int,
    n_test: int,
    val_seed: int,
    test_seed: int,
) -> TaskData:
    """The network and the splits of ``env`` for training seed ``seed`` (module docstring).

    ``omega`` (unless ``env.omega_seed`` fixes it) and then ``n_train`` training conditions from
    the generator of ``seed``; ``n_val`` validation conditions (none if 0) from ``val_seed``'s;
    ``n_test`` test conditions from ``test_seed``'s. A grid's injections ``P`` are fixed (nothing
    is drawn for them).
    """
    fixed = env if env.omega_seed is not None else env.replace(omega_seed=seed)
    problem = KuramotoProblem(fixed)
    gen = new_generator(seed)
    if problem.grid is not None or env.omega_seed is not None:
        omega64 = problem.sample_omega((), gen)  # fixed: the generator is not used
    else:  # omega_seed = seed: omega is the first draw of the training generator
        omega64 = env.omega_std * torch.randn(env.n_agents, generator=gen, dtype=torch.float64)
    if problem.grid is not None:
        k_c, coupling = math.nan, float(problem.coupling(omega64))
    else:
        k_c = float(problem.critical_coupling(omega64))
        coupling = float(problem.coupling(omega64)) / env.n_agents
    device, dtype = problem.device, problem.dtype

    def split(n: int, generator: torch.Generator) -> Conditions:
        return problem.draw_conditions((n,), generator, omega64).to(device, dtype)

    train = split(n_train, gen)
    validation = split(n_val, new_generator(val_seed)) if n_val else None
    test = split(n_test, new_generator(test_seed))
    plant = problem.plant(problem.to_physics(omega64), coupling)
    return TaskData(problem, omega64, k_c, plant, train, validation, test)


# --------------------------------------------------------------------------- the problems
_PAPER_ENV = KuramotoConfig(
    n_agents=64,
    topology="watts_strogatz",
    graph_seed=1,
    plant="second_order",
    integrator="euler",
    dt=3.0 / 29.0,
    max_steps=29,
    coupling_scale=0.1,
    omega_std=0.2,
    theta_dist="normal",
    theta_scale=0.1,
    x_std=0.1,
    cost_on="frequency",
    beta=5e-8,
    action_low=-1000.0,
    action_high=1000.0,
)
_BENCHMARK_ENV = _PAPER_ENV.replace(
    theta_dist="uniform", theta_scale=math.pi / 4, x_std=0.5, dt=0.05, max_steps=60
)
_GRID_KW: dict[str, Any] = dict(
    plant="swing",
    cost_on="deviation",
    integrator="rk4",
    dt=0.05,
    max_steps=200,
    theta_scale=0.05,
    x_std=0.1,
    action_low=-10.0,
    action_high=10.0,
    divergence_threshold=100.0,
)
_GRID_EVENT_KW: dict[str, Any] = {
    **_GRID_KW,
    "max_steps": 100,
    "theta_scale": 0.02,
    "x_std": 0.05,
    "beta": 10.0,
    "grid_params": {"comm_threshold": 0.2},
    "dtype": "float64",
}


def _grid_event_task(name: str, grid: str, event: str, summary: str, **env) -> Task:
    cfg = KuramotoConfig(**{**_GRID_EVENT_KW, "grid": grid, "grid_event": event, **env})
    return Task(name, cfg, summary, n_train=32, n_val=64, n_test=256)


_GRID_SUMMARY = (
    "Primary frequency control of the IEEE {case} system reduced to its {n} generator buses "
    "(swing equation, RK4 at dt = 0.05 s over T = 5 s, float64): {event}; initial angles "
    "theta* + N(0, 0.02^2) rad and frequencies N(0, 0.05^2) rad/s; cost |theta'|^2 + 10 |u|^2; "
    "communication over the couplings >= 0.2 max K plus a spanning tree{extra}."
)
_TRIP = "at t = 0 one machine (uniform over the producing ones) loses its mechanical power"

_TASKS = [
    Task(
        "sync-v0",
        KuramotoConfig(),
        "The env's defaults: the paper's second-order plant on the complete graph of 64 "
        "oscillators, forward Euler at dt = 3/29 over T = 3, cost on the phases.",
    ),
    *(
        Task(
            f"grid{case[4:]}-v0",
            KuramotoConfig(grid=case, **_GRID_KW),
            f"The swing plant on the IEEE {case} system without an event: RK4 at dt = 0.05 s "
            "over 10 s from theta* + N(0, 0.05^2) rad, N(0, 0.1^2) rad/s; cost |theta'|^2.",
        )
        for case in ("case9", "case39", "case118")
    ),
    Task(
        "paper-v0",
        _PAPER_ENV,
        "The authors' experiment as their code runs it: N = 64 Watts-Strogatz, the second-order "
        "plant eq. (passive_kuramoto) under forward Euler, dt = 3/29, T = 3, K = 0.1 K_c, "
        "(theta, x)(0) ~ N(0, 0.1^2), cost and r on the frequencies, beta = 5e-8, one training "
        "condition; each training seed draws its own omega.",
        n_train=1,
        n_val=0,
        val_seed=None,
        test_seed=None,
    ),
    Task(
        "benchmark-v0",
        _BENCHMARK_ENV,
        "The paper's problem from spread conditions: theta(0) ~ U(-pi/4, pi/4), x(0) ~ "
        "N(0, 0.5^2), dt = 0.05 over T = 3; each training seed draws its own omega.",
        n_train=256,
        n_val=0,
        n_test=1024,
        val_seed=None,
        test_seed=None,
    ),
    Task(
        "demo-v0",
        _PAPER_ENV.replace(n_agents=16),
        "The paper's problem on 16 oscillators (Watts-Strogatz), eight training conditions.",
        n_train=8,
        n_val=0,
        n_test=128,
        val_seed=None,
        test_seed=None,
    ),
    Task(
        "paper-v1",
        _PAPER_ENV.replace(omega_seed=0),
        "The authors' protocol, for reproduction: the second-order plant of eq. "
        "(passive_kuramoto) under forward Euler, `dt = 3/29`, `T = 3`, `K = 0.1 K_c`, "
        "`(theta, x)(0) ~ N(0, 0.1^2)`, cost and r on the frequencies, effort weight "
        "`beta = 5e-8`, one training condition per model. Effort is nearly free and the "
        "conditions start at r = 0.995, so a constant gain is expected to do as well as any "
        "feedback.",
        n_train=1,
    ),
    Task(
        "effort-v1",
        _BENCHMARK_ENV.replace(dt=0.1, max_steps=30, integrator="rk4", beta=1e-3, omega_seed=0),
        "Frequency consensus when effort costs: the second-order plant from spread conditions "
        "(`theta(0) ~ U(-pi/4, pi/4)`, `x(0) ~ N(0, 0.5^2)`), integrated by RK4 at `dt = 0.1` "
        "over `T = 3`, `K = 0.1 K_c`, cost on the frequencies with `beta = 1e-3`, so that the "
        "best constant gain (about 10) pays about half its cost in effort. A feedback policy can "
        "spend effort where and while the disagreement is large; a constant gain cannot.",
    ),
    Task(
        "phase-v1",
        _BENCHMARK_ENV.replace(
            plant="first_order",
            theta_scale=1.5,
            dt=0.1,
            max_steps=30,
            integrator="rk4",
            beta=1e-3,
            omega_seed=0,
            cost_on="phase",
        ),
        "Phase synchronisation of the first-order Kuramoto model eq. (kuramoto) from widely "
        "spread phases (`theta(0) ~ U(-1.5, 1.5)`) with heterogeneous natural frequencies "
        "(`omega ~ N(0, 0.2^2)`, `K = 0.1 K_c`: without gain the network does not lock), "
        "integrated by RK4 at `dt = 0.1` over `T = 3`, cost and r on the phases with "
        "`beta = 1e-3`. The controller observes the instantaneous frequencies; a large gain is "
        "needed early, a smaller one keeps the network locked.",
    ),
    _grid_event_task(
        "grid39-trip-v1",
        "case39",
        "trip",
        _GRID_SUMMARY.format(case="39-bus", n=10, event=_TRIP, extra=""),
    ),
    _grid_event_task(
        "grid39-load-v1",
        "case39",
        "load",
        _GRID_SUMMARY.format(
            case="39-bus", n=10, event="a load step of U(1, 5) p.u. at one machine's bus", extra=""
        ),
    ),
    _grid_event_task(
        "grid39-fluct-v1",
        "case39",
        "fluctuation",
        _GRID_SUMMARY.format(
            case="39-bus",
            n=10,
            event="a sustained sinusoidal load of amplitude U(1, 5) p.u. and frequency "
            "U(0.2, 2) Hz at one machine's bus",
            extra="",
        ),
    ),
    _grid_event_task(
        "grid39pub-trip-v1",
        "case39",
        "trip",
        _GRID_SUMMARY.format(
            case="39-bus", n=10, event=_TRIP, extra="; each machine's published H and x'_d"
        ),
        grid_params={"comm_threshold": 0.2, "machine_data": "published"},
    ),
    _grid_event_task(
        "grid118-trip-v1",
        "case118",
        "trip",
        _GRID_SUMMARY.format(case="118-bus", n=54, event=_TRIP, extra=""),
    ),
    _grid_event_task(
        "grid9-trip-v1",
        "case9",
        "trip",
        _GRID_SUMMARY.format(case="9-bus", n=3, event=_TRIP, extra="").replace(
            "over the couplings >= 0.2 max K plus a spanning tree", "over every coupling"
        ),
        grid_params={"comm_threshold": 0.0},
    ),
]

TASKS: dict[str, Task] = {t.name: t for t in _TASKS}
"""Every task by name (module docstring)."""


def get_task(name: str) -> Task:
    """The task called ``name`` (a :class:`~kuramoto_env.ConfigError` naming the choices if none)."""
    if name not in TASKS:
        raise ConfigError(f"unknown task {name!r}; choose one of {tuple(TASKS)}")
    return TASKS[name]

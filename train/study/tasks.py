"""The benchmark's tasks, registered in one place, and their train / validation / test splits.

A :class:`Task` is a named, versioned problem (the network, the initial-condition law, the step,
the horizon and the cost) with the trainer settings every policy is trained with, the graphs it is
run on, its training seeds and the seeds of its validation and test sets. A version never changes
once results are published under it: a changed problem gets a new version.

Splits. Every initial condition of a split is drawn from the task's initial-condition law by the
generator of one seed: training conditions from the training seed (``0, 1, 2`` by default: one per
trained model, which also initialises its parameters), validation conditions from
:data:`VALIDATION_SEED`, test conditions from :data:`TEST_SEED`. The network (graph, ``omega``,
``K``) is fixed per task (``omega_seed``), so the seeds draw only initial conditions and parameters.
Every choice of the benchmark (the constant gain's value, a run's ``keep_best`` epoch, the effort
weight of a point of the Pareto figure) is made on training or validation data; the test set is read
once per policy, by :func:`train.study.plan.test_metrics`, for the tables.
"""

from __future__ import annotations

from dataclasses import dataclass

from kuramoto_env import ConfigError
from kuramoto_env.graphs import TOPOLOGIES

from ..config import BENCHMARK_ENV, POLICIES, PRESETS, TrainConfig

__all__ = [
    "Task",
    "TASKS",
    "TRAIN_SEEDS",
    "VALIDATION_SEED",
    "TEST_SEED",
    "SPLITS",
    "get_task",
    "split_seed",
]

BENCHMARK_POLICIES = ("ph", "centralised_mlp", "distributed_mlp", "gru")
"""The trained policies of every task (fixed here: a policy added to the trainers is not silently
added to the plan)."""
TRAIN_SEEDS = (0, 1, 2)
"""Default training seeds of a row (a task may have more): the training conditions and the
parameters' initialisation."""
VALIDATION_SEED = 50_000
"""Seed of every task's validation conditions (selection only)."""
TEST_SEED = 90_000
"""Seed of every task's test conditions (the tables); used by no trainer default."""
SPLITS = ("train", "validation", "test")


@dataclass(frozen=True)
class Task:
    """One benchmark task: a problem, the settings policies train with, and where it is run.

    Attributes:
        name: ``<name>-v<version>``, the folder name of its runs.
        summary: one paragraph for docs/results.md: what the task asks and why.
        config: the trainer configuration of the pH controller on this task (problem in
            ``config.env``); baselines use it with another ``policy`` (the pH-only fields unused).
        topologies: the coupling graphs it is run on.
        policies: the trained policies.
        seeds: training seeds (one trained model each).
        n_val, n_test: sizes of the validation and test sets.
        gains: the constant gains the best-constant-gain reference is chosen from (on validation).
        rl: ``(topology, policies, algos)`` run by MAPPO / IPPO as well, or ``None``.
        betas: effort weights of the Pareto figure (on ``pareto_topology``), ``()`` for none.
        pareto_policies: the policies trained at every effort weight.
    """

    name: str
    summary: str
    config: TrainConfig
    topologies: tuple[str, ...] = TOPOLOGIES
    policies: tuple[str, ...] = BENCHMARK_POLICIES
    seeds: tuple[int, ...] = TRAIN_SEEDS
    n_val: int = 256
    n_test: int = 256
    gains: tuple[float, ...] = (0.0, 1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0, 50.0)
    rl: tuple[str, tuple[str, ...], tuple[str, ...]] | None = None
    betas: tuple[float, ...] = ()
    pareto_topology: str = "watts_strogatz"
    pareto_policies: tuple[str, ...] = BENCHMARK_POLICIES

    def __post_init__(self) -> None:
        if set(self.policies) - set(POLICIES):
            raise ConfigError(
                f"{self.name}: unknown policies {sorted(set(self.policies) - set(POLICIES))}"
            )
        bad = set(self.seeds) & {VALIDATION_SEED, TEST_SEED}
        if bad or VALIDATION_SEED == TEST_SEED:
            raise ConfigError(
                f"{self.name}: training seeds {sorted(bad)} overlap the held-out seeds"
            )
        unknown = set(self.topologies) - set(TOPOLOGIES)
        if unknown:
            raise ConfigError(f"{self.name}: unknown topologies {sorted(unknown)}")
        if self.config.env.omega_seed is None:
            raise ConfigError(f"{self.name}: a task fixes its network: set env.omega_seed")

    def run_config(
        self, topology: str, policy: str, seed: int, beta: float | None = None
    ) -> TrainConfig:
        """The configuration of one training run: its held-out set is the *validation* split.

        ``metrics.json`` of a run therefore reports validation figures; the test split is
        evaluated separately (:func:`train.study.plan.test_metrics`). With ``keep_best`` the run
        keeps the parameters of lowest cost on the validation split (``n_val``, ``val_seed``).
        """
        changes = {"topology": topology, "policy": policy, "seed": seed}
        if self.config.keep_best:  # keep_best chooses on the validation split
            changes.update(n_val=self.n_val, val_seed=VALIDATION_SEED)
        if beta is not None:
            changes["beta"] = beta
        return self.config.replace(
            test_seed=VALIDATION_SEED,
            n_test=self.n_val,
            fine_check=False,
            preset=self.name,
            **changes,
        )


def split_seed(split: str, seed: int = 0) -> int:
    """The seed of a split: the training seed ``seed`` for ``train``, the fixed seeds otherwise."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of {SPLITS}")
    if split == "train":
        if seed in (VALIDATION_SEED, TEST_SEED):
            raise ValueError(f"training seed {seed} is a validation or test seed")
        return seed
    return VALIDATION_SEED if split == "validation" else TEST_SEED


_DIRECT = dict(
    n_train=32,
    batch_size=8,
    epochs=150,
    lr=1e-2,
    lr_schedule="cosine",
    keep_best=True,
    epsilon=0.05,
    amplitude=1.0,
    init_scale=0.3,
    alpha_bound="collatz",
    controller_step="discrete_gradient",
    hold_factor=5,
)
"""Trainer settings of the new tasks (fixed before any result; not tuned on any split): the
``paper_multi`` recipe of the pH controller with the ``benchmark`` preset's ``epsilon = 0.05`` (L2
gain <= 20: gains of the size the task needs), on 32 training conditions."""

_EFFORT_ENV = BENCHMARK_ENV.replace(
    dt=0.1, max_steps=30, integrator="rk4", beta=1e-3, omega_seed=0, cost_on="frequency"
)
_PHASE_ENV = BENCHMARK_ENV.replace(
    plant="first_order",
    theta_dist="uniform",
    theta_scale=1.5,
    dt=0.1,
    max_steps=30,
    integrator="rk4",
    beta=1e-3,
    omega_seed=0,
    cost_on="phase",
)

TASKS: dict[str, Task] = {
    "effort-v1": Task(
        name="effort-v1",
        summary=(
            "Frequency consensus when effort costs: the second-order plant from spread "
            "conditions (`theta(0) ~ U(-pi/4, pi/4)`, `x(0) ~ N(0, 0.5^2)`), integrated by RK4 at "
            "`dt = 0.1` over `T = 3`, `K = 0.1 K_c`, cost on the frequencies with "
            "`beta = 1e-3`, so that the best constant gain (about 10) pays about half its cost "
            "in effort. A feedback policy can spend effort where and while the disagreement is "
            "large; a constant gain cannot."
        ),
        config=PRESETS["paper_multi"].replace(env=_EFFORT_ENV, preset="effort-v1", **_DIRECT),
        topologies=("watts_strogatz", "square_lattice"),
        rl=("watts_strogatz", ("ph", "distributed_mlp"), ("mappo", "ippo")),
        betas=(1e-4, 1e-3, 1e-2),
    ),
    "phase-v1": Task(
        name="phase-v1",
        summary=(
            "Phase synchronisation of the first-order Kuramoto model eq. (kuramoto) from widely "
            "spread phases (`theta(0) ~ U(-1.5, 1.5)`) with heterogeneous natural frequencies "
            "(`omega ~ N(0, 0.2^2)`, `K = 0.1 K_c`: without gain the network does not lock), "
            "integrated by RK4 at `dt = 0.1` over `T = 3`, cost and r on the phases with "
            "`beta = 1e-3`. The controller observes the instantaneous frequencies; a large "
            "gain is needed early, a smaller one keeps the network locked."
        ),
        config=PRESETS["paper_multi"].replace(env=_PHASE_ENV, preset="phase-v1", **_DIRECT),
        topologies=("watts_strogatz", "square_lattice"),
    ),
    "paper-v1": Task(
        name="paper-v1",
        summary=(
            "The authors' protocol, for reproduction: the second-order plant of eq. "
            "(passive_kuramoto) under forward Euler, `dt = 3/29`, `T = 3`, `K = 0.1 K_c`, "
            "`(theta, x)(0) ~ N(0, 0.1^2)`, cost and r on the frequencies, effort weight "
            "`beta = 5e-8`, one training condition per model, 500 full-batch Adam steps at lr 5e-3 "
            "(the `paper` preset). Effort is nearly free and the conditions start at r = 0.995, "
            "so a constant gain is expected to do as well as any feedback."
        ),
        config=PRESETS["paper"].replace(omega_seed=0, preset="paper-v1"),
        topologies=("watts_strogatz", "square_lattice", "erdos_renyi", "complete"),
        # five seeds: its runs are cheap, and its pH rows amplify rounding differences
        seeds=(0, 1, 2, 3, 4),
        gains=(0.0, 1.0, 3.0, 10.0, 20.0, 30.0, 50.0, 100.0),
    ),
}
"""Every task of the benchmark, by name."""


def get_task(name: str) -> Task:
    """The task called ``name`` (a :class:`~kuramoto_env.ConfigError` naming the choices if none)."""
    if name not in TASKS:
        raise ConfigError(f"unknown task {name!r}; choose one of {tuple(TASKS)}")
    return TASKS[name]

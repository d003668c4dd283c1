"""The benchmark's plan per task: the trainer settings, graphs, policies and seeds each task runs.

The problems and their splits are the registered tasks (``kuramoto_env.tasks``: ``paper-v1``,
``effort-v1``, ``phase-v1``); this module adds what the benchmark does with each: the trainer
configuration every policy is trained with, the graphs, the trained policies, the training seeds,
the constant gains the reference is chosen from, the RL rows and the effort sweep.

Splits. Every condition is drawn with the task's law by the generator of one seed: training
conditions from the training seed (``0, 1, 2`` by default: one per trained model, which also
initialises its parameters), validation conditions from ``VALIDATION_SEED``, test conditions from
``TEST_SEED``. Every choice of the benchmark (the constant gain's value, a run's ``keep_best``
epoch, the effort weight of a point of the Pareto figure) is made on training or validation data;
the test set is read once per policy, by :func:`experiments.study.plan.test_metrics`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from kuramoto_env import ConfigError
from kuramoto_env.choices import TOPOLOGIES
from kuramoto_env.tasks import TEST_SEED, VALIDATION_SEED
from kuramoto_env.tasks import get_task as get_registered
from train.config import POLICIES, PRESETS, TrainConfig, from_task

__all__ = [
    "StudyTask",
    "TASKS",
    "TRAIN_SEEDS",
    "VALIDATION_SEED",
    "TEST_SEED",
    "get_task",
]

BENCHMARK_POLICIES = ("ph", "centralised_mlp", "distributed_mlp", "gru")
"""The trained policies of every task (fixed here: a policy added to the trainers is not silently
added to the plan)."""
TRAIN_SEEDS = (0, 1, 2)
"""Default training seeds of a row (a task may have more)."""


@dataclass(frozen=True)
class StudyTask:
    """One task of the benchmark: a registered task and what the benchmark runs on it.

    Attributes:
        config: the trainer configuration of the pH controller on this task (the task's problem
            and splits, :func:`train.config.from_task`); baselines use it with another ``policy``
            (the pH-only fields unused).
        topologies: the coupling graphs it is run on.
        policies: the trained policies.
        seeds: training seeds (one trained model each).
        gains: the constant gains the best-constant-gain reference is chosen from (on validation).
        rl: ``(topology, policies, algos)`` run by MAPPO / IPPO as well, or ``None``.
        betas: effort weights of the Pareto figure (on ``pareto_topology``), ``()`` for none.
        pareto_policies: the policies trained at every effort weight.
        key: the study task's name when it differs from the registered task's (a twin of
            another study task on the same problem, e.g. with another controller step).
        variants: trained rows that are a policy of :data:`train.config.POLICIES` with other
            settings: ``{row: {"policy": name, **config changes}}``; a row of ``policies``.
        baselines_from: another study task on the same problem whose trained baselines (every
            policy of it that is not a row of this one) this one's tables and verdict read
            instead of training them again.
    """

    config: TrainConfig
    topologies: tuple[str, ...] = TOPOLOGIES
    policies: tuple[str, ...] = BENCHMARK_POLICIES
    seeds: tuple[int, ...] = TRAIN_SEEDS
    gains: tuple[float, ...] = (0.0, 1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0, 50.0)
    rl: tuple[str, tuple[str, ...], tuple[str, ...]] | None = None
    betas: tuple[float, ...] = ()
    pareto_topology: str = "watts_strogatz"
    pareto_policies: tuple[str, ...] = BENCHMARK_POLICIES
    key: str | None = None
    variants: dict[str, dict] = field(default_factory=dict)
    baselines_from: str | None = None

    def __post_init__(self) -> None:
        if self.config.task is None:
            raise ConfigError("a study task's configuration must come from a registered task")
        task = get_registered(self.config.task)
        unknown_pols = set(self.policies) - set(POLICIES) - set(self.variants)
        if unknown_pols:
            raise ConfigError(f"{self.name}: unknown policies {sorted(unknown_pols)}")
        for row, changes in self.variants.items():
            if changes.get("policy") not in POLICIES or row in POLICIES:
                raise ConfigError(f"{self.name}: variant {row!r} must name a policy of its own")
        if set(self.seeds) & {task.val_seed, task.test_seed}:
            raise ConfigError(f"{self.name}: training seeds overlap the held-out seeds")
        unknown = set(self.topologies) - set(TOPOLOGIES)
        if unknown:
            raise ConfigError(f"{self.name}: unknown topologies {sorted(unknown)}")
        if task.env.omega_seed is None:
            raise ConfigError(f"{self.name}: a study task fixes its network (omega_seed)")

    @property
    def name(self) -> str:
        """The study task's name (``key``, else the registered task's): the folder of its runs."""
        return self.key or str(self.config.task)

    @property
    def registered(self) -> str:
        """The registered task (``kuramoto_env.tasks``) whose problem and splits it uses."""
        return str(self.config.task)

    @property
    def summary(self) -> str:
        """What the task asks and why (the registered task's summary)."""
        return get_registered(self.registered).summary

    @property
    def n_val(self) -> int:
        """Conditions of the validation split."""
        return get_registered(self.registered).n_val

    @property
    def n_test(self) -> int:
        """Conditions of the test split."""
        return get_registered(self.registered).n_test

    def rows(self) -> list[tuple[str, str]]:
        """``(study task, policy)`` of every trained direct row of its tables, in order.

        Its own ``policies``, then the baselines of ``baselines_from`` it does not train itself.
        """
        out = [(self.name, p) for p in self.policies]
        if self.baselines_from is not None:
            other = TASKS[self.baselines_from]
            out += [(other.name, p) for p in other.policies if p != "ph" and p not in self.policies]
        return out

    def run_config(
        self, topology: str, policy: str, seed: int, beta: float | None = None
    ) -> TrainConfig:
        """The configuration of one training run: its held-out set is the *validation* split.

        ``metrics.json`` of a run therefore reports validation figures; the test split is
        evaluated separately (:func:`experiments.study.plan.test_metrics`). With ``keep_best`` the
        run keeps the parameters of lowest cost on the validation split.
        """
        changes = {"topology": topology, "seed": seed, **self.variants.get(policy, {})}
        changes.setdefault("policy", policy)
        if not self.config.keep_best:
            changes["n_val"] = 0
        if beta is not None:
            changes["beta"] = beta
        return self.config.replace(
            test_seed=VALIDATION_SEED,
            n_test=self.n_val,
            fine_check=False,
            preset=self.name,
            **changes,
        )


TASKS: dict[str, StudyTask] = {
    "effort-v1": StudyTask(
        config=from_task("effort-v1", base=PRESETS["study"], preset="effort-v1"),
        topologies=("watts_strogatz", "square_lattice"),
        rl=("watts_strogatz", ("ph", "distributed_mlp"), ("mappo", "ippo")),
        betas=(1e-4, 1e-3, 1e-2),
    ),
    "phase-v1": StudyTask(
        config=from_task("phase-v1", base=PRESETS["study"], preset="phase-v1"),
        topologies=("watts_strogatz", "square_lattice"),
    ),
    "paper-v1": StudyTask(
        config=from_task("paper-v1", base=PRESETS["paper"], preset="paper-v1", n_train=1),
        topologies=("watts_strogatz", "square_lattice", "erdos_renyi", "complete"),
        # five seeds: its runs are cheap, and its pH rows amplify rounding differences
        seeds=(0, 1, 2, 3, 4),
        gains=(0.0, 1.0, 3.0, 10.0, 20.0, 30.0, 50.0, 100.0),
    ),
    "paper-v1-certified": StudyTask(
        config=from_task(
            "paper-v1",
            base=PRESETS["paper"],
            preset="paper-v1-certified",
            n_train=1,
            controller_step="discrete_gradient",
        ),
        key="paper-v1-certified",
        topologies=("watts_strogatz", "square_lattice", "erdos_renyi", "complete"),
        # paper-v1's protocol with the certified controller step; the baselines (no controller
        # step) are paper-v1's. "ph_rest": the same from no stored energy (no bias: xi(0) = 0 is
        # the Hamiltonian's minimum), under which the plain 1/epsilon bound holds. "ph_euler":
        # the authors' Euler step kept in its certified region (ph_policy.euler_region).
        policies=("ph", "ph_rest", "ph_euler"),
        variants={
            "ph_rest": {"policy": "ph", "bias": False},
            "ph_euler": {"policy": "ph", "controller_step": "euler", "euler_theta": 0.5},
        },
        baselines_from="paper-v1",
        seeds=(0, 1, 2),  # the discrete-gradient step does not amplify rounding as Euler does
        gains=(0.0, 1.0, 3.0, 10.0, 20.0, 30.0, 50.0, 100.0),
    ),
}
"""Every task of the benchmark, by name."""


def get_task(name: str) -> StudyTask:
    """The study task called ``name`` (a :class:`~kuramoto_env.ConfigError` naming the choices)."""
    if name not in TASKS:
        raise ConfigError(f"unknown study task {name!r}; choose one of {tuple(TASKS)}")
    return TASKS[name]

"""Typed configuration of the trainers and their presets: one vocabulary from the env to the trainers.

A run's problem is a :class:`kuramoto_env.KuramotoConfig`, the same object the PettingZoo, Gymnasium
and TorchRL envs take: every trainer configuration holds it as its ``env`` field. Around it, the
trainers share the policy's settings (:class:`PolicyConfig`) and the held-out evaluation
(:class:`EvalConfig`); :class:`TrainConfig` (direct training) and :class:`RLConfig` (MAPPO / IPPO)
add their own. All are frozen dataclasses validated at construction (a bad value raises
:class:`~kuramoto_env.ConfigError` naming the field), with a docstring per field, from which
:mod:`train.cli` builds the command line (tyro): every field is a flag, ``--topology``, ``--epochs``,
``--policy``, ... (nested fields without a prefix).

Seeds: ``env.seed`` is the run's seed. It draws ``omega`` (unless ``env.omega_seed`` fixes it), then
the training initial conditions, and initialises the parameters; the held-out set is drawn with
``test_seed`` (default ``seed + 10_000``). The env a run saves (:func:`run_env_config`) has
``omega_seed`` set, so every env built from it has the run's network whatever its own seed.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

from kuramoto_env import ConfigError, KuramotoConfig
from kuramoto_env.tasks import get_task
from kuramoto_env.validation import check_fields, require_non_negative, require_positive
from ph_policy.controller import AlphaBound
from ph_policy.hamiltonians import Hamiltonian

from .logs import LoggerKind

__all__ = [
    "ConfigError",
    "EvalConfig",
    "PolicyConfig",
    "TrainConfig",
    "RLConfig",
    "PRESETS",
    "RL_PRESETS",
    "POLICIES",
    "get_preset",
    "get_rl_preset",
    "from_task",
    "shared_fields",
    "run_env_config",
    "config_from_json",
    "config_to_json",
]

PolicyName = Literal["ph", "centralised_mlp", "distributed_mlp", "gru", "shared_ph"]
ControllerStep = Literal["euler", "rk4", "discrete_gradient"]
Gradient = Literal["bptt", "adjoint"]
LrSchedule = Literal["constant", "cosine"]
Algo = Literal["mappo", "ippo"]

POLICIES = get_args(PolicyName)
"""Policy names, the same for every trainer."""
PH_POLICIES = ("ph", "shared_ph")
"""The policies with the pH structure (they read the pH fields of :class:`PolicyConfig`)."""


@dataclass(frozen=True)
class PolicyConfig:
    """The policy of a run and its architecture (shared by every trainer)."""

    policy: PolicyName = "ph"
    """``ph`` (the pH controller, eq. Controller), ``centralised_mlp``, ``distributed_mlp`` (shared
    weights over neighbourhoods), ``gru`` (distributed, discrete-time) or ``shared_ph`` (the pH
    controller with one set of weights for every agent, which runs on any graph)."""
    epsilon: float = 0.85
    """pH controller's output strict passivity index (the paper: 0.85).

    L2 gain <= 1/epsilon plus the stored-energy term (Theorem 2)."""
    state_dim: int = 2
    """State size per sub-controller (the paper: 2)."""
    hamiltonian: Hamiltonian = "logcosh"
    """pH Hamiltonian: ``logcosh`` (eq. hamiltonian_example), ``quadratic`` or ``mlp`` (a small
    network per agent, ``ph_policy.hamiltonians.MLPHamiltonian``; no bias or amplitude)."""
    alpha_bound: AlphaBound = "schur"
    """pH bound of ``lambda_max(G G^T)`` in ``alpha``: ``schur``, ``collatz`` (tighter) or ``exact``."""
    bias: bool = True
    """Learn the log-cosh bias ``b`` (the stored energy behind a large initial output)."""
    amplitude: float = 0.0
    """``> 0``: learn a per-agent amplitude ``c_i`` of the log-cosh Hamiltonian, starting from this
    value (the stored energy a large output with small inputs needs); ``0``: none (``c_i = 1``)."""
    init_scale: float = 1.0
    """Std of the initial entries of the pH controller's ``G`` and ``A``."""
    controller_step: ControllerStep = "euler"
    """pH controller's step within a sampling period: ``euler`` (the authors'), ``rk4`` or
    ``discrete_gradient`` (dissipative at every step size, ``ph_policy.discrete``)."""
    hidden: int = 32
    """Hidden width of the MLP and GRU baselines."""
    euler_theta: float = 0.0
    """In (0, 1): keep the pH controller's Euler step certified at the task's dt for any weights
    (ph_policy.euler_region's theta at most this; needs controller_step euler); 0: off."""

    def _check_policy(self) -> None:
        require_positive(self, "epsilon", "state_dim", "init_scale", "hidden")
        require_non_negative(self, "amplitude", "euler_theta")
        if self.policy in PH_POLICIES and self.amplitude and self.hamiltonian != "logcosh":
            raise ConfigError("amplitude > 0 exists for hamiltonian='logcosh' only")
        if self.euler_theta and self.policy in PH_POLICIES:
            if self.euler_theta >= 1:
                raise ConfigError(f"euler_theta must be below 1, got {self.euler_theta!r}")
            if self.policy != "ph" or self.controller_step != "euler":
                raise ConfigError("euler_theta > 0 needs policy 'ph' with controller_step 'euler'")
            if self.hamiltonian not in ("logcosh", "quadratic"):
                raise ConfigError("euler_theta > 0 needs the logcosh or quadratic hamiltonian")

    @property
    def unused_fields(self) -> tuple[str, ...]:
        """Fields that the run's policy never reads (changing them cannot change its numbers)."""
        ph: tuple[str, ...]
        ph = ("epsilon", "state_dim", "hamiltonian", "alpha_bound", "bias", "amplitude")
        ph += ("init_scale", "controller_step", "euler_theta")
        return ("hidden",) if self.policy in PH_POLICIES else ph


@dataclass(frozen=True)
class EvalConfig:
    """The held-out evaluation of a run (shared by every trainer)."""

    n_test: int = 256
    """Number of held-out initial conditions (drawn with ``test_seed``)."""
    test_seed: int | None = None
    """Seed of the held-out set; ``None``: ``seed + 10_000`` (always another seed than training)."""
    hold_factor: int = 5
    """The held-out closed loop is simulated up to ``hold_factor * T`` (does consensus hold?)."""
    fine_check: bool = True
    """Also evaluate with a 10x finer step (does the result survive a finer discretisation?)."""

    def _check_eval(self, env: KuramotoConfig) -> None:
        require_positive(self, "n_test", "hold_factor")
        if env.seed is None:
            raise ConfigError("a training run needs an integer seed (--seed)")
        if self.test_seed is not None and self.test_seed == env.seed:
            raise ConfigError(
                "test_seed must differ from seed: the held-out set needs another seed"
            )

    def resolved_test_seed(self, env: KuramotoConfig) -> int:
        """The held-out seed actually used."""
        if self.test_seed is None:
            assert env.seed is not None  # a run's env has a seed (_check_eval)
            return env.seed + 10_000
        return self.test_seed


def _check_problem(env: KuramotoConfig) -> None:
    if env.max_steps is None:
        raise ConfigError("a training run needs a horizon: max_steps must be an integer")
    if env.resample_omega:
        raise ConfigError("the trainers use one network: resample_omega must be false")


PAPER_ENV = get_task("paper-v0").env.replace(seed=0)
"""The problem of the authors' experiment (the task ``paper-v0``, :mod:`kuramoto_env.tasks`):
``K = 0.1 K_c``, ``(theta, x)(0) ~ N(0, 0.1^2)``, ``T = 3`` on 30 grid points, cost and ``r`` on
the frequencies, ``beta = 5e-8``. The gain bound ``+-1000`` is far above the gains any trained
policy reaches; the envs clip to it, the direct trainer does not."""


class _RunMixin:
    """What every trainer's configuration derives from its ``env``: seed, horizon, ``replace``."""

    env: KuramotoConfig

    @property
    def seed(self) -> int:
        """The run's seed (``env.seed``)."""
        assert self.env.seed is not None  # checked by every trainer's configuration (_check_eval)
        return self.env.seed

    @property
    def n_steps(self) -> int:
        """Sampling periods over the horizon (``env.max_steps``)."""
        assert self.env.max_steps is not None  # checked by _check_problem
        return self.env.max_steps

    @property
    def horizon(self) -> float:
        """The horizon ``T = n_steps * dt``."""
        return self.n_steps * self.env.dt

    def replace(self, **changes: Any):
        """A validated copy with ``changes``; names of ``env`` fields go to ``env``."""
        return _replace(self, changes)


@dataclass(frozen=True)
class TrainConfig(_RunMixin, PolicyConfig, EvalConfig):
    """Settings of one direct-training run (defaults: the authors' experiment, the ``paper`` preset).

    Direct training: Adam on the cost of eq. (opt_prob), gradients by backpropagation through the
    simulated closed loop (or the adjoint method), on ``n_train`` fixed initial conditions of the
    network ``env``.
    """

    env: KuramotoConfig = field(default_factory=lambda: PAPER_ENV)
    """The problem: the network, its initial-condition law, the step, the horizon and the cost."""
    preset: str = "paper"
    """Name of the preset these settings started from (informational)."""
    task: str | None = "paper-v0"
    """Name of the registered task the problem and splits started from (informational;
    ``kuramoto_env.tasks``)."""
    epochs: int = 500
    """Number of passes over the training initial conditions."""
    batch_size: int = 0
    """Initial conditions per Adam step; ``0`` = all of them (one step per epoch)."""
    lr: float = 5e-3
    """Adam learning rate (the authors': 5e-3)."""
    lr_schedule: LrSchedule = "constant"
    """``constant`` (the authors') or ``cosine`` (decay to 0 over all Adam steps of the run)."""
    grad_clip: float = 0.0
    """Clip the gradient's global norm to this value before each Adam step; 0 = no clipping."""
    keep_best: bool = False
    """End with the best parameters of the run, not the last ones: with ``n_val > 0`` those of
    lowest validation cost among the checks every ``val_every`` epochs (and the last parameters);
    with ``n_val = 0`` those the epoch of lowest training loss started from (a guard against a late
    divergence)."""
    n_val: int = 0
    """Validation initial conditions (drawn with ``val_seed``) on which ``keep_best`` chooses; 0:
    none (``keep_best`` then reads the training loss)."""
    val_seed: int | None = None
    """Seed of the validation set; ``None``: ``seed + 20_000``. It may equal ``test_seed`` (then
    ``metrics.json`` reports the selection set, as the benchmark's runs do)."""
    val_every: int = 10
    """With ``keep_best`` and ``n_val > 0``: the validation cost ``J`` is computed every this many
    epochs (from the parameters the epoch starts from) and at the end."""
    gradient: Gradient = "bptt"
    """``bptt`` (backpropagation through the rollout) or ``adjoint`` (torchdiffeq, continuous time)."""
    segments: int = 1
    """``bptt`` only: gradient checkpointing over time. Each training rollout is cut into this many
    segments of consecutive steps; the forward pass keeps the states at the segment boundaries, the
    backward pass recomputes one segment at a time, so memory holds one segment's edge-sized terms
    instead of every step's (about ``sqrt(max_steps)`` is best), for about one more forward pass of
    time. The gradients are plain backpropagation's up to rounding. ``1``: plain backpropagation."""
    n_train: int = 1
    """Number of training initial conditions (the authors: one)."""
    threads: int = 1
    """``torch.set_num_threads`` for the run (1 is fastest for these small tensors); 0 = leave."""
    checkpoint_every: int = 50
    """Write a checkpoint (atomically) every this many epochs, and at the end."""
    log_every: int = 10
    """Refresh the progress bar every this many epochs."""
    logger: LoggerKind = "csv"
    """Where per-epoch metrics go besides ``metrics.json``: TorchRL's ``csv`` (the run folder's
    ``logs/``), ``tensorboard``, ``wandb`` or ``none`` (:mod:`train.logs`)."""

    def __post_init__(self) -> None:
        check_fields(self)
        self._check_policy()
        self._check_eval(self.env)
        _check_problem(self.env)
        require_positive(
            self,
            "epochs",
            "n_train",
            "lr",
            "checkpoint_every",
            "log_every",
            "segments",
            "val_every",
        )
        require_non_negative(self, "grad_clip", "threads", "n_val")
        if self.n_val and self.resolved_val_seed() == self.env.seed:
            raise ConfigError(
                "val_seed must differ from seed: the validation set needs another seed"
            )
        if self.segments > self.n_steps:
            raise ConfigError(
                f"segments must be at most max_steps={self.env.max_steps} (one step per segment), "
                f"got {self.segments}"
            )
        if self.segments > 1 and self.gradient != "bptt":
            raise ConfigError(
                "segments > 1 (checkpointing over time) applies to gradient='bptt' only; the "
                "adjoint method's memory does not grow with the horizon"
            )
        if not 0 <= self.batch_size <= self.n_train:
            raise ConfigError(
                f"batch_size must be 0 (full batch) or in 1..n_train={self.n_train}, "
                f"got {self.batch_size}"
            )
        if self.env.noise_std:
            raise ConfigError("the direct trainer simulates no disturbance: noise_std must be 0")
        if self.gradient == "adjoint":
            if self.policy == "gru":
                raise ConfigError(
                    "gradient='adjoint' needs a continuous-time policy; the GRU is discrete-time"
                )
            if self.env.plant != "second_order":
                raise ConfigError("gradient='adjoint' supports plant='second_order' only")

    def resolved_val_seed(self) -> int:
        """The validation seed actually used."""
        return self.seed + 20_000 if self.val_seed is None else self.val_seed


@dataclass(frozen=True)
class RLConfig(_RunMixin, PolicyConfig, EvalConfig):
    """Settings of one RL run (MAPPO / IPPO through TorchRL); defaults: the ``benchmark`` problem.

    The policy and its problem use the same fields as the direct trainer's; the rest are PPO's.
    Rewards: the env's per-agent rewards (``env.reward_mode``); gains are clipped to
    ``[env.action_low, env.action_high]``.
    """

    env: KuramotoConfig = field(default_factory=lambda: BENCHMARK_ENV)
    """The problem (see :class:`TrainConfig`)."""
    preset: str = "benchmark"
    """Name of the direct preset the problem and policy came from (informational)."""
    task: str | None = "benchmark-v0"
    """Name of the registered task the problem started from (informational)."""
    algo: Algo = "mappo"
    """``mappo`` (centralised critic) or ``ippo`` (per-agent critics)."""
    frames: int = 245_760
    """Frames to collect (one frame = one step of one network); rounded up to whole batches."""
    num_envs: int = 32
    """Networks simulated in parallel; one batch = ``num_envs`` whole episodes."""
    minibatch_envs: int = 8
    """Trajectories (episodes) per PPO minibatch; must divide ``num_envs``."""
    ppo_epochs: int = 4
    """Passes of PPO over each collected batch."""
    lr: float = 1e-2
    """Adam learning rate (actor, its log-std and critic)."""
    gamma: float = 0.99
    """Discount factor."""
    lmbda: float = 0.95
    """GAE's lambda."""
    clip_epsilon: float = 0.2
    """PPO's ratio clipping."""
    entropy_coef: float = 1e-4
    """Weight of the entropy bonus."""
    critic_coef: float = 1.0
    """Weight of the critic's loss."""
    max_grad_norm: float = 1.0
    """Clip the gradient's global norm to this value before each Adam step."""
    init_log_std: float = 3.0
    """Initial log standard deviation of the Gaussian exploration (per agent, learned); 3 gives a
    std of 20, the scale of the gains that synchronise the benchmark networks."""
    critic_hidden: int = 64
    """Hidden width of the critic's MultiAgentMLP."""
    critic_depth: int = 2
    """Hidden layers of the critic."""
    share_critic: bool = True
    """IPPO: one critic network shared by all agents (false: one per agent)."""
    reward_scale: float = 0.0
    """Rewards are multiplied by this before GAE; 0 = ``1 / max_steps``, so that an episode's return
    is minus the direct trainer's cost ``J`` (times ``N`` for the local reward)."""
    eval_every: int = 10
    """A learning-curve point (held-out r(T) of the deterministic policy) every this many batches."""
    curve_ics: int = 256
    """Held-out initial conditions per learning-curve point (the first of the held-out set)."""
    threads: int = 1
    """``torch.set_num_threads`` for the run; 0 = leave it."""
    checkpoint_every: int = 20
    """Write a checkpoint (atomically) every this many batches, and at the end."""
    log_every: int = 1
    """Refresh the progress bar every this many batches."""
    logger: LoggerKind = "csv"
    """Where per-batch metrics go besides ``metrics.json`` (:mod:`train.logs`; see
    :class:`TrainConfig`)."""

    def __post_init__(self) -> None:
        check_fields(self)
        self._check_policy()
        self._check_eval(self.env)
        _check_problem(self.env)
        require_positive(self, "frames", "num_envs", "minibatch_envs", "ppo_epochs", "lr")
        require_positive(self, "clip_epsilon", "max_grad_norm", "critic_hidden", "critic_depth")
        require_positive(self, "eval_every", "curve_ics", "checkpoint_every", "log_every")
        require_non_negative(self, "entropy_coef", "critic_coef", "reward_scale", "threads")
        for name in ("gamma", "lmbda"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.num_envs % self.minibatch_envs:
            raise ConfigError(
                f"minibatch_envs={self.minibatch_envs} must divide num_envs={self.num_envs} "
                "(minibatches are whole episodes)"
            )

    def direct_config(self) -> TrainConfig:
        """The direct trainer's view of the same problem, policy and evaluation.

        The RL trainer evaluates with the direct trainer's :func:`train.direct.evaluate`, on the
        same held-out set as a direct run of the same preset and seed.
        """
        return TrainConfig(
            env=self.env,
            preset=self.preset,
            task=self.task,
            threads=self.threads,
            **shared_fields(self),
        )


def shared_fields(cfg: PolicyConfig | EvalConfig) -> dict[str, Any]:
    """The policy and evaluation fields of ``cfg``, which every trainer's configuration shares."""
    names = [f.name for cls in (PolicyConfig, EvalConfig) for f in dataclasses.fields(cls)]
    return {name: getattr(cfg, name) for name in names}


def _replace(cfg: Any, changes: dict[str, Any]) -> Any:
    own = {f.name for f in dataclasses.fields(cfg)}
    env_names = {f.name for f in dataclasses.fields(KuramotoConfig)}
    unknown = sorted(set(changes) - own - env_names)
    if unknown:
        raise ConfigError(f"unknown configuration field(s) {unknown}")
    env_changes = {k: v for k, v in changes.items() if k not in own}
    mine = {k: v for k, v in changes.items() if k in own}
    if env_changes:
        mine["env"] = mine.get("env", cfg.env).replace(**env_changes)
    return dataclasses.replace(cfg, **mine)


def run_env_config(cfg: TrainConfig | RLConfig) -> KuramotoConfig:
    """The env of a run: ``cfg.env`` with ``omega_seed`` fixed to the run's ``omega``.

    Every env built from it (any front-end, any seed) has the network the run trained on: the same
    graph, ``omega`` and ``K``; its seed then only draws initial conditions.
    """
    env = cfg.env
    return env if env.omega_seed is not None else env.replace(omega_seed=env.seed)


BENCHMARK_ENV: KuramotoConfig = get_task("benchmark-v0").env.replace(seed=0)
"""The harder benchmark problem (the task ``benchmark-v0``): ``theta(0) ~ U(-pi/4, pi/4)``,
``x(0) ~ N(0, 0.5^2)``, ``dt = 0.05`` over ``T = 3``; otherwise the paper's."""


def from_task(task: str, base: TrainConfig | None = None, **changes: Any) -> TrainConfig:
    """``base``'s trainer settings on the registered task's problem and splits, then ``changes``.

    The problem is the task's configuration with ``seed`` 0 (``changes`` may set another), the
    splits its ``n_train``, ``n_val``, ``n_test``, ``val_seed`` and ``test_seed``
    (:mod:`kuramoto_env.tasks`); everything else comes from ``base`` (default: the ``paper``
    preset's settings).
    """
    t = get_task(task)
    base = TrainConfig() if base is None else base
    splits: dict[str, Any] = {
        "n_train": t.n_train,
        "n_val": t.n_val,
        "n_test": t.n_test,
        "val_seed": t.val_seed,
        "test_seed": t.test_seed,
    }
    own = {f.name for f in dataclasses.fields(base)}
    mine = {k: v for k, v in changes.items() if k in own}
    env_changes = {"seed": base.env.seed, **{k: v for k, v in changes.items() if k not in own}}
    env = t.env.replace(**env_changes)
    return dataclasses.replace(base, env=mine.pop("env", env), task=t.name, **{**splits, **mine})


_GRID_SETTINGS: dict[str, Any] = dict(
    preset="grid",
    # the pH controller: L2 gain <= 1/0.1 (no bias: its state starts at the Hamiltonian's minimum,
    # with no stored energy), advanced by the certified discrete-gradient step
    epsilon=0.1,
    controller_step="discrete_gradient",
    init_scale=0.3,
    bias=False,
    alpha_bound="collatz",
    hidden=32,
    epochs=100,
    lr=1e-2,
    lr_schedule="cosine",
    grad_clip=10.0,  # the swing plant's first epochs have large gradients
    keep_best=True,  # on the task's validation split, every 10 epochs
    val_every=10,
    hold_factor=1,
    fine_check=False,
)

PRESETS: dict[str, TrainConfig] = {
    "paper": TrainConfig(),
    "paper_multi": TrainConfig(
        preset="paper_multi",
        n_train=32,
        batch_size=8,
        epochs=1000,
        lr=1e-2,
        lr_schedule="cosine",
        keep_best=True,
        # pH only: a learned Hamiltonian amplitude (the stored energy a large
        # output needs), smaller initial G and A, the tighter certified Collatz bound in alpha
        # (same guarantee, less surplus damping), and the controller advanced by the
        # discrete-gradient step (dissipative at every step: no forward-Euler oscillation to
        # exploit).
        amplitude=1.0,
        init_scale=0.3,
        alpha_bound="collatz",
        controller_step="discrete_gradient",
    ),
    "benchmark": from_task(
        "benchmark-v0",
        preset="benchmark",
        batch_size=64,
        epochs=100,
        lr=2e-2,
        lr_schedule="cosine",
        keep_best=True,
        # pH only: L2 gain <= 1/0.05 = 20 instead of 1.18 (gains of the size the task needs).
        epsilon=0.05,
    ),
    "demo": from_task(
        "demo-v0",
        preset="demo",
        epochs=300,
        lr=2e-2,  # 4x the paper's: 300 epochs instead of 500, on 8 conditions
        checkpoint_every=100,
        fine_check=False,
    ),
    "grid": from_task("grid39-trip-v1", **_GRID_SETTINGS),
}
PRESETS["study"] = from_task(
    "effort-v1",
    base=PRESETS["paper_multi"],
    preset="study",
    n_train=32,
    batch_size=8,
    epochs=150,
    lr=1e-2,
    lr_schedule="cosine",
    keep_best=True,  # on the task's validation split
    # pH only: the paper_multi recipe with L2 gain <= 1/0.05 = 20 (gains of the size these tasks
    # need); fixed before any result, not tuned on any split
    epsilon=0.05,
    amplitude=1.0,
    init_scale=0.3,
    alpha_bound="collatz",
    controller_step="discrete_gradient",
    hold_factor=5,
)
"""The named presets of the direct trainer; the comments say why each setting. Each starts from a
task of :mod:`kuramoto_env.tasks` (``paper``, ``paper_multi``: ``paper-v0``; ``benchmark``:
``benchmark-v0``; ``demo``: ``demo-v0``; ``grid``: ``grid39-trip-v1``, the recipe of every grid
task; ``study``: ``effort-v1``, the recipe of the benchmark's ``effort-v1`` and ``phase-v1``;
:func:`from_task` moves a preset to another task)."""


def get_preset(name: str) -> TrainConfig:
    """The direct preset called ``name``."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {tuple(PRESETS)}")
    return PRESETS[name]


def get_rl_preset(name: str = "benchmark") -> RLConfig:
    """An :class:`RLConfig` on the problem, policy and evaluation of the direct preset ``name``."""
    base = get_preset(name)
    return RLConfig(env=base.env, preset=name, task=base.task, **shared_fields(base))


RL_PRESETS = {name: get_rl_preset(name) for name in ("benchmark", "paper", "paper_multi")}
"""RL configurations on the problems of the direct presets."""


def config_to_json(cfg: TrainConfig | RLConfig) -> dict[str, Any]:
    """A configuration as plain JSON types (``env`` through :meth:`KuramotoConfig.to_json`)."""
    out = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name != "env"}
    return {"kind": type(cfg).__name__, "env": cfg.env.to_json(), **out}


def config_from_json(data: Any, source: str = "config") -> TrainConfig | RLConfig:
    """Rebuild and validate a configuration written by :func:`config_to_json`.

    Raises:
        ConfigError: not a JSON object of a known kind, an unknown field or a bad value; the
            message starts with ``source`` (e.g. the file's path).
    """
    if isinstance(data, str | bytes):
        try:
            data = json.loads(data)
        except json.JSONDecodeError as err:
            raise ConfigError(f"{source}: not valid JSON ({err})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a configuration must be a JSON object")
    kinds = {"TrainConfig": TrainConfig, "RLConfig": RLConfig}
    data = dict(data)
    kind = kinds.get(data.pop("kind", None))
    if kind is None:
        raise ConfigError(f"{source}: 'kind' must be one of {tuple(kinds)}")
    if "env" not in data:
        raise ConfigError(f"{source}: no 'env' (the problem's configuration)")
    try:
        env = KuramotoConfig.from_json(data.pop("env"))
        names = {f.name for f in dataclasses.fields(kind)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"unknown field(s) {unknown}")
        return kind(env=env, **data)
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from None

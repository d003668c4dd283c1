"""Typed settings of the RL trainer (:mod:`train.rl`), their validation and command-line flags.

Kept apart from :mod:`train.rl` so that the command line builds its parser without importing
TorchRL. :class:`RLConfig` holds the RL settings; :func:`train_config` maps them onto the direct
trainer's :class:`~train.config.TrainConfig` of the same problem and policy.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import typing
from dataclasses import dataclass, fields
from pathlib import Path

from kuramoto_env.graphs import TOPOLOGIES

from .config import (
    PRESETS,
    TrainConfig,
    check_type,
    field_docs,
    get_preset,
    parse_bool,
    validate,
)

__all__ = [
    "ALGOS",
    "RL_POLICIES",
    "REWARD_MODES",
    "RLConfig",
    "RL_FIELD_DOCS",
    "validate_rl",
    "rl_config_from_dict",
    "train_config",
    "add_rl_arguments",
    "rl_config_from_args",
    "RESUMABLE_FIELDS",
]

ALGOS = ("mappo", "ippo")
RL_POLICIES = {
    "ph": "ph",
    "mlp": "centralised_mlp",
    "distributed_mlp": "distributed_mlp",
    "gru": "gru",
}
"""RL policy names -> the direct trainer's ``TrainConfig.policy``."""

REWARD_MODES = ("global", "local")

# Settings that may change when a run is resumed: they do not enter the arithmetic of the batches
# already done (``frames`` only extends or shortens the run: batch k does not depend on it).
RESUMABLE_FIELDS = ("threads", "log_every", "checkpoint_every", "frames")


@dataclass
class RLConfig:
    """Settings of one RL run (defaults: the acceptance runs on the ``benchmark`` preset).

    Every field has a docstring below; ``python -m train rl`` exposes each as ``--field-name``.
    """

    algo: str = "mappo"
    """``mappo`` (centralised critic) or ``ippo`` (per-agent critics)."""
    policy: str = "ph"
    """``ph`` (eq. Controller), ``mlp`` (centralised MLP), ``distributed_mlp`` or ``gru``."""
    preset: str = "benchmark"
    """Direct-trainer preset giving the problem (graph law, omega, K, initial conditions, dt, T)
    and the policy's architecture."""
    topology: str = "watts_strogatz"
    """Coupling = communication graph: one of ``kuramoto_env.TOPOLOGIES``."""
    n_agents: int = 64
    """Number of oscillators ``N`` (a perfect square for ``square_lattice``)."""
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
    """Initial log standard deviation of the Gaussian exploration (per agent, learned); 3 gives
    a std of 20, the scale of the gains that synchronise the benchmark networks."""
    critic_hidden: int = 64
    """Hidden width of the critic's MultiAgentMLP."""
    critic_depth: int = 2
    """Hidden layers of the critic."""
    share_critic: bool = True
    """IPPO: one critic network shared by all agents (``False``: one per agent)."""
    reward_scale: float = 0.0
    """Rewards are multiplied by this before GAE; 0 = ``1 / (T / dt)``, so that an episode's
    return is minus the direct trainer's cost ``J`` of eq. (opt_prob) (global reward)."""
    reward_mode: str = "local"
    """``local``: agent ``i`` gets ``-(sum_j P_ij sin^2(z_j - z_i) + beta u_i^2)`` (its share of
    ``-N l``); ``global``: every agent gets ``-l`` (see the module docstring of ``train.rl``)."""
    action_bound: float = 1000.0
    """The env clips every plant gain to ``[-action_bound, action_bound]`` (the direct trainer
    does not clip; trained pH gains stay near 100)."""
    eval_every: int = 10
    """A learning-curve point (held-out r(T) of the deterministic policy) every this many batches."""
    curve_ics: int = 256
    """Held-out initial conditions per learning-curve point (the first of the held-out set)."""
    n_test: int = 0
    """Held-out initial conditions of the final evaluation; 0 = the preset's ``n_test``."""
    fine_check: bool = True
    """Also run the direct trainer's dt/10 discretisation check in the final evaluation."""
    seed: int = 0
    """Seed of everything: omega and held-out set (as the direct trainer), parameters, episodes."""
    device: str = "cpu"
    """Torch device."""
    dtype: str = "float32"
    """``float32`` or ``float64``."""
    threads: int = 1
    """``torch.set_num_threads`` for the run; 0 = leave it."""
    checkpoint_every: int = 20
    """Write a checkpoint (atomically) every this many batches, and at the end."""
    log_every: int = 1
    """Refresh the progress bar every this many batches."""

    def to_dict(self) -> dict:
        """Plain dict of all fields (for ``config.json``)."""
        return dataclasses.asdict(self)


RL_FIELD_DOCS = field_docs(RLConfig)


def validate_rl(cfg: RLConfig) -> RLConfig:
    """Check every field's type and value; raise ``ValueError`` naming the first bad field."""
    if not isinstance(cfg, RLConfig):
        raise ValueError(f"expected an RLConfig, got {type(cfg).__name__}")
    for name, kind in typing.get_type_hints(RLConfig).items():
        check_type(name, getattr(cfg, name), kind, what="RL config field")
    choices = {
        "algo": ALGOS,
        "policy": tuple(RL_POLICIES),
        "preset": tuple(PRESETS),
        "topology": TOPOLOGIES,
        "reward_mode": REWARD_MODES,
        "dtype": ("float32", "float64"),
    }
    for name, allowed in choices.items():
        if getattr(cfg, name) not in allowed:
            raise ValueError(f"unknown {name} {getattr(cfg, name)!r}; choose one of {allowed}")
    for name in (
        "n_agents",
        "frames",
        "num_envs",
        "minibatch_envs",
        "ppo_epochs",
        "critic_hidden",
        "critic_depth",
        "eval_every",
        "curve_ics",
        "checkpoint_every",
        "log_every",
    ):
        if getattr(cfg, name) <= 0:
            raise ValueError(f"{name} must be positive, got {getattr(cfg, name)}")
    for name in ("lr", "clip_epsilon", "max_grad_norm", "action_bound"):
        value = getattr(cfg, name)
        if not math.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be a finite number > 0, got {value}")
    for name in ("entropy_coef", "critic_coef", "reward_scale"):
        value = getattr(cfg, name)
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be a finite number >= 0, got {value}")
    for name in ("gamma", "lmbda"):
        value = getattr(cfg, name)
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {value}")
    if not math.isfinite(cfg.init_log_std):
        raise ValueError(f"init_log_std must be finite, got {cfg.init_log_std}")
    if cfg.num_envs % cfg.minibatch_envs:
        raise ValueError(
            f"minibatch_envs={cfg.minibatch_envs} must divide num_envs={cfg.num_envs} "
            "(minibatches are whole episodes)"
        )
    if cfg.n_test < 0 or cfg.threads < 0:
        raise ValueError("n_test and threads must be >= 0")
    validate(train_config(cfg, check=False))  # the problem's own checks (n_agents, topology...)
    return cfg


def rl_config_from_dict(data: dict) -> RLConfig:
    """Rebuild (and validate) a config from ``config.json``'s content; unknown keys raise."""
    if not isinstance(data, dict):
        raise ValueError(f"an RL config must be a JSON object, got {type(data).__name__}")
    known = {f.name for f in fields(RLConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"unknown RL config fields {unknown}; known: {sorted(known)}")
    return validate_rl(RLConfig(**data))


def train_config(cfg: RLConfig, check: bool = True) -> TrainConfig:
    """The direct trainer's :class:`TrainConfig` of the same problem and policy.

    The preset with this run's topology, ``N``, policy, seed, device and dtype (and ``n_test`` /
    ``fine_check`` for the evaluation): :func:`train.direct.build_problem` of it gives the graph,
    ``omega``, ``K`` and the held-out set, :func:`train.direct.make_policy` the policy.
    """
    if check:
        validate_rl(cfg)
    base = get_preset(cfg.preset)
    return dataclasses.replace(
        base,
        topology=cfg.topology,
        n_agents=cfg.n_agents,
        policy=RL_POLICIES.get(cfg.policy, cfg.policy),
        seed=cfg.seed,
        device=cfg.device,
        dtype=cfg.dtype,
        threads=cfg.threads,
        n_test=cfg.n_test or base.n_test,
        fine_check=cfg.fine_check,
    )


# --------------------------------------------------------------------------- command line
def add_rl_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``python -m train rl``: ``--out``, ``--resume`` and one per :class:`RLConfig` field."""
    parser.add_argument("--out", type=Path, default=None, help="output folder")
    parser.add_argument("--resume", action="store_true", help="continue the run found in --out")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    hints = typing.get_type_hints(RLConfig)
    group = parser.add_argument_group("RL configuration")
    for f in fields(RLConfig):
        kind = hints[f.name]
        group.add_argument(
            "--" + f.name.replace("_", "-"),
            dest=f.name,
            type=parse_bool if kind is bool else kind,
            default=None,
            metavar=kind.__name__.upper(),
            help=f"{RL_FIELD_DOCS.get(f.name, '')} (default: {f.default!r})",
        )


def rl_config_from_args(args: argparse.Namespace) -> RLConfig:
    """The :class:`RLConfig` of the parsed flags (defaults for the others), validated."""
    given = {f.name: getattr(args, f.name) for f in fields(RLConfig)}
    return validate_rl(RLConfig(**{k: v for k, v in given.items() if v is not None}))

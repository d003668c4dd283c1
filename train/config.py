"""Typed configuration of the direct trainer, its presets, and validation.

A :class:`TrainConfig` holds every setting of one run; the presets (:data:`PRESETS`) are instances of
it, and command-line flags override single fields (:func:`apply_overrides`). :func:`validate` checks
types and values at start, so a bad configuration fails before any work with a message that names
the field.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, fields

from kuramoto_env.graphs import TOPOLOGIES
from kuramoto_env.physics import INTEGRATORS, PLANTS

from .rollout import COST_ON

__all__ = [
    "TrainConfig",
    "PRESETS",
    "POLICIES",
    "GRADIENTS",
    "get_preset",
    "apply_overrides",
    "validate",
    "config_from_dict",
    "unused_fields",
]

POLICIES = ("ph", "centralised_mlp", "distributed_mlp", "gru")
GRADIENTS = ("bptt", "adjoint")
THETA0_DISTRIBUTIONS = ("normal", "uniform")
DTYPES = ("float32", "float64")
CONTROLLER_STEPS = ("euler", "rk4", "discrete_gradient")


@dataclass
class TrainConfig:
    """Settings of one direct-training run (defaults: the authors' experiment, the ``paper`` preset).

    Every field has a docstring below; the CLI exposes each as ``--field-name``.
    """

    preset: str = "paper"
    """Name of the preset these settings started from (informational)."""
    topology: str = "watts_strogatz"
    """Coupling = communication graph: one of ``kuramoto_env.TOPOLOGIES``."""
    n_agents: int = 64
    """Number of oscillators ``N`` (a perfect square for ``square_lattice``)."""
    graph_seed: int = 1
    """Seed of the random graphs (Erdos-Renyi, Watts-Strogatz); the authors use 1."""
    plant: str = "second_order"
    """``second_order`` (eq. passive_kuramoto, the authors' plant) or ``first_order`` (eq. kuramoto)."""
    policy: str = "ph"
    """``ph`` (eq. Controller), ``centralised_mlp``, ``distributed_mlp`` or ``gru``."""
    epochs: int = 500
    """Number of passes over the training initial conditions."""
    batch_size: int = 0
    """Initial conditions per Adam step; ``0`` = all of them (one step per epoch)."""
    lr: float = 5e-3
    """Adam learning rate (the authors' 5e-3)."""
    lr_schedule: str = "constant"
    """``constant`` (the authors') or ``cosine`` (decay to 0 over all Adam steps of the run)."""
    grad_clip: float = 0.0
    """Clip the gradient's global norm to this value before each Adam step; 0 = no clipping."""
    keep_best: bool = False
    """End with the parameters that the epoch of lowest training loss started from (its loss: the
    mean over its mini-batches), not the last ones: a guard against a late divergence."""
    horizon: float = 3.0
    """Training horizon ``T``."""
    dt: float = 3.0 / 29.0
    """Sampling period; ``horizon / dt`` must be an integer (the authors: 30 grid points on [0, 3])."""
    integrator: str = "euler"
    """``euler`` (the authors') or ``rk4``, for the plant and the controller within a period."""
    controller_step: str = "euler"
    """pH controller's step within a period: ``euler`` (the authors'), ``rk4`` or
    ``discrete_gradient`` (dissipative at every step size; ``ph_policy.discrete``)."""
    gradient: str = "bptt"
    """``bptt`` (backpropagation through the rollout) or ``adjoint`` (torchdiffeq, continuous time)."""
    coupling_ratio: float = 0.1
    """``K / K_c``; ``K_c`` from the graph and ``omega`` (REFERENCE.md)."""
    omega_std: float = 0.2
    """Standard deviation of the natural frequencies ``omega ~ N(0, omega_std^2)``."""
    theta0_dist: str = "normal"
    """``normal``: ``theta(0) ~ N(0, theta0_scale^2)``; ``uniform``: ``U(-theta0_scale, theta0_scale)``."""
    theta0_scale: float = 0.1
    """Spread of the initial phases (see ``theta0_dist``)."""
    x0_std: float = 0.1
    """Initial frequencies ``x(0) ~ N(0, x0_std^2)`` (second-order plant)."""
    n_train: int = 1
    """Number ``S`` of training initial conditions (the authors: one)."""
    n_test: int = 256
    """Number of held-out initial conditions (drawn with ``test_seed``)."""
    test_seed: int = -1
    """Seed of the held-out set; ``-1`` = ``seed + 10_000`` (always different from the training seed)."""
    hold_factor: int = 5
    """Consensus is checked on the held-out set up to ``hold_factor * horizon``."""
    fine_check: bool = True
    """Also evaluate the held-out set with a 10x finer step (the discretisation check)."""
    cost_on: str = "frequencies"
    """Variable of the disagreement cost and of ``r``: ``frequencies`` (authors) or ``phases``."""
    beta: float = 5e-8
    """Weight of ``|u|^2`` in the stage cost (the authors' 0.5e-7, here on the squared norm)."""
    epsilon: float = 0.85
    """pH controller's output strict passivity index (L2 gain <= 1/epsilon), the paper's 0.85."""
    state_dim: int = 2
    """State size per sub-controller (the paper: 2)."""
    hamiltonian: str = "logcosh"
    """pH Hamiltonian: ``logcosh`` (eq. hamiltonian_example) or ``quadratic``."""
    alpha_bound: str = "schur"
    """pH bound of ``lambda_max(G G^T)`` in ``alpha``: ``schur`` (used here), ``collatz``, ``exact``."""
    bias: bool = True
    """Learn the log-cosh bias ``b`` (the authors' choice: the stored energy behind the large u)."""
    amplitude: float = 0.0
    """``> 0``: learn a per-agent amplitude ``c_i`` of the log-cosh Hamiltonian, starting from this
    value (``ph_policy.hamiltonians.LogCoshHamiltonian``): the stored energy ``H(0) - min H`` that a
    large output with small inputs needs, without a bias of hundreds. ``0``: none (``c_i = 1``)."""
    init_scale: float = 1.0
    """Std of the initial entries of ``G`` and ``A`` (pH): 1.0 reaches the paper's r(T) in 500 epochs."""
    hidden: int = 32
    """Hidden width of the MLP / GRU baselines."""
    seed: int = 0
    """Seed of everything else: omega, training initial conditions, parameters, shuffling."""
    device: str = "cpu"
    """Torch device."""
    dtype: str = "float32"
    """``float32`` or ``float64``."""
    threads: int = 1
    """``torch.set_num_threads`` for the run (1 is fastest for these small tensors); 0 = leave."""
    checkpoint_every: int = 50
    """Write a checkpoint (atomically) every this many epochs, and at the end."""
    log_every: int = 10
    """Refresh the progress bar's loss and r every this many epochs."""

    @property
    def n_steps(self) -> int:
        """Number of sampling periods over the horizon."""
        return round(self.horizon / self.dt)

    @property
    def resolved_test_seed(self) -> int:
        """The held-out seed actually used."""
        return self.seed + 10_000 if self.test_seed == -1 else self.test_seed

    def to_dict(self) -> dict:
        """Plain dict of all fields (for ``config.json``)."""
        return dataclasses.asdict(self)


def field_docs(cls: type) -> dict[str, str]:
    """The docstrings of a dataclass's fields, read from its source (for the CLI help)."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(cls))
    docs: dict[str, str] = {}
    body = tree.body[0].body
    for a, b in zip(body, body[1:], strict=False):
        if (
            isinstance(a, ast.AnnAssign)
            and isinstance(b, ast.Expr)
            and isinstance(b.value, ast.Constant)
        ):
            docs[a.target.id] = " ".join(b.value.value.split())
    return docs


def parse_bool(text: str) -> bool:
    """A command-line boolean: ``true/false``, ``yes/no``, ``on/off`` or ``1/0``."""
    import argparse

    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected a boolean (true/false), got {text!r}")


FIELD_DOCS = field_docs(TrainConfig)

PH_FIELDS = (
    "state_dim",
    "epsilon",
    "hamiltonian",
    "bias",
    "amplitude",
    "alpha_bound",
    "init_scale",
    "controller_step",
)
"""Fields read only when ``policy == "ph"`` (the baselines are static maps or the discrete-time GRU,
which every controller step leaves the same)."""
BASELINE_FIELDS = ("hidden",)
"""Fields read only by the MLP and GRU baselines."""


def unused_fields(policy: str) -> tuple[str, ...]:
    """The fields that do not enter a run of ``policy`` (changing them cannot change its numbers)."""
    return BASELINE_FIELDS if policy == "ph" else PH_FIELDS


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
        # pH only (docs/results.md): a learned Hamiltonian amplitude (the stored energy a large
        # output needs), smaller initial G and A, the tighter certified Collatz bound in alpha
        # (same guarantee, less surplus damping), and the controller advanced by the
        # discrete-gradient step (dissipative at every step: no forward-Euler oscillation to
        # exploit). Without them the sparse graphs stay below 0.9999 or lose consensus after T.
        amplitude=1.0,
        init_scale=0.3,
        alpha_bound="collatz",
        controller_step="discrete_gradient",
    ),
    "benchmark": TrainConfig(
        preset="benchmark",
        n_train=256,
        batch_size=64,
        n_test=1024,
        theta0_dist="uniform",
        theta0_scale=math.pi / 4,
        x0_std=0.5,
        epochs=100,
        lr=2e-2,
        lr_schedule="cosine",
        keep_best=True,
        dt=0.05,
        # pH only: L2 gain <= 1/0.05 = 20 instead of 1.18. With 0.85 the trained controllers got
        # their effort from a period-2 forward-Euler oscillation; with 0.05 they control in
        # continuous time (the dt/10 check agrees) and do better (docs/results.md).
        epsilon=0.05,
    ),
}
"""The named presets; see ``docs/results.md`` for why each setting."""


def get_preset(name: str) -> TrainConfig:
    """A fresh copy of the preset called ``name``."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {tuple(PRESETS)}")
    return dataclasses.replace(PRESETS[name])


def _hints() -> dict[str, type]:
    return typing.get_type_hints(TrainConfig)


def check_type(name: str, value, kind: type, what: str = "config field") -> None:
    """Raise ``ValueError`` unless ``value`` has the field type ``kind`` (no bools for numbers)."""
    if kind is bool:
        ok = isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    else:
        ok = isinstance(value, kind)
    if not ok:
        raise ValueError(
            f"{what} {name!r} must be of type {kind.__name__}, got {value!r} "
            f"({type(value).__name__})"
        )


def validate(cfg: TrainConfig) -> TrainConfig:
    """Check every field's type and value; raise ``ValueError`` naming the first bad field."""
    if not isinstance(cfg, TrainConfig):
        raise ValueError(f"expected a TrainConfig, got {type(cfg).__name__}")
    for name, kind in _hints().items():
        check_type(name, getattr(cfg, name), kind)
    choices = {
        "topology": TOPOLOGIES,
        "plant": PLANTS,
        "policy": POLICIES,
        "integrator": INTEGRATORS,
        "gradient": GRADIENTS,
        "controller_step": CONTROLLER_STEPS,
        "theta0_dist": THETA0_DISTRIBUTIONS,
        "cost_on": COST_ON,
        "hamiltonian": ("logcosh", "quadratic"),
        "dtype": DTYPES,
        "lr_schedule": ("constant", "cosine"),
        "alpha_bound": ("schur", "collatz", "exact"),
    }
    for name, allowed in choices.items():
        if getattr(cfg, name) not in allowed:
            raise ValueError(f"unknown {name} {getattr(cfg, name)!r}; choose one of {allowed}")
    positive = ("epochs", "n_agents", "n_train", "n_test", "state_dim", "hidden")
    for name in positive:
        if getattr(cfg, name) <= 0:
            raise ValueError(f"{name} must be positive, got {getattr(cfg, name)}")
    for name in ("lr", "horizon", "dt", "epsilon", "init_scale", "checkpoint_every", "log_every"):
        value = getattr(cfg, name)
        if not math.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be a finite number > 0, got {value}")
    nonnegative = (
        "coupling_ratio",
        "omega_std",
        "theta0_scale",
        "x0_std",
        "beta",
        "grad_clip",
        "amplitude",
    )
    for name in nonnegative:
        value = getattr(cfg, name)
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be a finite number >= 0, got {value}")
    if cfg.n_agents < 2:
        raise ValueError(f"n_agents must be >= 2, got {cfg.n_agents}")
    if cfg.topology == "square_lattice" and math.isqrt(cfg.n_agents) ** 2 != cfg.n_agents:
        raise ValueError(f"square_lattice needs a square n_agents, got {cfg.n_agents}")
    steps = cfg.horizon / cfg.dt
    if abs(steps - round(steps)) > 1e-6 * max(1.0, steps) or round(steps) < 1:
        raise ValueError(
            f"horizon / dt must be a positive integer, got {cfg.horizon} / {cfg.dt} = {steps}"
        )
    if cfg.batch_size < 0 or cfg.batch_size > cfg.n_train:
        raise ValueError(
            f"batch_size must be 0 (full batch) or in 1..n_train={cfg.n_train}, got {cfg.batch_size}"
        )
    if cfg.hold_factor < 1:
        raise ValueError(f"hold_factor must be >= 1, got {cfg.hold_factor}")
    if cfg.threads < 0:
        raise ValueError(f"threads must be >= 0, got {cfg.threads}")
    if cfg.test_seed == cfg.seed:
        raise ValueError("test_seed must differ from seed: the held-out set needs another seed")
    if cfg.policy == "ph" and cfg.amplitude and cfg.hamiltonian != "logcosh":
        raise ValueError(
            "amplitude > 0 exists for hamiltonian='logcosh' only (a quadratic's amplitude is "
            "already K and b)"
        )
    if cfg.gradient == "adjoint":
        if cfg.policy == "gru":
            raise ValueError(
                "gradient='adjoint' needs a continuous-time policy; the GRU is discrete-time "
                "(use gradient='bptt')"
            )
        if cfg.plant != "second_order":
            raise ValueError("gradient='adjoint' supports plant='second_order' only")
    return cfg


def apply_overrides(cfg: TrainConfig, overrides: dict) -> TrainConfig:
    """Return a copy of ``cfg`` with the given fields replaced; unknown fields raise ``ValueError``."""
    known = {f.name for f in fields(TrainConfig)}
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(f"unknown config fields {sorted(unknown)}; known: {sorted(known)}")
    return dataclasses.replace(cfg, **overrides)


def config_from_dict(data: dict) -> TrainConfig:
    """Rebuild (and validate) a config from ``config.json``'s content."""
    if not isinstance(data, dict):
        raise ValueError(f"a config must be a JSON object, got {type(data).__name__}")
    return validate(apply_overrides(TrainConfig(), data))

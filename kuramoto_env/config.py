"""The one problem definition: typed configuration of a Kuramoto network task.

Every front-end (PettingZoo, Gymnasium, TorchRL) and every trainer takes the same
:class:`KuramotoConfig`: the envs as keyword arguments (parsed by :meth:`KuramotoConfig.from_kwargs`,
which rejects unknown keys with an error that lists the valid ones), the trainers as the ``env``
field of their own configuration. Defaults follow the paper's experiment (second-order plant,
eq. (passive_kuramoto); ``K = 0.1 K_c``; ``T = 3`` on 30 grid points, forward Euler; see
``docs/env.md``). :meth:`KuramotoConfig.to_json` / :meth:`KuramotoConfig.from_json` store a
configuration exactly (custom graphs as edge lists), so a saved run rebuilds its env.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import torch

from .choices import (
    COST_SIGNALS,
    GRID_CASE_NAMES,
    GRID_EVENTS,
    INTEGRATORS,
    PLANTS,
    REWARD_MODES,
    THETA_DISTRIBUTIONS,
    TOPOLOGIES,
    CostOn,
    DType,
    GridCase,
    GridEvent,
    Integrator,
    PlantKind,
    RewardMode,
    ThetaDist,
    Topology,
)
from .power_grid import GRID_CASES, check_grid_params
from .validation import ConfigError, is_int, is_real, require_finite

__all__ = ["KuramotoConfig", "ConfigError"]

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


@dataclass(frozen=True)
class KuramotoConfig:
    """Configuration of a Kuramoto network environment (all front-ends).

    The network: a coupling graph (``topology``), a communication graph (``comm_topology``, default
    the coupling graph), natural frequencies ``omega`` and a coupling ``K``. The episode: initial
    conditions, the step ``dt`` and the limit ``max_steps``. The task: the action bounds, the reward
    and the divergence test.
    """

    n_agents: int = 64
    """Number of oscillators (agents) ``N >= 2``; a perfect square for ``"square_lattice"``."""

    topology: Topology = "complete"
    """Coupling graph ``P``: one of ``complete``, ``erdos_renyi``, ``square_lattice``,
    ``watts_strogatz`` (from Python also a ``networkx.Graph`` with ``n_agents`` nodes). Must be
    connected."""

    graph_params: dict[str, Any] = field(default_factory=dict)
    """Parameters of the coupling topology: ``p`` (Erdos-Renyi, default 0.3); ``k``, ``p``
    (Watts-Strogatz, defaults 5 and 0.3)."""

    graph_seed: int | None = 1
    """Seed of the random topologies (the paper's preset uses 1). Independent of ``seed``."""

    comm_topology: Topology | None = None
    """Communication graph (who observes whom), as ``topology``; ``None`` means the coupling
    graph."""

    comm_graph_params: dict[str, Any] = field(default_factory=dict)
    """Parameters of ``comm_topology`` (as ``graph_params``)."""

    plant: PlantKind = "second_order"
    """``"second_order"`` (eq. (passive_kuramoto), the paper's plant), ``"first_order"``
    (eq. (kuramoto)) or ``"swing"`` (the swing equation of a power grid, with ``grid``)."""

    grid: GridCase | None = None
    """A power grid for the swing plant: ``"case9"``, ``"case39"`` (IEEE 39-bus) or ``"case118"``
    (IEEE 118-bus), Kron-reduced to its generator buses (``docs/grids.md``). It sets ``n_agents``
    (left at its default, or equal to the grid's number of generator buses), the coupling graph and
    ``K_ij`` (``topology`` must stay ``"complete"``), ``P`` (carried as ``omega``), ``M`` and ``D``;
    ``omega_std``, ``omega_seed``, ``resample_omega`` and ``coupling_scale`` are not used."""

    grid_event: GridEvent = "none"
    """A disturbance every network of a grid draws at each reset and keeps for the episode, added
    to the power balance of one machine (:mod:`kuramoto_env.events`): ``"trip"``, one machine,
    uniform over those with ``P_g > 0``, loses its mechanical power ``P_g,i`` (it stays connected
    with its inertia); ``"load"``, a load step of ``U(load_step_low, load_step_high)`` p.u. at a
    uniformly drawn machine's bus; ``"fluctuation"``, a sinusoidal load of amplitude
    ``U(load_step_low, load_step_high)`` p.u., frequency ``U(fluctuation_hz_low,
    fluctuation_hz_high)`` Hz and a uniform phase at a uniformly drawn machine's bus, sampled at
    every step. ``"none"``: the injections of the power flow."""

    load_step_low: float = 1.0
    """Smallest load step of ``grid_event="load"`` (amplitude of ``"fluctuation"``; p.u. of the
    system base)."""

    load_step_high: float = 5.0
    """Largest load step of ``grid_event="load"`` (amplitude of ``"fluctuation"``; p.u.)."""

    fluctuation_hz_low: float = 0.2
    """Lowest frequency of ``grid_event="fluctuation"`` (Hz)."""

    fluctuation_hz_high: float = 2.0
    """Highest frequency of ``grid_event="fluctuation"`` (Hz)."""

    grid_params: dict[str, Any] = field(default_factory=dict)
    """Parameters of the grid model: ``inertia_h`` (s, default 5), ``damping_d`` (p.u., default 2),
    ``xd_prime`` (p.u., default 0.3), all on each machine's rating, and ``comm_threshold`` (default 0:
    the communication graph is the coupling graph; see ``kuramoto_env.power_grid.GRID_PARAMS``)."""

    integrator: Integrator = "euler"
    """``"euler"`` (what the paper trained with) or ``"rk4"``; the gain is held over a step."""

    dt: float = 3.0 / 29.0
    """Sampling period: the paper's horizon ``T = 3`` on 30 grid points gives ``dt = 3/29``."""

    max_steps: int | None = 29
    """Steps per episode before truncation (``29 * dt = T = 3``); ``None``: never truncate."""

    coupling_scale: float = 0.1
    """``K = coupling_scale * K_c(omega)``, the paper's ``K = 0.1 K_c``; ignored if ``coupling``."""

    coupling: float | None = None
    """A fixed coupling strength ``K > 0`` instead of ``coupling_scale * K_c``."""

    omega_std: float = 0.2
    """Natural frequencies ``omega_i ~ N(0, omega_std^2)``, drawn once per network (used for
    ``K_c``; in the dynamics of the first-order plant only)."""

    omega_seed: int | None = None
    """``None``: each network's ``omega`` is drawn from the env's generator when it is seeded;
    an integer: one ``omega`` for every network and episode, the first draw of a generator seeded
    ``omega_seed``, whatever ``seed`` (the trainers' setting: a fixed network, random initial
    conditions)."""

    resample_omega: bool = False
    """Draw a new ``omega`` (and so ``K``) at every reset instead of once per seed."""

    theta_dist: ThetaDist = "normal"
    """Law of the initial phases: ``normal``, ``theta_i(0) ~ N(0, theta_scale^2)``; ``uniform``,
    ``theta_i(0) ~ U(-theta_scale, theta_scale)``."""

    theta_scale: float = 0.1
    """Spread of the initial phases (standard deviation or half-width, see ``theta_dist``)."""

    x_std: float = 0.1
    """Initial frequencies ``x_i(0) ~ N(0, x_std^2)`` (second-order plant). The first-order plant's
    ``x(0)`` is its frequency ``omega`` before any gain is applied."""

    noise_std: float = 0.0
    """Disturbance ``w_i ~ N(0, noise_std^2)`` drawn at every step and held over it (0: none)."""

    action_low: float = -100.0
    """Lower bound of every gain ``u_i``; actions are clipped to ``[action_low, action_high]``."""

    action_high: float = 100.0
    """Upper bound of every gain ``u_i`` (a positive gain is attractive)."""

    reward_mode: RewardMode = "local"
    """``"local"``: agent ``i`` gets ``-(sum_j P_ij sin^2(z_j - z_i) + beta u_i^2)``;
    ``"global"``: every agent gets ``-stage_cost / N``. Summed over agents both give ``-stage_cost``."""

    cost_on: CostOn = "phase"
    """Signal ``z`` of the cost: ``"phase"`` (the paper's text), ``"frequency"`` (authors' code), both
    ``sum_j P_ij sin^2(z_j - z_i)``; or ``"deviation"``, ``x_i^2`` (the swing plant's squared
    frequency deviation; the swing plant takes ``"deviation"`` or ``"frequency"``)."""

    beta: float = 0.0
    """Control penalty ``beta |u|^2`` of the stage cost (the authors' code used about 5e-8)."""

    relative_phases: bool = False
    """Add ``sin(theta_j - theta_i)`` and ``cos(theta_j - theta_i)`` over the neighbours to the
    observation."""

    divergence_threshold: float = 1e3
    """Terminate (with ``reason`` in the infos) when some ``|x_i|`` exceeds this, or a state is
    non-finite."""

    seed: int | None = None
    """Seed of the env's own generator (``omega`` and initial conditions); ``None``: from entropy."""

    dtype: DType = "float32"
    """Floating-point type of the physics: ``"float32"`` or ``"float64"``."""

    device: str = "cpu"
    """Torch device of the physics (``"cpu"``, ``"cuda"``, ...)."""

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> KuramotoConfig:
        """Build a config from keyword arguments; an unknown key raises :class:`ConfigError`."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise ConfigError(
                f"unknown configuration key(s) {unknown}; valid keys are {sorted(names)}"
            )
        return cls(**kwargs)

    def replace(self, **changes: Any) -> KuramotoConfig:
        """Return a copy with ``changes`` applied (validated like :meth:`from_kwargs`)."""
        return self.from_kwargs(**{**self.as_dict(), **changes})

    def as_dict(self) -> dict[str, Any]:
        """Fields as a shallow dict (graphs are not copied)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def to_json(self) -> dict[str, Any]:
        """Fields as plain JSON types; a ``networkx.Graph`` becomes ``{"nodes", "edges"}``.

        :meth:`from_json` of the result equals this configuration.
        """
        out = self.as_dict()
        for name in ("topology", "comm_topology"):
            graph = out[name]
            if isinstance(graph, nx.Graph):
                out[name] = {
                    "nodes": graph.number_of_nodes(),
                    "edges": [
                        [int(i), int(j), float(w)]
                        for i, j, w in sorted(graph.edges(data="weight", default=1.0))
                    ],
                }
        out["graph_params"] = dict(out["graph_params"])
        out["comm_graph_params"] = dict(out["comm_graph_params"])
        out["grid_params"] = dict(out["grid_params"])
        return out

    @classmethod
    def from_json(cls, data: Any) -> KuramotoConfig:
        """Rebuild a configuration from :meth:`to_json`'s output (validated; unknown keys raise)."""
        if not isinstance(data, dict):
            raise ConfigError(
                f"an env configuration must be a JSON object, got {type(data).__name__}"
            )
        data = dict(data)
        for name in ("topology", "comm_topology"):
            value = data.get(name)
            if isinstance(value, dict):
                try:
                    graph = nx.Graph()
                    graph.add_nodes_from(range(int(value["nodes"])))
                    graph.add_weighted_edges_from(
                        (int(i), int(j), float(w)) for i, j, w in value["edges"]
                    )
                except (KeyError, TypeError, ValueError):
                    raise ConfigError(
                        f"{name}: a stored graph needs 'nodes' and 'edges' [i, j, w]"
                    ) from None
                data[name] = graph
        return cls.from_kwargs(**data)

    @property
    def horizon(self) -> float | None:
        """Episode length ``T = max_steps * dt`` (``None`` without a step limit)."""
        return None if self.max_steps is None else self.max_steps * self.dt

    @property
    def torch_dtype(self) -> torch.dtype:
        """``dtype`` as a ``torch.dtype``."""
        return _DTYPES[self.dtype]

    def __post_init__(self) -> None:
        dtype = self.dtype
        if isinstance(dtype, torch.dtype):
            names = {v: k for k, v in _DTYPES.items()}
            if dtype not in names:
                raise ConfigError(f"dtype must be float32 or float64, got {dtype}")
            object.__setattr__(self, "dtype", names[dtype])
        elif dtype not in _DTYPES:
            raise ConfigError(f"dtype must be 'float32' or 'float64', got {dtype!r}")
        object.__setattr__(self, "device", str(torch.device(self.device)))
        if not is_int(self.n_agents):
            raise ConfigError(f"n_agents must be an integer, got {self.n_agents!r}")
        if self.n_agents < 2:
            raise ConfigError(f"n_agents must be >= 2, got {self.n_agents}")
        for name in ("topology", "comm_topology"):
            value = getattr(self, name)
            if value is None and name == "comm_topology":
                continue
            if not isinstance(value, nx.Graph) and value not in TOPOLOGIES:
                raise ConfigError(
                    f"{name} must be one of {TOPOLOGIES} or a networkx.Graph, got {value!r}"
                )
        for name in ("graph_params", "comm_graph_params", "grid_params"):
            if not isinstance(getattr(self, name), dict):
                raise ConfigError(f"{name} must be a dict, got {getattr(self, name)!r}")
        if self.plant not in PLANTS:
            raise ConfigError(f"plant must be one of {PLANTS}, got {self.plant!r}")
        if self.integrator not in INTEGRATORS:
            raise ConfigError(f"integrator must be one of {INTEGRATORS}, got {self.integrator!r}")
        if self.reward_mode not in REWARD_MODES:
            raise ConfigError(
                f"reward_mode must be one of {REWARD_MODES}, got {self.reward_mode!r}"
            )
        if self.cost_on not in COST_SIGNALS:
            raise ConfigError(f"cost_on must be one of {COST_SIGNALS}, got {self.cost_on!r}")
        if self.theta_dist not in THETA_DISTRIBUTIONS:
            raise ConfigError(
                f"theta_dist must be one of {THETA_DISTRIBUTIONS}, got {self.theta_dist!r}"
            )
        self._check_grid()
        if self.omega_seed is not None and self.resample_omega:
            raise ConfigError("omega_seed fixes omega: it cannot be combined with resample_omega")
        if (
            self.topology == "square_lattice"
            and isinstance(self.n_agents, int)
            and math.isqrt(self.n_agents) ** 2 != self.n_agents
        ):
            raise ConfigError(f"square_lattice needs a square n_agents, got {self.n_agents}")
        positive = {"dt": self.dt, "divergence_threshold": self.divergence_threshold}
        if self.coupling is not None:
            positive["coupling"] = self.coupling
        for name, value in positive.items():
            require_finite(name, value, 0, strict=True)
        non_negative = {
            "coupling_scale": self.coupling_scale,
            "omega_std": self.omega_std,
            "theta_scale": self.theta_scale,
            "x_std": self.x_std,
            "noise_std": self.noise_std,
            "beta": self.beta,
        }
        for name, value in non_negative.items():
            require_finite(name, value, 0)
        for name in ("action_low", "action_high"):
            require_finite(name, getattr(self, name))
        if not self.action_low < self.action_high:
            raise ConfigError(
                f"need action_low < action_high, got {self.action_low} >= {self.action_high}"
            )
        if self.max_steps is not None and (not is_int(self.max_steps) or self.max_steps < 1):
            raise ConfigError(f"max_steps must be None or an integer >= 1, got {self.max_steps!r}")
        for name in ("seed", "omega_seed", "graph_seed"):
            value = getattr(self, name)
            if value is not None and not is_int(value):
                raise ConfigError(f"{name} must be None or an integer, got {value!r}")
        for name in ("n_agents", "max_steps", "seed", "graph_seed", "omega_seed"):
            value = getattr(self, name)
            if value is not None:
                if not is_int(value):
                    raise ConfigError(f"{name} must be an integer, got {value!r}")
                object.__setattr__(self, name, int(value))
        for name in (
            "dt",
            "coupling_scale",
            "omega_std",
            "theta_scale",
            "x_std",
            "noise_std",
            "action_low",
            "action_high",
            "beta",
            "divergence_threshold",
            "coupling",
            "load_step_low",
            "load_step_high",
            "fluctuation_hz_low",
            "fluctuation_hz_high",
        ):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, float(value))

    def _check_grid(self) -> None:
        """The swing plant and its grid: each needs the other; the grid fixes ``n_agents``."""
        grid = self.grid
        if self.grid_event not in GRID_EVENTS:
            raise ConfigError(f"grid_event must be one of {GRID_EVENTS}, got {self.grid_event!r}")
        low, high = self.load_step_low, self.load_step_high
        if not (is_real(low) and is_real(high) and 0 < low <= high < math.inf):
            raise ConfigError(
                f"need 0 < load_step_low <= load_step_high (finite), got {low!r}, {high!r}"
            )
        low, high = self.fluctuation_hz_low, self.fluctuation_hz_high
        if not (is_real(low) and is_real(high) and 0 < low <= high < math.inf):
            raise ConfigError(
                f"need 0 < fluctuation_hz_low <= fluctuation_hz_high (finite), got {low!r}, {high!r}"
            )
        if grid is None:
            if self.plant == "swing":
                raise ConfigError(f"plant='swing' needs a grid, one of {tuple(GRID_CASES)}")
            if self.grid_params:
                raise ConfigError("grid_params needs a grid")
            if self.grid_event != "none":
                raise ConfigError(f"grid_event={self.grid_event!r} needs a grid")
            return
        if not isinstance(grid, str) or grid not in GRID_CASES:
            raise ConfigError(f"grid must be None or one of {tuple(GRID_CASES)}, got {grid!r}")
        if self.plant != "swing":
            raise ConfigError(f"grid={grid!r} needs plant='swing', got plant={self.plant!r}")
        try:
            check_grid_params(self.grid_params)
        except ValueError as err:
            raise ConfigError(f"grid_params: {err}") from None
        n = GRID_CASES[grid]
        if self.n_agents not in (n, _DEFAULT_N_AGENTS):
            raise ConfigError(
                f"grid={grid!r} has {n} generator buses, got n_agents={self.n_agents}"
            )
        object.__setattr__(self, "n_agents", n)
        if self.topology != "complete":
            raise ConfigError(
                f"with a grid the coupling graph is the grid's reduced network, but topology is "
                f"{self.topology!r} (a preset's?): set topology='complete' (--topology complete), "
                "or start from a grid task (task='grid39-v0'; --preset grid --task grid39-trip-v1)"
            )
        if self.cost_on == "phase":
            raise ConfigError(
                "the swing plant's cost is on the frequencies: cost_on='deviation' (x_i^2) or "
                "'frequency'; the phase cost would penalise the operating point's angles"
            )


_DEFAULT_N_AGENTS = 64
assert GRID_CASE_NAMES == tuple(GRID_CASES), "GridCase and power_grid.GRID_CASES must agree"

r"""One Kuramoto network: graphs, edge lists, coupling, initial conditions, and the physics step.

:class:`KuramotoProblem` is the single core that the PettingZoo, Gymnasium and TorchRL front-ends
(and the trainers) share. It holds only constants of the network (graphs, edge list, neighbour
table, the Laplacian's pseudo-inverse for ``K_c``: :class:`~kuramoto_env.graphs.LaplacianPinv`);
the dynamic quantities (``theta``, ``x``, ``omega``, ``K``) are tensors of any batch shape
``(*B, N)`` that its methods take and return, so one object serves one network or a batch of ``B``
independent networks on the same graph.

Everything dynamic goes through :mod:`kuramoto_env.physics`: :meth:`KuramotoProblem.step` is
:func:`~kuramoto_env.physics.plant_step` (eq. (kuramoto) or eq. (passive_kuramoto)), the reward is
built from :func:`~kuramoto_env.physics.edge_sin2` (the stage cost of eq. (opt_prob)).

With a power grid (``config.grid``, ``plant="swing"``) the network is the grid reduced to its
generator buses (:func:`~kuramoto_env.power_grid.load_grid`): the coupling graph carries ``K_ij``,
:attr:`KuramotoProblem.grid` holds the model, ``omega`` carries the injections ``P`` (fixed, never
drawn), the coupling factor is 1, and initial conditions are drawn around the operating point.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from .config import KuramotoConfig
from .events import Conditions, draw_event
from .graphs import LaplacianPinv, edge_list, make_graph, neighbour_table, validate_graph
from .physics import edge_sin2, order_parameter, plant_step_and_cost
from .plant import Plant
from .power_grid import GridModel, load_grid

__all__ = ["KuramotoProblem", "new_generator", "entropy_seed"]


def entropy_seed() -> int:
    """A seed from OS entropy (63 bits), what :func:`new_generator` uses for ``seed=None``."""
    return int(np.random.SeedSequence().generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def new_generator(seed: int | None) -> torch.Generator:
    """A fresh CPU ``torch.Generator`` seeded with ``seed`` (or OS entropy if ``None``).

    Every random draw of the package (``omega``, initial conditions, disturbances) is made on the
    CPU in float64 from such a generator and then cast and moved: the same seed gives the same
    numbers on every device and in every dtype. Never touches the global RNG.
    """
    gen = torch.Generator()
    gen.manual_seed(entropy_seed() if seed is None else int(seed))
    return gen


class KuramotoProblem:
    """The constants of a Kuramoto network and the pure functions the environments call.

    Shapes: plant signals are ``(*B, N)``; observations ``(*B, N, obs_dim)``; per-network scalars
    (the coupling ``K / N``) ``(*B, 1)``.

    Args:
        config: a :class:`KuramotoConfig`; keyword arguments override its fields (or build one).
        task: the name of a registered task (:mod:`kuramoto_env.tasks`) whose configuration to
            start from when no ``config`` is given (what the registered env ids pass).
        **overrides: configuration fields (unknown keys raise :class:`~kuramoto_env.ConfigError`).

    Attributes:
        config: the configuration.
        graph: the coupling graph ``P`` (networkx, nodes ``0..N-1``, connected).
        comm_graph: the communication graph (the coupling graph unless configured otherwise).
        edges: :class:`~kuramoto_env.EdgeList` of the coupling graph on ``device`` in ``dtype``.
        neighbour_index: ``(N, W)`` int64, row ``i`` = ``i`` then its communication neighbours,
            padded with ``i`` (:func:`~kuramoto_env.neighbour_table`); ``W = 1 + max degree``.
        neighbour_mask: ``(N, W)`` bool, ``True`` on real entries.
        obs_dim: length of one agent's observation (see :meth:`observe`).
        grid: the :class:`~kuramoto_env.power_grid.GridModel` of ``config.grid`` (else ``None``).
        inertia, damping: ``M`` and ``D`` of the swing plant, ``(N,)`` in ``dtype`` (else ``None``).
        theta_star: the grid's operating point ``(N,)`` in ``dtype`` (else ``None``).
    """

    def __init__(
        self, config: KuramotoConfig | None = None, task: str | None = None, **overrides
    ) -> None:
        if task is not None:
            from .tasks import get_task  # the registry builds problems: imported on use

            task_config = get_task(task).env
            config = task_config if config is None else config
        if config is None:
            config = KuramotoConfig.from_kwargs(**overrides)
        elif overrides:
            config = config.replace(**overrides)
        self.config = cfg = config
        self._fixed_omega: Tensor | None = None
        self.device = torch.device(cfg.device)
        self.dtype = cfg.torch_dtype
        self.grid: GridModel | None = None
        self.inertia = self.damping = self.theta_star = None
        if cfg.grid is not None:
            self.grid = grid = load_grid(cfg.grid, **cfg.grid_params)
            self.graph = grid.graph()
            self.inertia, self.damping, self.theta_star = (
                torch.tensor(v, device=self.device, dtype=self.dtype)
                for v in (grid.inertia, grid.damping, grid.theta_star)
            )
        else:
            self.graph = make_graph(
                cfg.topology, cfg.n_agents, seed=cfg.graph_seed, **cfg.graph_params
            )
        validate_graph(self.graph, require_connected=True)
        if cfg.comm_topology is None:
            self.comm_graph = self.graph if self.grid is None else self.grid.comm_graph()
        else:
            self.comm_graph = make_graph(
                cfg.comm_topology, cfg.n_agents, seed=cfg.graph_seed, **cfg.comm_graph_params
            )
        self.edges = edge_list(self.graph, device=self.device, dtype=self.dtype)
        index, mask = neighbour_table(self.comm_graph)
        self.neighbour_index = torch.as_tensor(index, device=self.device)
        self.neighbour_mask = torch.as_tensor(mask, device=self.device)
        n, width = index.shape
        self.width = width
        # One gather builds [values | mask] from [x, 0, 1]: padding points at the zero slot N, the
        # mask entries at the zero slot or the one slot N + 1 (no concatenation in the hot path).
        value_idx = np.where(mask, index, n)
        mask_idx = np.where(mask, n + 1, n)
        self._obs_index = torch.as_tensor(
            np.concatenate([value_idx, mask_idx], axis=1).reshape(-1), device=self.device
        )
        self._mask_f = self.neighbour_mask.to(self.dtype)
        self.obs_dim = (4 if cfg.relative_phases else 2) * width
        # L^+ omega for K_c (set-up and reset only, never in a step), on the CPU in float64; built
        # on first use (dense pseudo-inverse on small graphs, sparse solves on large ones).
        self._lap_pinv = LaplacianPinv(self.graph)
        degree = self.edges.degree()
        u_max = max(abs(cfg.action_low), abs(cfg.action_high))
        if cfg.cost_on == "deviation":
            degree = torch.full_like(degree, cfg.divergence_threshold**2)
        if cfg.reward_mode == "local":
            self._worst_cost = degree + cfg.beta * u_max**2
        else:
            self._worst_cost = (degree.sum() / n + cfg.beta * u_max**2).expand(n)

    # ------------------------------------------------------------------ parameters and resets
    @property
    def n_agents(self) -> int:
        """Number of oscillators ``N``."""
        return self.config.n_agents

    def critical_coupling(self, omega: Tensor) -> Tensor:
        """Batched ``K_c = N max_ij |(L^+ omega)_i - (L^+ omega)_j|`` of ``omega (*B, N)``: ``(*B,)``.

        The same quantity as :func:`kuramoto_env.critical_coupling`, in float64.
        """
        a = self._lap_pinv(omega)
        return self.n_agents * (a.amax(-1) - a.amin(-1))

    def coupling(self, omega: Tensor) -> Tensor:
        """The coupling ``K`` of each network in float64 on the CPU, shape ``(*B,)``.

        ``K = coupling_scale * K_c(omega)`` (paper: ``K = 0.1 K_c``) unless ``config.coupling`` fixes
        ``K``; ``K_c`` is computed from ``omega`` in float64 (pass the float64 draw for the exact
        value). With a grid: the factor on ``K_ij``, ``config.coupling`` or 1.
        """
        cfg = self.config
        if self.grid is not None:
            return torch.full(omega.shape[:-1], cfg.coupling or 1.0, dtype=torch.float64)
        if cfg.coupling is not None:
            return torch.full(omega.shape[:-1], float(cfg.coupling), dtype=torch.float64)
        return cfg.coupling_scale * self.critical_coupling(omega.detach().cpu())

    def coupling_over_n(self, omega: Tensor) -> Tensor:
        """The factor ``K / N`` of the physics for each network, shape ``(*B, 1)``, in ``dtype``.

        With a grid: the factor on ``K_ij`` (:meth:`coupling`), not divided by ``N``.
        """
        k = self.coupling(omega)
        if self.grid is None:
            k = k / self.n_agents
        return k.to(device=self.device, dtype=self.dtype).unsqueeze(-1)

    def sample_omega(self, batch_shape: tuple[int, ...], generator: torch.Generator) -> Tensor:
        """Natural frequencies ``omega ~ N(0, omega_std^2)``, float64 on the CPU, ``(*batch_shape, N)``.

        Drawn from ``generator``; with ``config.omega_seed`` set, the fixed ``omega`` of that seed
        (expanded, ``generator`` untouched). Cast with :meth:`to_physics` for the dynamics; compute
        ``K`` from this float64 value (:meth:`coupling_over_n`).
        """
        shape = (*batch_shape, self.n_agents)
        if self.grid is not None:  # the injections P of the grid: fixed, nothing drawn
            return torch.tensor(self.grid.power, dtype=torch.float64).expand(shape).clone()
        seed = self.config.omega_seed
        if seed is not None:
            if self._fixed_omega is None:
                gen = new_generator(seed)
                self._fixed_omega = self.config.omega_std * torch.randn(
                    self.n_agents, generator=gen, dtype=torch.float64
                )
            return self._fixed_omega.expand(shape).clone()
        return self.config.omega_std * torch.randn(shape, generator=generator, dtype=torch.float64)

    def to_physics(self, value: Tensor) -> Tensor:
        """``value`` on the network's device in its dtype."""
        return value.to(device=self.device, dtype=self.dtype)

    def draw_initial_state(
        self, batch_shape: tuple[int, ...], generator: torch.Generator
    ) -> tuple[Tensor, Tensor]:
        """The law of the initial conditions: ``(theta(0), x(0))``, float64 on the CPU.

        ``theta_i(0) ~ N(0, theta_scale^2)`` (``theta_dist="normal"``, the paper's) or
        ``U(-theta_scale, theta_scale)`` (``"uniform"``), then ``x_i(0) ~ N(0, x_std^2)`` (the
        paper's ``(theta, x) ~ N(0, 0.1^2)``): all ``theta`` of the batch first, then all ``x``,
        each of shape ``(*batch_shape, N)``, from ``generator`` only. ``x`` is drawn for both
        plants (the first-order plant then replaces it by ``omega``, see
        :meth:`sample_initial_state`), so both consume the generator alike. With a grid the phases
        are drawn around its operating point: ``theta(0) = theta* + draw``.
        """
        cfg = self.config
        shape = (*batch_shape, self.n_agents)
        if cfg.theta_dist == "normal":
            theta = cfg.theta_scale * torch.randn(shape, generator=generator, dtype=torch.float64)
        else:
            draw = torch.rand(shape, generator=generator, dtype=torch.float64)
            theta = cfg.theta_scale * (2.0 * draw - 1.0)
        x = cfg.x_std * torch.randn(shape, generator=generator, dtype=torch.float64)
        if self.grid is not None:
            theta = theta + torch.tensor(self.grid.theta_star, dtype=torch.float64)
        return theta, x

    def sample_initial_state(
        self,
        batch_shape: tuple[int, ...],
        generator: torch.Generator,
        omega: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Sample initial conditions ``(theta(0), x(0))``, each ``(*batch_shape, N)``.

        The draws of :meth:`draw_initial_state`, cast to the network's device and dtype. For the
        first-order plant ``x(0)`` is the frequency before any gain is applied, ``omega`` (which
        must then be given).

        Args:
            batch_shape: leading shape ``B`` (``()`` for one network).
            generator: a CPU ``torch.Generator`` (:func:`new_generator`).
            omega: natural frequencies ``(*batch_shape, N)`` (first-order plant only).
        """
        theta, x = self.draw_initial_state(batch_shape, generator)
        if self.config.plant == "first_order":
            if omega is None:
                raise ValueError("the first-order plant needs omega to set x(0) = omega")
            x = omega.detach().to(device="cpu", dtype=torch.float64).expand(x.shape).clone()
        return self.to_physics(theta), self.to_physics(x)

    def draw_conditions(
        self,
        batch_shape: tuple[int, ...],
        generator: torch.Generator,
        omega: Tensor | None = None,
    ) -> Conditions:
        """Initial conditions and, on a grid, their events: float64 on the CPU.

        The draw order of :mod:`kuramoto_env.events`: the event (``config.grid_event``), then
        :meth:`draw_initial_state`, then a fluctuation's frequencies and phases. For the
        first-order plant ``x0`` is ``omega`` (which must then be given, ``(*batch_shape, N)``
        or ``(N,)``). Cast with :meth:`Conditions.to` for the physics.
        """
        cfg, grid = self.config, self.grid
        event = cfg.grid_event if grid is not None else "none"
        machine = w = freq = phase = None
        if event != "none":
            low, high = cfg.load_step_low, cfg.load_step_high
            machine, w = draw_event(grid, event, batch_shape, generator, low, high)
        theta, x = self.draw_initial_state(batch_shape, generator)
        if event == "fluctuation":
            draw = torch.rand((2, *batch_shape), generator=generator, dtype=torch.float64)
            lo, hi = cfg.fluctuation_hz_low, cfg.fluctuation_hz_high
            freq, phase = lo + (hi - lo) * draw[0], 2 * math.pi * draw[1]
        if cfg.plant == "first_order":
            if omega is None:
                raise ValueError("the first-order plant needs omega to set x(0) = omega")
            x = omega.detach().to(device="cpu", dtype=torch.float64).expand(x.shape).clone()
        return Conditions(theta, x, w, machine, freq, phase)

    def plant(self, omega: Tensor, coupling_over_n: float | Tensor) -> Plant:
        """The :class:`~kuramoto_env.plant.Plant` of networks with ``omega`` and ``K / N``.

        ``omega`` and ``coupling_over_n`` as the physics takes them (:meth:`to_physics`,
        :meth:`coupling_over_n`); the configured plant and integrator; the grid's ``M`` and ``D``.
        """
        cfg = self.config
        return Plant(
            cfg.plant,
            self.edges,
            omega,
            coupling_over_n,
            cfg.integrator,
            self.inertia,
            self.damping,
        )

    # ------------------------------------------------------------------ the step
    def step(
        self,
        theta: Tensor,
        x: Tensor,
        u: Tensor,
        omega: Tensor,
        coupling_over_n: Tensor,
        generator: torch.Generator | None = None,
        w: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Advance ``(theta, x)`` by ``dt`` under the held gains ``u (*B, N)``.

        This is :meth:`Plant.step <kuramoto_env.plant.Plant.step>` of :meth:`plant` (the configured
        plant and integrator, :func:`~kuramoto_env.physics.plant_step`).
        If ``noise_std > 0`` and no ``w`` is given, a disturbance ``w ~ N(0, noise_std^2)`` is drawn
        from ``generator``.
        """
        w = self._disturbance(theta, generator, w)
        return self.plant(omega, coupling_over_n).step(theta, x, u, self.config.dt, w)

    def step_and_reward(
        self,
        theta: Tensor,
        x: Tensor,
        u: Tensor,
        omega: Tensor,
        coupling_over_n: Tensor,
        generator: torch.Generator | None = None,
        w: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """:meth:`step` and the per-agent rewards of the step: ``(theta_next, x_next, reward)``.

        The reward ``(*B, N)`` is the negative stage cost of eq. (opt_prob) at the state the step
        starts from, with the gain applied over the step (``-l(z_k, u_k)``, the left-endpoint
        rule; the convention of Gymnasium's Pendulum), shared out per :meth:`reward_from_cost`.
        It comes from :func:`~kuramoto_env.physics.plant_step_and_cost`, which reuses the edge
        terms of the integrator's first stage; ``(theta_next, x_next)`` equal :meth:`step`'s.
        """
        cfg = self.config
        w = self._disturbance(theta, generator, w)
        theta_n, x_n, cost = plant_step_and_cost(
            cfg.plant,
            theta,
            x,
            u,
            omega,
            self.edges,
            coupling_over_n,
            cfg.dt,
            cfg.integrator,
            w,
            cfg.cost_on,
            cfg.beta,
            inertia=self.inertia,
            damping=self.damping,
        )
        return theta_n, x_n, self.reward_from_cost(cost)

    def reward_from_cost(self, cost: Tensor) -> Tensor:
        """Per-agent rewards from per-node costs ``(*B, N)``: ``-cost`` (local) or ``-mean`` (global)."""
        if self.config.reward_mode == "global":
            return -(cost.sum(-1, keepdim=True) / self.n_agents).expand(cost.shape)
        return -cost

    def draw_disturbance(self, batch_shape: tuple[int, ...], generator: torch.Generator) -> Tensor:
        """The disturbance of one step, ``w ~ N(0, noise_std^2)``, float64 on the CPU, ``(*B, N)``."""
        shape = (*batch_shape, self.n_agents)
        return self.config.noise_std * torch.randn(shape, generator=generator, dtype=torch.float64)

    def _disturbance(self, theta, generator, w):
        if w is None and self.config.noise_std > 0:
            if generator is None:
                raise ValueError("noise_std > 0 needs a generator for the disturbance")
            w = self.draw_disturbance(theta.shape[:-1], generator)
            w = w.to(device=theta.device, dtype=theta.dtype)
        return w

    # ------------------------------------------------------------------ outputs of a state
    def observe(self, theta: Tensor, x: Tensor) -> Tensor:
        """Per-agent observations ``(*B, N, obs_dim)``, built only from what agent ``i`` may know.

        Layout of agent ``i``'s vector, ``W = 1 + max degree`` of the communication graph and
        ``n_0 = i, n_1, ...`` the entries of row ``i`` of :attr:`neighbour_index`:

        - ``[0, W)``: outputs ``y_{n_k} = x_{n_k}`` (own output first), 0 on padding;
        - ``[W, 2W)``: the mask, 1 on real entries, 0 on padding;
        - if ``relative_phases``: ``[2W, 3W)`` ``sin(theta_{n_k} - theta_i)`` and ``[3W, 4W)``
          ``cos(theta_{n_k} - theta_i)``, 0 on padding.
        """
        batch = x.shape[:-1]
        n, width = self.n_agents, self.width
        source = torch.cat([x, x.new_zeros((*batch, 1)), x.new_ones((*batch, 1))], dim=-1)
        obs = source.index_select(-1, self._obs_index).view(*batch, n, 2 * width)
        if self.config.relative_phases:
            mask = self._mask_f.expand(*batch, n, width)
            d = theta[..., self.neighbour_index] - theta.unsqueeze(-1)
            obs = torch.cat([obs, torch.sin(d) * mask, torch.cos(d) * mask], dim=-1)
        return obs

    def global_state(self, theta: Tensor, x: Tensor) -> Tensor:
        """The global state ``[theta (N), theta_dot (N)]``, shape ``(*B, 2N)``."""
        return torch.cat([theta, x], dim=-1)

    def cost_signal(self, theta: Tensor, x: Tensor) -> Tensor:
        """The signal ``z`` of the cost: the phases or the frequencies (``config.cost_on``)."""
        return theta if self.config.cost_on == "phase" else x

    def reward(self, theta: Tensor, x: Tensor, u: Tensor) -> Tensor:
        """Per-agent rewards ``(*B, N)`` of the gain ``u`` at the state ``(theta, x)``.

        ``"local"``: ``r_i = -(sum_j P_ij sin^2(z_j - z_i) + beta u_i^2)``; ``"global"``:
        ``r_i = -stage_cost(z, u) / N``. Either way ``sum_i r_i = -stage_cost(z, u)``
        (eq. (opt_prob)). The envs reward a step with this at the state the step starts from
        (see :meth:`step_and_reward`).
        """
        if self.config.cost_on == "deviation":
            cost = x * x
        else:
            cost = edge_sin2(self.cost_signal(theta, x), self.edges)
        if self.config.beta:
            cost = cost + self.config.beta * u * u
        return self.reward_from_cost(cost)

    def sanitize_reward(self, reward: Tensor) -> Tensor:
        """Replace non-finite rewards by the worst finite value an agent can get."""
        worst = -self._worst_cost.to(device=reward.device, dtype=reward.dtype)
        return torch.where(torch.isfinite(reward), reward, worst)

    def diverged(self, theta: Tensor, x: Tensor) -> Tensor:
        """``(*B,)`` bool: some ``|x_i| > divergence_threshold`` or a non-finite state."""
        # theta - theta is 0, or NaN where theta is not finite; the inf-norm keeps NaN, which
        # fails the <= test: five small ops on the hot path instead of eight
        x_max = torch.linalg.vector_norm(x + (theta - theta), float("inf"), dim=-1)
        return ~(x_max <= self.config.divergence_threshold)

    def divergence_reason(self, theta: Tensor, x: Tensor) -> str:
        """A human-readable reason for the divergence of one network (``theta``, ``x`` of ``(N,)``)."""
        if not (torch.isfinite(theta).all() and torch.isfinite(x).all()):
            return "non-finite state"
        return (
            f"|x| = {float(x.abs().max()):.3g} exceeds divergence_threshold "
            f"{self.config.divergence_threshold:g}"
        )

    @staticmethod
    def order_parameter(z: Tensor) -> Tensor:
        """``r(z)`` over the last dimension (:func:`~kuramoto_env.physics.order_parameter`)."""
        return order_parameter(z)

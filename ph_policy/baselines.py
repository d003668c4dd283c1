r"""Unstructured baseline policies (no stability guarantee), with the pH controller's interface.

Every policy here is an ``nn.Module`` with the closed-loop interface shared with
:class:`~ph_policy.PortHamiltonianController`:

* attributes ``n_agents``, ``input_dim`` (``m``; 1 for Kuramoto) and ``state_dim`` (0 for static
  policies);
* ``initial_state(batch_shape=(), device=None, dtype=None) -> (*B, N, state_dim)``;
* ``structure()`` -> ``None`` (nothing to cache per rollout);
* ``step(state, y, dt, method="euler", structure=None) -> (next_state, u)`` with ``y`` and ``u`` of
  shape ``(*B, N, m)``;
* ``dynamics(state, y, structure=None) -> (state_dot, u)`` for the continuous-time (static) MLPs,
  whose ``state_dot`` is the empty ``(*B, N, 0)``; the GRU is discrete-time only.

The sign convention is the pH controller's: the plant receives :func:`~ph_policy.plant_gain` of ``u``
(``-u``), so a trainer can swap policies without changing the loop.

Inputs of the distributed policies: agent ``i`` sees the outputs ``y_j`` of its communication
neighbourhood ``N_c(i)`` (itself first, then its neighbours in ascending order), padded to the
maximum degree with zeros, followed by the 0/1 mask of real entries (so a shared network can tell a
padded slot from a zero output): ``(1 + d_max) * (m + 1)`` features per agent.

Reference policies without parameters: :class:`ConstantGain` (every agent applies the same plant
gain, the uncontrolled network for gain 1), :class:`ZeroGain` (gain 0) and :class:`DecayingGain`
(an open-loop schedule: the same plant gain ``a exp(-t / tau)`` at every agent, whatever ``y``).

Every class records its constructor arguments as plain data (:meth:`constructor_args`: the graph as
``n`` and an edge list, the dtype and activation as names), which :func:`ph_policy.save_policy`
stores next to the ``state_dict``.

Seeding: parameters are drawn from each module's own ``torch.Generator`` (``seed``) with PyTorch's
default ``nn.Linear`` law ``U(-1/sqrt(fan_in), 1/sqrt(fan_in))``; the global RNG is not touched
(torchrl's constructors draw from it, so the draws are replaced in place).
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
import torch
from torch import Tensor, nn

from .controller import communication_edges, dtype_name, graph_record

__all__ = [
    "CentralisedMLP",
    "ConstantGain",
    "DecayingGain",
    "DistributedGRU",
    "DistributedMLP",
    "Droop",
    "ZeroGain",
    "neighbourhood_table",
    "seeded_reinit",
]


def neighbourhood_table(adjacency, width: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Padded neighbourhood table of a communication graph, self first.

    Args:
        adjacency: ``N x N`` array-like or undirected networkx graph (see
            :func:`~ph_policy.communication_pattern`).
        width: the table's width ``1 + d`` (default ``1 + d_max`` of this graph); a larger width
            pads more (what a policy trained on a graph of higher degree needs on this one).

    Returns:
        ``index`` of shape ``(N, width)`` (int64): row ``i`` is ``i`` then its neighbours in
        ascending order, padded with ``i``; ``mask`` of the same shape, ``True`` on real entries.

    Raises:
        ValueError: a ``width`` that is not an integer, or smaller than ``1 + d_max`` (a node
            would lose neighbours).
    """
    # from the sparse links: O(N + |E|), no N x N pattern (a graph of 10^5 nodes is fine)
    n, row, col = communication_edges(adjacency)
    off = row != col
    row, col = row[off], col[off]  # row-major: each row's neighbours in ascending order
    degree = np.bincount(row, minlength=n)
    need = 1 + int(degree.max(initial=0))
    if width is None:
        width = need
    elif isinstance(width, bool) or not isinstance(width, (int, np.integer)):
        raise ValueError(f"width must be an integer, got {width!r}")
    elif width < need:
        raise ValueError(
            f"the graph has a node with {need - 1} neighbours; a neighbourhood of width {width} "
            f"holds at most {width - 1}"
        )
    width = int(width)
    slot = 1 + np.arange(row.size) - (np.cumsum(degree) - degree)[row]
    index = np.repeat(np.arange(n)[:, None], width, axis=1)
    mask = np.zeros((n, width), dtype=bool)
    mask[:, 0] = True
    index[row, slot] = col
    mask[row, slot] = True
    return index, mask


def seeded_reinit(module: nn.Module, generator: torch.Generator) -> None:
    """Redraw every ``*weight`` / ``*bias`` of ``module`` from ``generator`` (``nn.Linear`` law).

    Weights have shape ``(..., out, in)`` (a leading agent dimension is allowed); a bias uses the
    ``fan_in`` of the weight with the same prefix.
    """
    named = dict(module.named_parameters())
    with torch.no_grad():
        for name, p in named.items():
            if name.endswith("weight"):
                fan_in = p.shape[-1]
            elif name.endswith("bias"):
                fan_in = named[name[: -len("bias")] + "weight"].shape[-1]
            else:  # pragma: no cover - no other parameters in these modules
                continue
            bound = 1.0 / math.sqrt(fan_in)
            draw = torch.rand(p.shape, generator=generator, dtype=torch.float64)
            p.copy_((2.0 * draw - 1.0) * bound)


class _Policy(nn.Module):
    """Shape checks and the interface pieces that all baselines share."""

    n_agents: int
    input_dim: int
    state_dim: int

    def structure(self) -> None:
        """Nothing to cache per rollout: returns ``None``."""
        return None

    _init_kwargs: dict

    def constructor_args(self) -> dict:
        """The constructor arguments as plain data (graph as ``n`` + edges, dtype as a name).

        ``type(self)(**rebuilt)`` with the graph, dtype and activation turned back into objects
        rebuilds the same architecture (see :func:`ph_policy.load_policy`).

        Raises:
            ValueError: an activation that is not a class of ``torch.nn``.
        """
        out = dict(self._init_kwargs)
        if "activation" in out:
            out["activation"] = _activation_name(out["activation"])
        return out

    def initial_state(self, batch_shape=(), device=None, dtype=None) -> Tensor:
        """Zero state of shape ``(*batch_shape, N, state_dim)``.

        ``device`` / ``dtype`` default to the parameters' (the default dtype for a policy without
        parameters).
        """
        p = next(self.parameters(), None)
        if p is not None:
            device = p.device if device is None else device
            dtype = p.dtype if dtype is None else dtype
        return torch.zeros(
            (*tuple(batch_shape), self.n_agents, self.state_dim), device=device, dtype=dtype
        )

    def _check(self, state: Tensor, y: Tensor) -> None:
        for name, t in (("state", state), ("y", y)):
            if not isinstance(t, Tensor):
                raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
        want_y = (self.n_agents, self.input_dim)
        if y.dim() < 2 or tuple(y.shape[-2:]) != want_y:
            raise ValueError(
                f"y must have shape (*B, {want_y[0]}, {want_y[1]}), got {tuple(y.shape)}"
            )
        want_s = (*y.shape[:-2], self.n_agents, self.state_dim)
        if tuple(state.shape) != want_s:
            raise ValueError(f"state must have shape {want_s} to match y, got {tuple(state.shape)}")

    @staticmethod
    def _check_dt(dt) -> None:
        if (
            not isinstance(dt, (int, float, Tensor))
            or not float(dt) > 0
            or not math.isfinite(float(dt))
        ):
            raise ValueError(f"dt must be a finite number > 0, got {dt!r}")


class _StaticPolicy(_Policy):
    """A static map ``u = pi(y)``: ``state_dim = 0``, continuous or discrete time alike."""

    state_dim = 0

    def policy(self, y: Tensor) -> Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def dynamics(self, state: Tensor, y: Tensor, structure=None) -> tuple[Tensor, Tensor]:
        """``(state_dot, u)`` with the empty ``state_dot`` of shape ``(*B, N, 0)``."""
        self._check(state, y)
        return torch.zeros_like(state), self.policy(y)

    def step(
        self, state: Tensor, y: Tensor, dt: float, method: str = "euler", structure=None
    ) -> tuple[Tensor, Tensor]:
        """``(state, u = pi(y_k))``; ``method`` is accepted for interface parity (any name)."""
        self._check_dt(dt)
        self._check(state, y)
        return state, self.policy(y)

    def forward(self, y: Tensor) -> Tensor:
        """``u = pi(y)``, shape ``(*B, N, m)``."""
        return self.policy(y)


class CentralisedMLP(_StaticPolicy):
    """Centralised static MLP: every agent's ``u_i`` is a function of all outputs ``y`` (dense).

    ``u = MLP(flatten(y))`` reshaped to ``(*B, N, m)``: ``N m`` inputs, ``N m`` outputs, so the first
    and last layers are dense in ``N`` (the baseline that ignores the communication graph).

    Args:
        n_agents: ``N``.
        input_dim: ``m``.
        hidden: width of the hidden layers.
        depth: number of hidden layers.
        activation: activation class (``nn.Tanh`` by default).
        seed, device, dtype: parameter initialisation and placement.
    """

    def __init__(
        self,
        n_agents: int,
        input_dim: int = 1,
        hidden: int = 64,
        depth: int = 2,
        activation: type[nn.Module] = nn.Tanh,
        seed: int = 0,
        device=None,
        dtype=torch.float32,
    ):
        super().__init__()
        if not isinstance(n_agents, int) or n_agents < 1:
            raise ValueError(f"n_agents must be a positive integer, got {n_agents!r}")
        _check_int("input_dim", input_dim)
        _check_int("hidden", hidden)
        self.n_agents, self.input_dim = n_agents, input_dim
        self._init_kwargs = {
            "n_agents": n_agents,
            "input_dim": input_dim,
            "hidden": hidden,
            "depth": depth,
            "activation": activation,
            "seed": int(seed),
            "dtype": dtype_name(dtype),
        }
        from torchrl.modules import MLP  # imported here: ``import ph_policy`` stays light

        self.net = MLP(
            in_features=n_agents * input_dim,
            out_features=n_agents * input_dim,
            depth=depth,
            num_cells=hidden,
            activation_class=activation,
            device=device,
        ).to(dtype=dtype)
        seeded_reinit(self.net, torch.Generator().manual_seed(int(seed)))

    def policy(self, y: Tensor) -> Tensor:
        """``u = MLP(flatten(y))``, shape ``(*B, N, m)``."""
        flat = y.reshape(*y.shape[:-2], self.n_agents * self.input_dim)
        return self.net(flat).reshape(y.shape)


class _Neighbourhood(nn.Module):
    """Gather each agent's padded neighbourhood of outputs plus the mask: ``(*B, N, D (m + 1))``."""

    index: Tensor  # buffers (register_buffer): the padded neighbour table and its mask, (N, D)
    mask: Tensor

    def __init__(self, adjacency, device=None, width=None):
        super().__init__()
        index, mask = neighbourhood_table(adjacency, width)
        rows = np.repeat(np.arange(index.shape[0]), index.shape[1])
        self.graph = graph_record(index.shape[0], rows[mask.reshape(-1)], index[mask])
        self.register_buffer("index", torch.as_tensor(index, device=device), persistent=False)
        self.register_buffer("mask", torch.as_tensor(mask, device=device), persistent=False)
        self.width = index.shape[1]

    def forward(self, y: Tensor) -> Tensor:
        n, d = self.index.shape
        mask = self.mask.to(y.dtype)
        gathered = y[..., self.index, :] * mask[..., None]  # (*B, N, D, m)
        gathered = gathered.reshape(*y.shape[:-2], n, d * y.shape[-1])
        return torch.cat([gathered, mask.expand(*y.shape[:-2], n, d)], dim=-1)


class DistributedMLP(_StaticPolicy):
    """Distributed static MLP on ``torchrl.modules.MultiAgentMLP``: ``u_i = MLP_i(y_{N_c(i)})``.

    Each agent sees only its padded neighbourhood (self first, then neighbours, then the mask; see the
    module docstring), so ``u_i`` depends on ``y_j`` for ``j in N_c(i)`` only.

    Args:
        adjacency: communication graph (``N x N`` array or networkx graph; self-loops are implied).
        share_params: one MLP for all agents (``True``) or one per agent (``False``).
        input_dim: ``m``.
        hidden: width of the hidden layers.
        depth: number of hidden layers.
        activation: activation class (``nn.Tanh`` by default).
        seed, device, dtype: parameter initialisation and placement.
        width: neighbourhood width ``1 + d`` (default ``1 + d_max`` of ``adjacency``; see
            :func:`neighbourhood_table`); :meth:`on_graph` keeps the trained one.
    """

    def __init__(
        self,
        adjacency,
        share_params: bool = True,
        input_dim: int = 1,
        hidden: int = 32,
        depth: int = 2,
        activation: type[nn.Module] = nn.Tanh,
        seed: int = 0,
        device=None,
        dtype=torch.float32,
        width: int | None = None,
    ):
        super().__init__()
        _check_int("input_dim", input_dim)
        _check_int("hidden", hidden)
        self.neigh = _Neighbourhood(adjacency, device=device, width=width)
        self.n_agents, self.input_dim = self.neigh.index.shape[0], input_dim
        self.share_params = bool(share_params)
        self._init_kwargs = {
            "adjacency": self.neigh.graph,
            "share_params": self.share_params,
            "input_dim": input_dim,
            "hidden": hidden,
            "depth": depth,
            "activation": activation,
            "seed": int(seed),
            "dtype": dtype_name(dtype),
            "width": self.neigh.width,
        }
        from torchrl.modules import MultiAgentMLP

        self.net = MultiAgentMLP(
            n_agent_inputs=self.neigh.width * (input_dim + 1),
            n_agent_outputs=input_dim,
            n_agents=self.n_agents,
            centralized=False,
            share_params=self.share_params,
            depth=depth,
            num_cells=hidden,
            activation_class=activation,
            device=device,
        ).to(dtype=dtype)
        seeded_reinit(self.net, torch.Generator().manual_seed(int(seed)))

    def policy(self, y: Tensor) -> Tensor:
        """``u_i = MLP_i(padded neighbourhood of y)``, shape ``(*B, N, m)``."""
        return self.net(self.neigh(y))

    def on_graph(self, adjacency) -> DistributedMLP:
        """The same shared network on another communication graph (a copy of the weights).

        Raises:
            ValueError: per-agent parameters (``share_params=False``: nothing to carry to other
                agents), or a graph with a node of more neighbours than this policy's width holds.
        """
        if not self.share_params:
            raise ValueError(
                "a DistributedMLP with per-agent parameters cannot move to another graph"
            )
        return _on_graph(self, adjacency)


class DistributedGRU(_Policy):
    """Per-agent recurrent baseline: a GRU cell on each agent's padded neighbourhood of outputs.

    **Discrete time only**: ``h_{k+1} = GRUCell(x_k, h_k)`` with ``x_k`` the padded neighbourhood of
    ``y_k`` (see the module docstring), ``u_k = W h_{k+1} + c`` (the cell has direct feedthrough from
    ``y_k`` to ``u_k``, as a recurrent policy usually has). The state is the hidden vector,
    ``state_dim = hidden``, ``h_0 = 0``. The weights are shared by all agents (one ``nn.GRUCell``
    applied to every agent), so the policy is distributed: ``u_i`` depends on ``y_j`` for
    ``j in N_c(i)`` only (and, through ``h``, on the past of that neighbourhood only). ``dt`` is
    accepted for interface parity and ignored; :meth:`dynamics` raises.

    Args:
        adjacency: communication graph (``N x N`` array or networkx graph).
        hidden: hidden size (= ``state_dim``).
        input_dim: ``m``.
        seed, device, dtype: parameter initialisation and placement.
        width: neighbourhood width, as for :class:`DistributedMLP`.
    """

    def __init__(
        self,
        adjacency,
        hidden: int = 16,
        input_dim: int = 1,
        seed: int = 0,
        device=None,
        dtype=torch.float32,
        width: int | None = None,
    ):
        super().__init__()
        _check_int("input_dim", input_dim)
        _check_int("hidden", hidden)
        self.neigh = _Neighbourhood(adjacency, device=device, width=width)
        self.n_agents, self.input_dim, self.state_dim = self.neigh.index.shape[0], input_dim, hidden
        self._init_kwargs = {
            "adjacency": self.neigh.graph,
            "hidden": hidden,
            "input_dim": input_dim,
            "seed": int(seed),
            "dtype": dtype_name(dtype),
            "width": self.neigh.width,
        }
        self.cell = nn.GRUCell(
            self.neigh.width * (input_dim + 1), hidden, device=device, dtype=dtype
        )
        self.head = nn.Linear(hidden, input_dim, device=device, dtype=dtype)
        gen = torch.Generator().manual_seed(int(seed))
        with torch.no_grad():  # nn.GRUCell's law: U(-1/sqrt(hidden), 1/sqrt(hidden)) for all
            for p in self.cell.parameters():
                draw = torch.rand(p.shape, generator=gen, dtype=torch.float64)
                p.copy_((2.0 * draw - 1.0) / math.sqrt(hidden))
        seeded_reinit(self.head, gen)

    def dynamics(self, state: Tensor, y: Tensor, structure=None):
        """Not available: the GRU is a discrete-time policy; use :meth:`step`."""
        raise NotImplementedError(
            "DistributedGRU is discrete-time only and has no continuous-time dynamics; use step()"
        )

    def step(
        self, state: Tensor, y: Tensor, dt: float, method: str = "euler", structure=None
    ) -> tuple[Tensor, Tensor]:
        """``(h_{k+1}, u_k)``: one GRU update on the padded neighbourhood of ``y_k``."""
        self._check_dt(dt)
        self._check(state, y)
        x = self.neigh(y)
        batch = x.shape[:-1]
        h = self.cell(x.reshape(-1, x.shape[-1]), state.reshape(-1, self.state_dim)).reshape(
            *batch, self.state_dim
        )
        return h, self.head(h)

    def on_graph(self, adjacency) -> DistributedGRU:
        """The same shared cell on another communication graph (a copy of the weights).

        Raises:
            ValueError: a graph with a node of more neighbours than this policy's width holds.
        """
        return _on_graph(self, adjacency)


_P = TypeVar("_P", bound=_Policy)


def _on_graph(policy: _P, adjacency) -> _P:
    """``policy``'s architecture on ``adjacency`` at the same width, with a copy of its weights."""
    kwargs = {k: v for k, v in policy._init_kwargs.items() if k not in ("adjacency", "dtype")}
    p = next(policy.parameters())
    new = type(policy)(adjacency, device=p.device, dtype=p.dtype, **kwargs)
    new.load_state_dict(policy.state_dict())
    return new


class ConstantGain(_StaticPolicy):
    """Reference policy without parameters: every agent applies the plant gain ``gain``.

    ``gain = 1`` is the uncontrolled network (the plant's own coupling). With the sign convention of
    the closed loop (the plant receives ``plant_gain(u) = -u``) the output is ``u = -gain`` for every
    agent and step, whatever ``y``; ``state_dim = 0``, ``input_dim = 1``, continuous or discrete
    time (``dynamics`` and ``step``). Outputs take ``y``'s dtype and device.

    Args:
        n_agents: ``N``.
        gain: the plant gain of every agent (a finite number).
    """

    input_dim = 1

    def __init__(self, n_agents: int, gain: float = 1.0):
        super().__init__()
        _check_int("n_agents", n_agents)
        _check_gain(gain)
        self.n_agents, self.gain = n_agents, float(gain)
        self._init_kwargs = {"n_agents": n_agents, "gain": self.gain}

    def policy(self, y: Tensor) -> Tensor:
        """``u = -gain`` with ``y``'s shape ``(*B, N, 1)``."""
        return torch.full_like(y, -self.gain)

    def extra_repr(self) -> str:
        """``n_agents`` and ``gain`` in the module's repr."""
        return f"n_agents={self.n_agents}, gain={self.gain:g}"


class ZeroGain(ConstantGain):
    """Reference policy: plant gain 0 for every agent (the network without coupling).

    Args:
        n_agents: ``N``.
    """

    def __init__(self, n_agents: int):
        super().__init__(n_agents, 0.0)
        self._init_kwargs = {"n_agents": n_agents}

    def extra_repr(self) -> str:
        """``n_agents`` in the module's repr."""
        return f"n_agents={self.n_agents}"


class DecayingGain(_Policy):
    """Open-loop reference: every agent applies the plant gain ``a exp(-t / tau)``, whatever ``y``.

    A schedule, not feedback: the output depends on the time since the start only, so a
    feedback policy that does no better than the best schedule has not shown that feedback pays.
    ``tau = inf`` is :class:`ConstantGain` ``a``. The state is the elapsed time ``t`` (seconds,
    ``state_dim = 1``, the same at every agent, ``t(0) = 0``): :meth:`step` returns
    ``(t + dt, u_k)`` with ``u_k = -a exp(-t_k / tau)`` held over the period (the closed loop's
    sign convention, as for :class:`ConstantGain`), exact at every ``dt``; :meth:`dynamics`
    returns ``(1, u(t))``. Outputs take ``y``'s dtype and device.

    Args:
        n_agents: ``N``.
        gain: ``a``, the plant gain at ``t = 0`` (a finite number).
        tau: the decay time in seconds (``> 0``; ``math.inf`` for a constant gain).
    """

    input_dim = 1
    state_dim = 1

    def __init__(self, n_agents: int, gain: float = 1.0, tau: float = 1.0):
        super().__init__()
        _check_int("n_agents", n_agents)
        _check_gain(gain)
        if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not float(tau) > 0:
            raise ValueError(f"tau must be a number > 0 (math.inf allowed), got {tau!r}")
        self.n_agents, self.gain, self.tau = n_agents, float(gain), float(tau)
        self._init_kwargs = {"n_agents": n_agents, "gain": self.gain, "tau": self.tau}

    def schedule(self, t: Tensor) -> Tensor:
        """``u(t) = -a exp(-t / tau)`` elementwise (``-a`` for ``tau = inf``)."""
        return -self.gain * torch.exp(-t / self.tau)

    def dynamics(self, state: Tensor, y: Tensor, structure=None) -> tuple[Tensor, Tensor]:
        """``(t_dot = 1, u(t))``."""
        self._check(state, y)
        return torch.ones_like(state), self.schedule(state).to(y.dtype)

    def step(
        self, state: Tensor, y: Tensor, dt: float, method: str = "euler", structure=None
    ) -> tuple[Tensor, Tensor]:
        """``(t_k + dt, u(t_k))``; ``method`` is accepted for interface parity (any name)."""
        self._check_dt(dt)
        self._check(state, y)
        return state + float(dt), self.schedule(state).to(y.dtype)

    def extra_repr(self) -> str:
        """``n_agents``, ``gain`` and ``tau`` in the module's repr."""
        return f"n_agents={self.n_agents}, gain={self.gain:g}, tau={self.tau:g}"


class Droop(_StaticPolicy):
    """Droop, the primary frequency control of power grids: ``u_i = -k_i y_i`` (``k_i >= 0``).

    ``y_i`` is machine ``i``'s frequency deviation (rad/s) and ``k_i`` in p.u. power per rad/s.
    In the loop's sign convention (the plant receives ``plant_gain(u_c) = -u_c``) its output is
    ``u_c = k y``. Static (``state_dim = 0``); as a controller it is ``min_i k_i``-output strictly
    passive, so on the swing plant it raises the damping ``D_i`` to ``D_i + k_i``. Outputs take
    ``y``'s dtype and device.

    Args:
        gains: the ``k_i``, a finite, non-negative sequence of length ``N``.
    """

    input_dim = 1
    gains: Tensor  # a buffer (register_buffer): the k_i, (N,) float64

    def __init__(self, gains):
        super().__init__()
        k = torch.as_tensor(gains, dtype=torch.float64)
        if k.dim() != 1 or k.numel() < 1 or not bool(torch.isfinite(k).all()):
            raise ValueError("droop gains must be a finite (N,) vector")
        if bool((k < 0).any()):
            raise ValueError("droop gains must be >= 0 (a negative gain is not passive)")
        self.register_buffer("gains", k)
        self.n_agents = k.shape[0]
        self._init_kwargs = {"gains": [float(v) for v in k]}

    @classmethod
    def from_kappa(cls, grid, kappa: float) -> Droop:
        """The droop ``kappa = 1 / R`` on every machine's rating: ``k_i = kappa S_i / (2 pi f_0 S_base)``.

        ``R`` is the droop in p.u. of the machine's rating ``S_i`` (a 5 % droop is ``kappa = 20``);
        ``grid`` a :class:`kuramoto_env.GridModel` (``rating_mva``, ``f_hz``, ``base_mva``).
        """
        if isinstance(kappa, bool) or not (math.isfinite(kappa) and kappa >= 0):
            raise ValueError(f"kappa must be a finite number >= 0, got {kappa!r}")
        rating = torch.tensor(grid.rating_mva, dtype=torch.float64)
        return cls(kappa * rating / (2 * math.pi * grid.f_hz * grid.base_mva))

    def policy(self, y: Tensor) -> Tensor:
        """``u_c = k y``, shape ``(*B, N, 1)``."""
        return self.gains.to(y)[:, None] * y

    def extra_repr(self) -> str:
        """``n_agents`` and the gain range in the module's repr."""
        lo, hi = float(self.gains.min()), float(self.gains.max())
        return f"n_agents={self.n_agents}, k in [{lo:.3g}, {hi:.3g}]"


def _activation_name(activation) -> str:
    """The name of an activation class of ``torch.nn`` (what a policy file stores)."""
    name = getattr(activation, "__name__", None)
    if not isinstance(activation, type) or getattr(nn, str(name), None) is not activation:
        raise ValueError(
            f"cannot record activation {activation!r}: only classes of torch.nn can be saved"
        )
    assert isinstance(name, str)  # the __name__ of a class of torch.nn
    return name


def _check_gain(gain) -> None:
    if (
        isinstance(gain, bool)
        or not isinstance(gain, (int, float))
        or not math.isfinite(float(gain))
    ):
        raise ValueError(f"gain must be a finite number, got {gain!r}")


def _check_int(name: str, val) -> None:
    if not isinstance(val, int) or isinstance(val, bool) or val < 1:
        raise ValueError(f"{name} must be a positive integer, got {val!r}")

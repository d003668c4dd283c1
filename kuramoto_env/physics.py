r"""Kuramoto network physics as pure, batched, differentiable tensor functions.

This module is the single source of truth for the dynamics: the PettingZoo, Gymnasium and TorchRL
environments and the trainers all call these functions. Every function takes tensors of shape
``(*B, N)`` (any batch shape ``B``, ``N`` oscillators in the last dimension) and an :class:`EdgeList`
of the coupling graph; neighbour sums are a gather over ``src`` and an ``index_add`` into ``dst``, so
one evaluation costs ``O(|E|)`` and no dense ``N x N`` matrix is built. Functions run on any device and
in float32 or float64, and are differentiable end to end.

Units and sign convention
-------------------------
Time is dimensionless (the paper's ``t``), phases ``theta`` are in radians, frequencies ``x`` in radians
per time unit. The control ``u_i`` is a per-node gain on the coupling: **a positive ``u_i`` is
attractive (synchronising)**, as in the paper's eq. (kuramoto). The authors' public code flips the sign
of the neighbour sum and of the controller output (the two flips cancel); we follow the paper.
``coupling`` is the scalar ``K / N``. ``w`` is an optional additive disturbance (zero by default).

Equations (numbering of the paper)
----------------------------------
First-order plant, eq. (kuramoto), with a disturbance::

    theta_i' = omega_i + (K u_i / N) sum_j P_ij sin(theta_j - theta_i) + w_i

Second-order "passive" plant, eq. (passive_kuramoto), state ``(theta, x)`` with ``x = theta'``::

    theta_i' = x_i
    x_i'     = (K u_i / N) sum_j P_ij cos(theta_j - theta_i) (x_j - x_i) + w_i,     y_i = x_i

Swing-equation plant (power grid, ``plant="swing"``; the classical machine model of power-system
stability, e.g. Kundur, "Power System Stability and Control", 1994; the second-order Kuramoto model
with inertia and damping of Filatrella, Nielsen and Pedersen, Eur. Phys. J. B 61, 2008), state
``(theta, x)`` with ``x = theta'``::

    M_i theta_i'' + D_i theta_i' = P_i - sum_j K_ij sin(theta_i - theta_j) + u_i + w_i,   y_i = theta_i'

The lossy variant (``losses=``, :class:`TransferConductances`) keeps the transfer conductances
``G'_ij`` of the reduced network (``docs/grids.md``) that the lossless model freezes into ``P``::

    M_i theta_i'' + D_i theta_i' = P_i - sum_j K_ij sin(theta_i - theta_j) + u_i + w_i
                                   - sum_j G'_ij [cos(theta_i - theta_j) - cos(theta*_i - theta*_j)]

with the same operating point ``theta*`` (the extra term vanishes there). It is not passive in
general, so the passivity bound does not cover it: it checks how a controller trained on the
lossless model fares on the more accurate one.

Here the control enters **additively** (a power injection), unlike the gains of the two Kuramoto
plants. Units (``docs/grids.md``): time in seconds; ``theta_i`` in radians, the rotor (internal EMF)
angle in the frame rotating at the nominal frequency ``2 pi f_0``; ``x_i = theta_i'`` in rad/s, the
deviation from the nominal angular frequency; ``P_i``, ``K_ij``, ``u_i``, ``w_i`` in per unit of the
system base power (a positive ``u_i`` injects power and accelerates machine ``i``); ``M_i`` in
p.u. s^2/rad, ``D_i`` in p.u. s/rad. ``K_ij`` is the weight of the coupling graph's edge ``{i, j}``;
``omega`` carries ``P`` and ``coupling`` is a scale factor on ``K`` (1 for a grid).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import networkx as nx
import numpy as np
import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from .choices import COST_SIGNALS, INTEGRATORS, PLANTS
from .graphs import EdgeList, LaplacianPinv
from .second_order_euler import reverse_edges, second_order_euler

__all__ = [
    "PLANTS",
    "INTEGRATORS",
    "COST_SIGNALS",
    "neighbour_sum",
    "first_order_rhs",
    "second_order_rhs",
    "swing_rhs",
    "TransferConductances",
    "electrical_power",
    "swing_storage",
    "euler_step",
    "rk4_step",
    "plant_step",
    "plant_step_and_cost",
    "order_parameter",
    "edge_sin2",
    "sin2_of_differences",
    "disagreement",
    "stage_cost",
    "critical_coupling",
]


State = tuple[Tensor, ...]


def _gather(z: Tensor, index: Tensor) -> Tensor:
    """``z[..., index]`` via ``index_select`` (several times faster on CPU than advanced indexing).

    More than one batch dimension is flattened first: on the CPU ``index_select`` along the last
    dimension of a 3-D tensor is several times slower per element than on the 2-D view of the same
    numbers (5x for a ``(30, 1, 100000)`` trajectory); the values are the same.
    """
    if z.dim() <= 2:
        return z.index_select(-1, index)
    return z.reshape(-1, z.shape[-1]).index_select(-1, index).view(*z.shape[:-1], index.numel())


def _weighted(edge_values: Tensor, edges: EdgeList) -> Tensor:
    """``P_ij * edge_values``; skipped for unit weights (multiplying by 1 is exact)."""
    return edge_values if edges.unit_weights else edges.weight * edge_values


def edge_diff(z: Tensor, edges: EdgeList) -> Tensor:
    """Per-edge differences ``z_j - z_i`` of every directed edge ``j -> i``, shape ``(*B, E)``."""
    return _gather(z, edges.src) - _gather(z, edges.dst)


def neighbour_sum(edge_values: Tensor, edges: EdgeList) -> Tensor:
    """Sum per-edge values ``(*B, E)`` into their receiving node: ``(*B, N)``, ``out_i = sum_{j->i}``."""
    shape = edge_values.shape[:-1] + (edges.n_nodes,)
    if edge_values.dim() > 2:  # flattened like _gather: the same sums, in the same order
        flat = edge_values.reshape(-1, edge_values.shape[-1])
        return (
            flat.new_zeros(flat.shape[0], edges.n_nodes).index_add(-1, edges.dst, flat).view(shape)
        )
    out = edge_values.new_zeros(shape)
    return out.index_add(-1, edges.dst, edge_values)


def first_order_rhs(
    theta: Tensor,
    u: Tensor,
    omega: Tensor,
    edges: EdgeList,
    coupling: float | Tensor,
    w: Tensor | None = None,
) -> Tensor:
    """Phase velocity of the first-order plant, paper eq. (kuramoto).

    Args:
        theta: phases ``(*B, N)``.
        u: per-node gains ``(*B, N)`` (positive = attractive).
        omega: natural frequencies, broadcastable to ``(*B, N)``.
        edges: coupling graph.
        coupling: ``K / N``.
        w: optional disturbance, broadcastable to ``(*B, N)``.

    Returns:
        ``theta'`` of shape ``(*B, N)``.
    """
    return _first_order_parts(theta, u, omega, edges, coupling, w)[0]


def _first_order_parts(theta, u, omega, edges, coupling, w):
    # returns (theta', sin(d_theta), w_ij sin(d_theta)) so a cost can reuse the edge terms
    sin_d = torch.sin(edge_diff(theta, edges))
    ws = _weighted(sin_d, edges)
    out = omega + coupling * u * neighbour_sum(ws, edges)
    return (out if w is None else out + w), sin_d, ws


def second_order_rhs(
    theta: Tensor,
    x: Tensor,
    u: Tensor,
    edges: EdgeList,
    coupling: float | Tensor,
    w: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Right-hand side of the second-order plant, paper eq. (passive_kuramoto).

    Returns:
        ``(theta', x')``, each ``(*B, N)``: ``theta' = x`` and
        ``x_i' = (K u_i / N) sum_j P_ij cos(theta_j - theta_i) (x_j - x_i) + w_i``.
    """
    x_dot = _second_order_parts(theta, x, u, edges, coupling, w)[0]
    return x, x_dot


def _second_order_parts(theta, x, u, edges, coupling, w):
    # returns (x', d_theta, d_x) so a cost can reuse the edge differences
    d_theta = edge_diff(theta, edges)
    d_x = edge_diff(x, edges)
    pull = neighbour_sum(_weighted(torch.cos(d_theta) * d_x, edges), edges)
    x_dot = coupling * u * pull
    if w is not None:
        x_dot = x_dot + w
    return x_dot, d_theta, d_x


@dataclass(frozen=True, eq=False)
class TransferConductances:
    """The lossy swing plant's conductance term on the coupling graph's directed edges.

    Attributes:
        weight: ``(E,)`` ``G'_ij`` (p.u.) of every directed edge ``j -> i`` of the plant's edges.
        cos_star: ``(E,)`` ``cos(theta*_i - theta*_j)`` at the operating point.

    Built by :func:`kuramoto_env.power_grid.transfer_conductances`.
    """

    weight: Tensor
    cos_star: Tensor

    def power(self, theta: Tensor, edges: EdgeList) -> Tensor:
        """``sum_j G'_ij [cos(theta_i - theta_j) - cos(theta*_i - theta*_j)]``, ``(*B, N)`` (p.u.)."""
        return self.of_differences(edge_diff(theta, edges), edges)

    def of_differences(self, d_theta: Tensor, edges: EdgeList) -> Tensor:
        """:meth:`power` from the edge differences ``theta_j - theta_i`` ``(*B, E)``."""
        return neighbour_sum(self.weight * (torch.cos(d_theta) - self.cos_star), edges)


def electrical_power(theta: Tensor, edges: EdgeList, coupling: float | Tensor = 1.0) -> Tensor:
    """Electrical power out of each node, ``P_e,i = sum_j K_ij sin(theta_i - theta_j)``, ``(*B, N)``.

    ``K_ij`` is the edge weight of ``edges`` times ``coupling``. At an operating point ``theta*`` of
    the swing plant (``x = 0``, ``u = w = 0``) the injections balance it: ``P = P_e(theta*)``.
    """
    return -coupling * neighbour_sum(_weighted(torch.sin(edge_diff(theta, edges)), edges), edges)


def swing_rhs(
    theta: Tensor,
    x: Tensor,
    u: Tensor,
    power: Tensor,
    edges: EdgeList,
    inertia: Tensor,
    damping: Tensor,
    coupling: float | Tensor = 1.0,
    w: Tensor | None = None,
    losses: TransferConductances | None = None,
) -> tuple[Tensor, Tensor]:
    """Right-hand side of the swing equation (module docstring; ``docs/grids.md``).

    ``M_i x_i' = P_i - sum_j K_ij sin(theta_i - theta_j) - D_i x_i + u_i + w_i`` and
    ``theta_i' = x_i``; one gather and one ``index_add`` over the edges, ``O(|E|)``.

    Args:
        theta: rotor angles ``(*B, N)`` (rad).
        x: frequency deviations ``theta' (*B, N)`` (rad/s).
        u: injected control power ``(*B, N)`` (p.u.; positive accelerates).
        power: net injections ``P``, broadcastable to ``(*B, N)`` (p.u.).
        edges: coupling graph, weights ``K_ij`` (p.u.).
        inertia: ``M > 0``, broadcastable to ``(*B, N)`` (p.u. s^2/rad).
        damping: ``D >= 0``, broadcastable to ``(*B, N)`` (p.u. s/rad).
        coupling: scale factor on ``K``.
        w: optional disturbance power, broadcastable to ``(*B, N)`` (p.u.).
        losses: the transfer conductances of the lossy variant (module docstring); ``None``:
            the lossless model.

    Returns:
        ``(theta', x')``, each ``(*B, N)``.
    """
    return x, _swing_parts(theta, x, u, power, edges, inertia, damping, coupling, w, losses)[0]


def _swing_parts(theta, x, u, power, edges, inertia, damping, coupling, w, losses=None):
    # returns (x', d_theta, K_ij sin(d_theta)) so a cost can reuse the edge terms
    d_theta = edge_diff(theta, edges)
    ws = _weighted(torch.sin(d_theta), edges)
    accel = power + coupling * neighbour_sum(ws, edges) - damping * x + u
    if w is not None:
        accel = accel + w
    if losses is not None:
        accel = accel - losses.of_differences(d_theta, edges)
    return accel / inertia, d_theta, ws


def swing_storage(
    theta: Tensor,
    x: Tensor,
    theta_star: Tensor,
    edges: EdgeList,
    inertia: Tensor,
    coupling: float | Tensor = 1.0,
) -> Tensor:
    """Storage function of the swing plant relative to an operating point ``theta*``, ``(*B,)``.

    Kinetic plus potential energy (``docs/grids.md``)::

        S = 1/2 sum_i M_i x_i^2
            + sum_{i<j} K_ij [cos(t*_ij) - cos(t_ij) - sin(t*_ij) (t_ij - t*_ij)],  t_ij = theta_i - theta_j

    With ``P = electrical_power(theta*)`` (``theta*`` an operating point), along every trajectory
    ``dS/dt = -sum_i D_i x_i^2 + (u + w)^T x``: output strictly passive from ``u`` to ``y = x`` for
    ``D > 0``. ``S`` is invariant under a common shift of all angles and ``S >= 0`` near ``theta*``
    (where ``K_ij cos(t*_ij) >= 0``, its Hessian is a weighted Laplacian). ``O(|E|)``.
    """
    d = edge_diff(theta, edges)
    d_star = edge_diff(theta_star, edges)
    pot = torch.cos(d_star) - torch.cos(d) - torch.sin(d_star) * (d - d_star)
    # every undirected edge appears twice in the edge list
    potential = 0.5 * coupling * _weighted(pot, edges).sum(-1, keepdim=True)
    kinetic = 0.5 * (inertia * x * x).sum(-1, keepdim=True)
    return (kinetic + potential).squeeze(-1)


def euler_step(
    f: Callable[[State], State], state: State, dt: float, k1: State | None = None
) -> State:
    """One forward-Euler step ``s + dt f(s)`` of a tuple-valued state (``k1 = f(s)`` optional)."""
    if k1 is None:
        k1 = f(state)
    return tuple(s + dt * d for s, d in zip(state, k1, strict=True))


def rk4_step(
    f: Callable[[State], State], state: State, dt: float, k1: State | None = None
) -> State:
    """One classical fourth-order Runge-Kutta step of a tuple-valued state.

    ``k1 = f(state)`` may be passed in when the caller has computed it already.
    """

    def shift(k: State, h: float) -> State:
        return tuple(s + h * d for s, d in zip(state, k, strict=True))

    if k1 is None:
        k1 = f(state)
    k2 = f(shift(k1, dt / 2))
    k3 = f(shift(k2, dt / 2))
    k4 = f(shift(k3, dt))
    return tuple(
        s + (dt / 6) * (a + 2 * b + 2 * c + d)
        for s, a, b, c, d in zip(state, k1, k2, k3, k4, strict=True)
    )


_STEPPERS = {"euler": euler_step, "rk4": rk4_step}


def _stepper(method: str):
    try:
        return _STEPPERS[method]
    except KeyError:
        raise ValueError(f"unknown integrator {method!r}; choose one of {INTEGRATORS}") from None


def plant_step(
    plant: str,
    theta: Tensor,
    x: Tensor,
    u: Tensor,
    omega: Tensor,
    edges: EdgeList,
    coupling: float | Tensor,
    dt: float,
    method: str = "euler",
    w: Tensor | None = None,
    *,
    inertia: Tensor | None = None,
    damping: Tensor | None = None,
    losses: TransferConductances | None = None,
) -> tuple[Tensor, Tensor]:
    """Advance the plant by one sampling period ``dt`` with the input ``u`` held constant (ZOH).

    Both plants report the pair ``(theta, x)``: for the second-order plant ``x`` is its state; for
    the first-order plant ``x`` is the instantaneous frequency ``theta'`` at the new phases under the
    held gain (the input ``x`` is then unused), so ``[theta, x]`` is always ``[theta, theta_dot]``.

    The swing plant (``plant="swing"``, :func:`swing_rhs`) reads ``omega`` as the injections ``P``,
    ``coupling`` as a scale factor on the edge weights ``K_ij`` (1 for a grid) and ``u`` as an
    additive power, and needs ``inertia`` and ``damping``.

    Args:
        plant: ``"first_order"``, ``"second_order"`` or ``"swing"``.
        theta: current phases ``(*B, N)``.
        x: current frequencies ``(*B, N)`` (second-order and swing state; unused by the first-order
            plant).
        u: gains ``(*B, N)`` (injected powers for the swing plant), held over the step.
        omega: natural frequencies (first-order plant; ignored by the second-order one), or the
            injections ``P`` of the swing plant.
        edges: coupling graph.
        coupling: ``K / N`` (swing plant: the factor on ``K_ij``).
        w: optional disturbance, broadcastable to ``(*B, N)``.
        dt: step ``> 0``.
        method: ``"euler"`` (what the paper trained with) or ``"rk4"``. Euler on the second-order
            plant without a disturbance runs the fused step of
            :mod:`kuramoto_env.second_order_euler`: the same numbers in one autograd node with a
            closed-form backward (not twice differentiable).
        inertia: ``M`` of the swing plant, broadcastable to ``(*B, N)`` (only for ``"swing"``).
        damping: ``D`` of the swing plant, broadcastable to ``(*B, N)`` (only for ``"swing"``).
        losses: the lossy swing plant's transfer conductances (only for ``"swing"``).

    Returns:
        ``(theta_next, x_next)``.
    """
    stepper = _stepper(method)
    _check_losses(plant, losses)
    if plant == "swing":
        inertia, damping = _check_swing(inertia, damping)

        def fs(s: State) -> State:
            return swing_rhs(s[0], s[1], u, omega, edges, inertia, damping, coupling, w, losses)

        theta_n, x_n = stepper(fs, (theta, x), dt)
        return theta_n, x_n
    if plant == "second_order":
        if method == "euler" and w is None and not _requires_grad(coupling):
            # Same numbers, one autograd node with a closed-form backward (kuramoto_env.second_order_euler).
            return second_order_euler(theta, x, u, edges, coupling, dt)

        def f(s: State) -> State:
            return second_order_rhs(s[0], s[1], u, edges, coupling, w)

        theta_n, x_n = stepper(f, (theta, x), dt)
        return theta_n, x_n
    if plant == "first_order":

        def f1(s: State) -> State:
            return (first_order_rhs(s[0], u, omega, edges, coupling, w),)

        (theta_n,) = stepper(f1, (theta,), dt)
        return theta_n, first_order_rhs(theta_n, u, omega, edges, coupling, w)
    raise ValueError(f"unknown plant {plant!r}; choose one of {PLANTS}")


def _check_swing(inertia: Tensor | None, damping: Tensor | None) -> tuple[Tensor, Tensor]:
    if inertia is None or damping is None:
        raise ValueError("the swing plant needs inertia and damping")
    return inertia, damping


def _check_losses(plant: str, losses: TransferConductances | None) -> None:
    if losses is not None and plant != "swing":
        raise ValueError(f"transfer conductances apply to the swing plant only, not {plant!r}")


def _requires_grad(value) -> bool:
    return isinstance(value, Tensor) and value.requires_grad


def plant_step_and_cost(
    plant: str,
    theta: Tensor,
    x: Tensor,
    u: Tensor,
    omega: Tensor,
    edges: EdgeList,
    coupling: float | Tensor,
    dt: float,
    method: str = "euler",
    w: Tensor | None = None,
    cost_on: str = "phase",
    beta: float = 0.0,
    *,
    inertia: Tensor | None = None,
    damping: Tensor | None = None,
    losses: TransferConductances | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`plant_step` plus the per-node stage cost at the state the step starts from.

    Returns ``(theta_next, x_next, cost)`` where ``(theta_next, x_next)`` equals
    :func:`plant_step`'s result and ``cost (*B, N)`` is
    ``edge_sin2(z, edges) + beta u^2`` of eq. (opt_prob) at the *current* state (``z = theta`` for
    ``cost_on="phase"``, ``z = x`` for ``"frequency"``): the left-endpoint stage cost of the step
    under the held gain ``u``. The cost reuses the edge differences of the first stage of the
    integrator, so it costs a few ``O(|E|)`` operations instead of a second pass over the edges.
    ``cost_on="deviation"`` is ``x_i^2``, the squared frequency (for the swing plant: its deviation
    from the nominal frequency), with ``x`` the frequency passed in. ``inertia``, ``damping`` and
    ``losses``: the swing plant's, as in :func:`plant_step`.
    """
    stepper = _stepper(method)
    if cost_on not in COST_SIGNALS:
        raise ValueError(f"cost_on must be one of {COST_SIGNALS}, got {cost_on!r}")
    _check_losses(plant, losses)
    if plant == "swing":
        inertia, damping = _check_swing(inertia, damping)
        x_dot, d_theta, ws = _swing_parts(
            theta, x, u, omega, edges, inertia, damping, coupling, w, losses
        )

        def fs(s: State) -> State:
            return swing_rhs(s[0], s[1], u, omega, edges, inertia, damping, coupling, w, losses)

        theta_n, x_n = stepper(fs, (theta, x), dt, k1=(x, x_dot))
        if cost_on == "deviation":
            cost = x * x
        elif cost_on == "phase":
            cost = neighbour_sum(ws * torch.sin(d_theta), edges)
        else:
            cost = edge_sin2(x, edges)
    elif plant == "second_order":
        x_dot, d_theta, d_x = _second_order_parts(theta, x, u, edges, coupling, w)

        def f(s: State) -> State:
            return second_order_rhs(s[0], s[1], u, edges, coupling, w)

        theta_n, x_n = stepper(f, (theta, x), dt, k1=(x, x_dot))
        if cost_on == "deviation":
            cost = x * x
        else:
            s = torch.sin(d_theta if cost_on == "phase" else d_x)
            cost = neighbour_sum(_weighted(s * s, edges), edges)
    elif plant == "first_order":
        theta_dot, sin_d, ws = _first_order_parts(theta, u, omega, edges, coupling, w)

        def f1(s: State) -> State:
            return (first_order_rhs(s[0], u, omega, edges, coupling, w),)

        (theta_n,) = stepper(f1, (theta,), dt, k1=(theta_dot,))
        x_n = first_order_rhs(theta_n, u, omega, edges, coupling, w)
        if cost_on == "phase":
            cost = neighbour_sum(ws * sin_d, edges)
        elif cost_on == "deviation":
            cost = x * x
        else:
            cost = edge_sin2(x, edges)
    else:
        raise ValueError(f"unknown plant {plant!r}; choose one of {PLANTS}")
    if beta:
        cost = cost + beta * u * u
    return theta_n, x_n, cost


def order_parameter(z: Tensor) -> Tensor:
    """Kuramoto order parameter ``r(z) = |mean_j exp(i z_j)|`` over the last dimension.

    Equal to the paper's ``N^-1 sqrt(sum_ij cos(z_j - z_i))``; ``0 <= r <= 1``, ``r = 1`` iff all
    ``z_j`` agree modulo ``2 pi``. Returns shape ``(*B,)``.
    """
    return torch.hypot(torch.cos(z).mean(-1), torch.sin(z).mean(-1))


def edge_sin2(z: Tensor, edges: EdgeList) -> Tensor:
    """Per-node disagreement ``sum_j P_ij sin^2(z_j - z_i)``, shape ``(*B, N)``."""
    return sin2_of_differences(edge_diff(z, edges), edges)


def sin2_of_differences(d: Tensor, edges: EdgeList, overwrite: bool = False) -> Tensor:
    """:func:`edge_sin2` from the edge differences ``d = edge_diff(z, edges)``, shape ``(*B, N)``.

    For a loop that already holds the differences of ``z`` (the plant's step gathers them): the
    same operations on the same values, so bitwise the same numbers as :func:`edge_sin2`.
    ``overwrite``: compute in ``d``'s storage (no autograd; ``d`` is destroyed) instead of new
    tensors.
    """
    if not overwrite:
        s = torch.sin(d)
        return neighbour_sum(_weighted(s * s, edges), edges)
    s = torch.sin(d, out=d)
    s.mul_(s)
    if not edges.unit_weights:
        s.mul_(edges.weight)  # P * s^2, the product of _weighted
    return neighbour_sum(s, edges)


class _Disagreement(torch.autograd.Function):
    """``sum_ij P_ij sin^2(z_j - z_i)`` per row, saving only ``z`` (see :func:`disagreement`)."""

    @staticmethod
    def forward(ctx, z, edges):
        """The node sums of :func:`edge_sin2`, bitwise."""
        ctx.save_for_backward(z)
        ctx.edges = edges
        return edge_sin2(z, edges).sum(-1)

    @staticmethod
    @once_differentiable
    def backward(ctx, g):
        """``dJ/dz_k = -2 sum_{e : dst(e) = k} P_e sin(2 d_e)``, times each row's cotangent."""
        (z,) = ctx.saved_tensors
        edges = ctx.edges
        v = _weighted(torch.sin(2.0 * edge_diff(z, edges)), edges)
        return neighbour_sum(v, edges) * (-2.0 * g).unsqueeze(-1), None


def disagreement(z: Tensor, edges: EdgeList) -> Tensor:
    r"""Disagreement ``J(z) = sum_ij P_ij sin^2(z_j - z_i)`` of eq. (opt_prob) per row, ``(*B,)``.

    The same numbers as ``edge_sin2(z, edges).sum(-1)`` (bitwise: the forward is that function),
    with a closed-form backward pass that keeps nothing edge-sized. Autograd through
    :func:`edge_sin2` saves two ``(*B, E)`` tensors (the differences and their sines); here only
    ``z`` is saved and the backward recomputes the differences once. With
    ``d_e = z_src(e) - z_dst(e)``::

        dJ/dz_k = sum_e P_e sin(2 d_e) (1[src(e) = k] - 1[dst(e) = k])
                = -2 sum_{e : dst(e) = k} P_e sin(2 d_e)

    because every undirected edge appears in both directions with the same weight (the reversed
    twin of ``e`` has ``-d_e``); :func:`kuramoto_env.second_order_euler.reverse_edges` checks that
    once per edge list. The backward pass is not itself differentiable (a second derivative raises an error).
    """
    if not (torch.is_grad_enabled() and z.requires_grad):
        return edge_sin2(z, edges).sum(-1)
    reverse_edges(edges)  # the closed form needs a symmetric edge list (raises otherwise)
    return _Disagreement.apply(z, edges)


def stage_cost(z: Tensor, u: Tensor, edges: EdgeList, beta: float = 0.0) -> Tensor:
    """Stage cost ``l = sum_ij P_ij sin^2(z_j - z_i) + beta |u|^2`` of eq. (opt_prob), shape ``(*B,)``.

    ``z`` is the phases (as in the paper's text) or the frequencies (as in the authors' code); the
    double sum counts each undirected edge twice, as ``sum_ij`` does.
    """
    cost = edge_sin2(z, edges).sum(-1)
    if beta:
        cost = cost + beta * (u * u).sum(-1)
    return cost


def critical_coupling(graph: nx.Graph, omega: Sequence[float] | np.ndarray | Tensor) -> float:
    """Critical coupling ``K_c = N max_ij |(L^+ omega)_i - (L^+ omega)_j|``.

    ``L^+`` is the Moore-Penrose pseudo-inverse of the coupling graph's Laplacian; the maximum runs over
    all pairs, as in the authors' public code (the paper uses ``K = 0.1 K_c``). Computed at set-up in
    float64 by :class:`~kuramoto_env.graphs.LaplacianPinv` (the dense pseudo-inverse up to
    ``DENSE_PINV_MAX_NODES`` nodes, a sparse solve in ``O(|E|)`` memory above), never in a step.
    """
    om = np.asarray(omega.detach().cpu() if isinstance(omega, Tensor) else omega, dtype=np.float64)
    n = graph.number_of_nodes()
    if om.shape != (n,):
        raise ValueError(f"omega must have shape ({n},), got {om.shape}")
    if not np.all(np.isfinite(om)):
        raise ValueError("omega contains NaN or inf")
    # the same operation as KuramotoProblem.critical_coupling (bitwise the same K_c)
    a = LaplacianPinv(graph)(torch.as_tensor(om))
    return float(n * (a.amax() - a.amin()))

r"""The Euler closed loop (second-order plant + pH controller) as one autograd node.

Backpropagation through a 30-step rollout of a 64-agent network spends its time in per-operation
overhead: autograd records and replays a few dozen small nodes per step. :func:`ph_euler_rollout`
runs the same loop as :func:`train.closed_loop.closed_loop_rollout` (same order of operations, same
numbers) with the packages' fused step functions and differentiates it by the *discrete adjoint*:
the backward pass walks the steps in reverse with the closed-form vector-Jacobian products of
:func:`kuramoto_env.second_order_euler.euler_vjp` (plant) and
:func:`ph_policy.euler_step.euler_vjp` (controller), and forms the parameter cotangents once,
for all steps together (:func:`ph_policy.euler_step.parameter_grads` over the stacked time
dimension). That is exact
backpropagation through the discretised rollout, not an approximation; a test compares it with the
generic autograd path. Nothing of the plant or the controller is re-implemented here: this module
only sequences the packages' functions.

Loop, for ``k = 0 .. T-1`` (``y_k = x_k``, negative feedback ``q_k = -u_k``)::

    (xi_{k+1}, u_k)        = controller Euler step (xi_k, y_k)
    (theta, x)_{k+1}       = plant Euler step (theta_k, x_k, q_k)

Adjoint recursion, from ``lambda_T`` = the cotangents of the outputs at ``T``::

    (g_theta, g_x, g_q) = plant_vjp(lambda_theta_{k+1}, lambda_x_{k+1})
    (g_xi, g_y)         = controller_vjp(lambda_xi_{k+1}, g_u = -(g_q + dJ/dq_k))
    lambda_theta_k = g_theta + dJ/dtheta_k,  lambda_x_k = g_x + g_y + dJ/dx_k,  lambda_xi_k = g_xi

Checkpointing over time (``segments = S > 1``): the recursion needs every step's edge-sized
terms (``|E| x M`` per step, ``M`` initial conditions), which the plain forward keeps for all
``T`` steps. With ``S`` segments ``[k_j, k_{j+1})`` (:func:`segment_bounds`) the forward keeps only
the states ``(theta, x, xi)_{k_j}`` at the segment starts; the backward takes the segments from the
last to the first, re-runs the segment's forward from its start (the same functions, the same
numbers) keeping its steps' terms, runs the recursion above over it and adds the segment's parameter
cotangents to the total. Memory: one segment's terms plus ``S`` boundary states; time: one more
forward pass. The gradient is the same up to the order of the sums over the steps (the parameter
cotangents are summed per segment, then over the segments).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from kuramoto_env import second_order_euler as plant_fused
from kuramoto_env.graphs import EdgeList
from kuramoto_env.physics import edge_diff, sin2_of_differences
from ph_policy import PortHamiltonianController
from ph_policy import discrete_affine as policy_dg
from ph_policy import euler_step as policy_fused
from ph_policy.discrete import default_tol, record_step

__all__ = [
    "ph_euler_rollout",
    "ph_dg_rollout",
    "can_fuse",
    "can_fuse_dg",
    "NotConverged",
    "segment_bounds",
    "check_segments",
]


def can_fuse(policy, plant: str, method: str, policy_method: str, coupling) -> bool:
    """Whether :func:`ph_euler_rollout` applies to this loop.

    It needs a logcosh/quadratic pH controller with ``m = 1``, Euler for both plant and controller,
    the second-order plant, and a coupling that needs no gradient.
    """
    return (
        isinstance(policy, PortHamiltonianController)
        and policy_fused.fused_kind(policy) is not None
        and plant == "second_order"
        and method == "euler"
        and policy_method == "euler"
        and not (isinstance(coupling, Tensor) and coupling.requires_grad)
    )


def check_segments(segments) -> int:
    """``segments`` as an ``int``; ``ValueError`` unless it is an integer ``>= 1``."""
    if isinstance(segments, bool) or not isinstance(segments, int) or segments < 1:
        raise ValueError(f"segments must be an integer >= 1, got {segments!r}")
    return segments


def segment_bounds(n_steps: int, segments: int) -> list[int]:
    """Step indices ``[k_0 = 0, k_1, ..., k_S = n_steps]`` of ``S`` time segments ``[k_j, k_{j+1})``.

    ``S = min(segments, n_steps)`` (at least 1) segments whose lengths differ by at most one (the
    longer ones last): ``k_j = floor(j n_steps / S)``.
    """
    s = max(1, min(check_segments(segments), n_steps))
    return [j * n_steps // s for j in range(s + 1)]


def ph_euler_rollout(
    policy: PortHamiltonianController,
    theta0: Tensor,
    x0: Tensor,
    edges: EdgeList,
    coupling,
    dt: float,
    n_steps: int,
    structure=None,
    segments: int = 1,
    disagreement_of: str | None = None,
) -> tuple[Tensor, Tensor, Tensor] | tuple[Tensor, Tensor, Tensor, Tensor | None]:
    """Closed-loop Euler rollout: ``(thetas, xs, gains)`` of shapes ``(T+1, *B, N)``, same, ``(T, *B, N)``.

    ``gains`` are the plant's inputs ``-u_k``. Differentiable w.r.t. ``theta0``, ``x0`` and the
    controller's parameters (through ``structure``: ``J - R`` and ``G``; and ``K``, ``b`` and
    ``log_amplitude`` of the Hamiltonian). ``segments > 1``: checkpointing over that many time
    segments (module docstring): the same gradient in memory of one segment instead of ``T`` steps,
    for one more forward pass; ``1``: every step's terms are kept.

    ``disagreement_of``: ``"theta"`` or ``"x"`` adds a fourth output, the disagreement
    ``sum_ij P_ij sin^2(z_j - z_i)`` of ``z_1 .. z_T`` ``(T, *B)``, when the rollout needs no
    gradient (else ``None``: the caller computes it on the stacked trajectory, whose closed-form
    backward keeps nothing edge-sized). It comes from the edge differences the plant's step
    gathers anyway (:func:`kuramoto_env.physics.sin2_of_differences`): bitwise the numbers of
    :func:`kuramoto_env.physics.disagreement` on the trajectory, without its second pass over
    the edges of every step.
    """
    if disagreement_of not in (None, "theta", "x"):
        raise ValueError(f"disagreement_of must be None, 'theta' or 'x', got {disagreement_of!r}")
    bounds = segment_bounds(n_steps, segments)
    theta0, x0 = torch.broadcast_tensors(theta0, x0)
    s = policy.structure() if structure is None else structure
    h = policy.H
    log_amp = h.log_amplitude
    xi0 = policy.initial_state(theta0.shape[:-1], device=theta0.device, dtype=theta0.dtype)
    weight = None if edges.unit_weights else edges.weight
    # Keep each step's edge terms for the backward pass only if there will be one: without
    # gradients (evaluation over long horizons, many conditions, dense graphs) memory stays
    # O(one step), with the same arithmetic.
    keep = torch.is_grad_enabled() and any(
        t is not None and t.requires_grad for t in (theta0, x0, s.jr, s.g, h.K, h.b, log_amp)
    )
    consts = (
        edges.src,
        edges.dst,
        plant_fused.reverse_edges(edges),
        weight,
        coupling,
        policy.row,
        policy.col,
        float(dt),
        int(n_steps),
        policy_fused.fused_kind(policy),
        tuple(bounds),
        policy_fused.structure_ops(s, policy.row, policy.col, policy.n_agents),
    )
    batch = theta0.shape[:-1]
    n = theta0.shape[-1]
    flat = (theta0.reshape(-1, n), x0.reshape(-1, n), xi0)
    params = (s.jr, s.g, h.K, h.b, log_amp)
    stage: Tensor | None = None
    if not keep:  # no gradient: reused edge buffers, and the loop sums the cost if asked
        collector = None if disagreement_of is None else _Stage(edges, disagreement_of)
        with torch.no_grad():
            thetas, xs, gains = _forward(*flat, params, consts, collector)
        if collector is not None:
            stage = torch.stack(collector.sums).reshape(n_steps, *batch)
    else:
        thetas, xs, gains = _Rollout.apply(*flat, *params, consts)
    out = (
        thetas.reshape(n_steps + 1, *batch, n),
        xs.reshape(n_steps + 1, *batch, n),
        gains.reshape(n_steps, *batch, n),
    )
    return out if disagreement_of is None else (*out, stage)


class _Stage:
    """Collects the disagreement of every state after the first from the plant's differences.

    The plant's step from state ``k`` gathers the differences of ``theta_k`` and ``x_k``
    (:func:`kuramoto_env.second_order_euler.euler_forward`'s saved terms); the sum of state ``k >= 1`` is
    formed from them, that of the last state from its own differences (:meth:`close`).
    """

    def __init__(self, edges: EdgeList, which: str):
        self.edges, self.index, self.which = edges, (1 if which == "theta" else 2), which
        self.sums: list[Tensor] = []
        self.first = True

    def add(self, plant_terms) -> None:
        if self.first:  # the initial state: not part of the cost
            self.first = False
            return
        self.sums.append(self._sum(plant_terms[self.index]))

    def close(self, theta: Tensor, x: Tensor) -> None:
        z = theta if self.which == "theta" else x
        self.sums.append(self._sum(edge_diff(z, self.edges), overwrite=False))

    def _sum(self, d: Tensor, overwrite: bool = True) -> Tensor:
        # the step's differences are not needed after it (no autograd): computed in place
        return sin2_of_differences(d, self.edges, overwrite).sum(-1)


def _forward(theta0, x0, xi0, params, consts, stage=None):
    """The forward loop of :class:`_Rollout` without autograd: ``(thetas, xs, gains)`` stacked.

    The signals go into buffers allocated once (:class:`_Rows`) rather than a list of per-step
    tensors stacked at the end, which held every step twice at the end of the loop.
    """
    xi = policy_fused.to_agent_major(xi0)
    bounds, n_steps = consts[-2], consts[8]
    signals = (
        _Rows(theta0.new_empty((n_steps + 1, *theta0.shape)), theta0),
        _Rows(x0.new_empty((n_steps + 1, *x0.shape)), x0),
        _Rows(theta0.new_empty((n_steps, *theta0.shape))),
    )
    theta, x = theta0, x0
    work = plant_fused.EdgeBuffers()
    for a, b_end in zip(bounds[:-1], bounds[1:], strict=True):
        theta, x, xi = _steps(
            theta, x, xi, b_end - a, params, consts, signals, (None, None), stage, work
        )
    if stage is not None:
        stage.close(theta, x)
    return tuple(rows.buffer for rows in signals)


class _Rows:
    """A list-like ``append`` that writes row after row into a preallocated ``buffer``."""

    def __init__(self, buffer: Tensor, first: Tensor | None = None):
        self.buffer, self.size = buffer, 0
        if first is not None:
            self.append(first)

    def append(self, row: Tensor) -> None:
        self.buffer[self.size] = row
        self.size += 1


class _Rollout(torch.autograd.Function):
    """Plant signals ``(M, N)`` (batch-major, as the physics); controller state agent-major."""

    @staticmethod
    def forward(ctx, theta0, x0, xi0, jr, g, k, b, log_amp, consts):
        bounds = consts[-2]
        params = (jr, g, k, b, log_amp)
        xi = policy_fused.to_agent_major(xi0)
        # for the backward pass (the loop without one is _forward): every step's terms (one
        # segment), or only the states at the segment starts
        keep_steps = len(bounds) == 2
        thetas, xs, gains, c_saved, p_saved = [theta0], [x0], [], [], []
        starts = []
        theta, x = theta0, x0
        for a, b_end in zip(bounds[:-1], bounds[1:], strict=True):
            if not keep_steps:
                starts.append((theta, x, xi))
            step_terms = (c_saved, p_saved) if keep_steps else (None, None)
            theta, x, xi = _steps(
                theta, x, xi, b_end - a, params, consts, (thetas, xs, gains), step_terms
            )
        ctx.c_saved, ctx.p_saved, ctx.starts = c_saved, p_saved, starts
        ctx.save_for_backward(jr, g, k, b, log_amp)
        ctx.consts = consts
        ctx.has_bias = b is not None
        ctx.xi_shape = xi0.shape
        ctx.signal = (theta0.shape, theta0.dtype, theta0.device)
        return torch.stack(thetas), torch.stack(xs), torch.stack(gains)

    @staticmethod
    @once_differentiable
    def backward(ctx, g_thetas, g_xs, g_gains):
        jr, g, k, b, log_amp = ctx.saved_tensors
        src, dst, rev, weight, coupling, row, col, dt, n_steps, kind, bounds, ops = ctx.consts
        params = (jr, g, k, b, log_amp)
        g_thetas, g_xs, g_gains = _output_cotangents(g_thetas, g_xs, g_gains, n_steps, *ctx.signal)
        l_theta, l_x, l_xi = g_thetas[n_steps], g_xs[n_steps], None
        total = None
        n_seg = len(bounds) - 1
        for j in range(n_seg - 1, -1, -1):
            a, b_end = bounds[j], bounds[j + 1]
            if n_seg == 1:
                c_saved, p_saved = ctx.c_saved, ctx.p_saved
            else:  # recompute the segment's forward from its start, keeping its steps' terms
                c_saved, p_saved = [], []
                _steps(*ctx.starts[j], b_end - a, params, ctx.consts, None, (c_saved, p_saved))
            factors = [None] * (b_end - a)
            for i in range(b_end - a - 1, -1, -1):
                step = a + i
                g_th, g_x, g_q = plant_fused.euler_vjp(
                    p_saved[i], l_theta, l_x, dst, rev, weight, coupling, dt
                )
                g_u = -(g_q + g_gains[step]).T
                l_xi, g_y, factors[i] = policy_fused.euler_vjp(
                    c_saved[i], l_xi, g_u, jr, g, k, log_amp, row, col, dt, kind, ops
                )
                l_theta = g_th + g_thetas[step]
                l_x = g_x + g_y.T + g_xs[step]
            del p_saved
            saved = [torch.cat(parts, dim=1) for parts in zip(*c_saved, strict=True)]
            del c_saved
            stacked = [
                None if parts[0] is None else torch.cat(parts, dim=1)
                for parts in zip(*factors, strict=True)
            ]
            del factors
            part = policy_fused.parameter_grads(saved, stacked, ctx.has_bias, ops)
            del saved, stacked
            total = part if total is None else _add(total, part)
        g_jr, g_g, g_k, g_b, g_s = total
        g_xi0 = None
        if ctx.needs_input_grad[2]:
            g_xi0 = policy_fused.from_agent_major(l_xi, ctx.xi_shape[:-2])
        return l_theta, l_x, g_xi0, g_jr, g_g, g_k, g_b, g_s, None


def _steps(theta, x, xi, n, params, consts, signals, step_terms, stage=None, work=None):
    """``n`` steps of the loop from ``(theta, x, xi)``; returns the state reached.

    ``signals``: lists ``(thetas, xs, gains)`` that receive the states and gains, or ``None``;
    ``step_terms``: lists ``(c_saved, p_saved)`` that receive each step's terms for the adjoint
    (controller, plant), or ``(None, None)``; ``stage``: a :class:`_Stage` fed with every plant
    step's terms, or ``None``; ``work``: the plant's :class:`~kuramoto_env.second_order_euler.EdgeBuffers`
    (without autograd), or ``None``.
    """
    jr, g, k, b, log_amp = params
    thetas, xs, gains = (None, None, None) if signals is None else signals
    c_saved, p_saved = step_terms
    src, dst, rev, weight, coupling, row, col, dt = consts[:8]
    kind, ops = consts[9], consts[-1]
    for _ in range(n):
        xi, u, cs = policy_fused.euler_forward(
            xi, x.T, jr, g, k, b, log_amp, row, col, dt, kind, ops
        )
        q = -u.T
        theta, x, ps = plant_fused.euler_forward(theta, x, q, src, dst, weight, coupling, dt, work)
        if stage is not None:
            stage.add(ps)
        if thetas is not None:
            thetas.append(theta)
            xs.append(x)
            gains.append(q)
        if c_saved is not None:
            c_saved.append(cs)
            p_saved.append(ps)
    return theta, x, xi


def _output_cotangents(g_thetas, g_xs, g_gains, n_steps, shape, dtype, device):
    """The cotangents of a rollout's outputs, zeros for those autograd passes as ``None``."""
    zeros = torch.zeros((n_steps + 1, *shape), dtype=dtype, device=device)
    g_thetas = zeros if g_thetas is None else g_thetas
    g_xs = zeros if g_xs is None else g_xs
    return g_thetas, g_xs, zeros[:-1] if g_gains is None else g_gains


def _add(total, part):
    """Element-wise sum of two tuples of cotangents (``None`` where a parameter is absent)."""
    return tuple(None if t is None else t + p for t, p in zip(total, part, strict=True))


# --------------------------------------------------------------------------- discrete gradient
class NotConverged(RuntimeError):
    """A discrete-gradient step of :func:`ph_dg_rollout` did not converge.

    The caller falls back to the step-by-step path, whose solver halves the period.
    """


def can_fuse_dg(policy, plant: str, method: str, policy_method: str, coupling) -> bool:
    """Whether :func:`ph_dg_rollout` applies: as :func:`can_fuse`, with the discrete-gradient step."""
    return (
        isinstance(policy, PortHamiltonianController)
        and policy_dg.dg_kind(policy) is not None
        and policy.input_dim == 1
        and plant == "second_order"
        and method == "euler"
        and policy_method == "discrete_gradient"
        and not (isinstance(coupling, Tensor) and coupling.requires_grad)
    )


def ph_dg_rollout(
    policy: PortHamiltonianController,
    theta0: Tensor,
    x0: Tensor,
    edges: EdgeList,
    coupling,
    dt: float,
    n_steps: int,
    structure=None,
) -> tuple[Tensor, Tensor, Tensor]:
    """The closed loop with the discrete-gradient controller step, as one autograd node.

    Same loop, equation, solver and tolerance as :func:`train.closed_loop.closed_loop_rollout` with
    ``policy_method="discrete_gradient"`` (the solver of :mod:`ph_policy.discrete_affine`); the
    backward is the adjoint recursion of the module docstring with the controller's
    implicit-function vector-Jacobian product (:func:`ph_policy.discrete_affine.dg_vjp`) and the
    parameter cotangents formed once for all steps (:func:`~ph_policy.discrete_affine.dg_parameter_grads`).
    Returns ``(thetas, xs, gains)`` like :func:`ph_euler_rollout`; ``policy.step_info`` is the last
    step's solver report.

    Raises:
        NotConverged: some step's Newton solve failed (the step-by-step path halves its period).
    """
    theta0, x0 = torch.broadcast_tensors(theta0, x0)
    s = policy.structure() if structure is None else structure
    h = policy.H
    tol = default_tol(theta0.dtype)
    c = policy_dg.StepConstants.of(s, h.K, h.b, h.log_amplitude, dt, policy_dg.dg_kind(policy))
    keep = torch.is_grad_enabled() and any(
        t is not None and t.requires_grad
        for t in (theta0, x0, s.jr, s.g, h.K, h.b, h.log_amplitude)
    )
    weight = None if edges.unit_weights else edges.weight
    consts: tuple[Any, ...]
    consts = (edges.src, edges.dst, plant_fused.reverse_edges(edges), weight, coupling)
    consts += (policy.row, policy.col, float(dt), int(n_steps), c, tol, keep, policy)
    consts += (policy_fused.structure_ops(s, policy.row, policy.col, policy.n_agents),)
    batch, n = theta0.shape[:-1], theta0.shape[-1]
    xi0 = policy.initial_state(batch, device=theta0.device, dtype=theta0.dtype)
    thetas, xs, gains = _DGRollout.apply(
        theta0.reshape(-1, n), x0.reshape(-1, n), xi0, s.jr, s.g, h.K, h.b, h.log_amplitude, consts
    )
    return (
        thetas.reshape(n_steps + 1, *batch, n),
        xs.reshape(n_steps + 1, *batch, n),
        gains.reshape(n_steps, *batch, n),
    )


class _DGRollout(torch.autograd.Function):
    """Plant signals ``(M, N)`` (batch-major); controller state agent-major ``(N, M, n)``."""

    @staticmethod
    def forward(ctx, theta0, x0, xi0, jr, g, k, b, log_amp, consts):
        src, dst, _, weight, coupling, row, col, dt, n_steps, c, tol, keep, policy, ops = consts
        n_agents = theta0.shape[-1]
        xi = policy_fused.to_agent_major(xi0)
        theta, x = theta0, x0
        thetas, xs, gains, c_saved, p_saved = [theta0], [x0], [], [], []
        it = thr = None
        iters, worst = 0, 0.0
        for _ in range(n_steps):
            y = x.T.unsqueeze(-1)  # (N, M, 1)
            gy = policy_dg.injection(y, g, row, col, n_agents, ops)
            it, thr, iters, ok = policy_dg.solve_step(c, xi, gy, tol, 50)
            if not ok:
                raise NotConverged(f"discrete-gradient step: max residual {it.emax:.3e}")
            worst = max(worst, float(it.emax))
            gbar = policy_dg.pullback(it.q, k, log_amp) if it.gbar is None else it.gbar
            u = policy_dg.output(gbar, g, row, col, n_agents, ops)
            q = -u[..., 0].T
            theta, x, ps = plant_fused.euler_forward(theta, x, q, src, dst, weight, coupling, dt)
            thetas.append(theta)
            xs.append(x)
            gains.append(q)
            if keep:
                c_saved.append((xi, y, it.x, it.q, it.q_z, gbar))
                p_saved.append(ps)
            xi = it.x
        if it is not None:
            policy.step_info = policy_dg.step_report(it, thr, iters, True, tol, xi0.shape[:-2])
            record_step(policy, worst, True, n_steps)
        ctx.c_saved, ctx.p_saved = c_saved, p_saved
        ctx.save_for_backward(jr, g, k, b, log_amp)
        ctx.consts = consts
        ctx.xi_shape = xi0.shape
        return torch.stack(thetas), torch.stack(xs), torch.stack(gains)

    @staticmethod
    @once_differentiable
    def backward(ctx, g_thetas, g_xs, g_gains):
        jr, g, k, b, log_amp = ctx.saved_tensors
        _, dst, rev, weight, coupling, row, col, dt, n_steps, c, *_, ops = ctx.consts
        like = ctx.p_saved[0][4]  # pull: (M, N)
        g_thetas, g_xs, g_gains = _output_cotangents(
            g_thetas, g_xs, g_gains, n_steps, like.shape, like.dtype, like.device
        )
        l_theta, l_x, l_xi = g_thetas[n_steps], g_xs[n_steps], None
        factors = [None] * n_steps
        for step in range(n_steps - 1, -1, -1):
            g_th, g_x, g_q = plant_fused.euler_vjp(
                ctx.p_saved[step], l_theta, l_x, dst, rev, weight, coupling, dt
            )
            g_u = -(g_q + g_gains[step]).T.unsqueeze(-1)  # (N, M, 1)
            l_xi, g_y, factors[step] = policy_dg.dg_vjp(
                c, ctx.c_saved[step], l_xi, g_u, jr, g, k, row, col, ops
            )
            l_theta = g_th + g_thetas[step]
            l_x = g_x + g_y[..., 0].T + g_xs[step]
        stacked = [torch.cat(parts, dim=1) for parts in zip(*factors, strict=True)]
        g_jr, g_g, g_k, g_b, g_s = policy_dg.dg_parameter_grads(
            stacked, b is not None, log_amp is not None, row, col, ops
        )
        g_xi0 = None
        if ctx.needs_input_grad[2]:
            g_xi0 = policy_fused.from_agent_major(l_xi, ctx.xi_shape[:-2])
        return l_theta, l_x, g_xi0, g_jr, g_g, g_k, g_b, g_s, None

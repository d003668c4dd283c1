r"""Forward-Euler step of the second-order plant with a hand-written backward pass.

Training differentiates through thousands of small plant steps (``N = 64``, a few hundred edges),
where the time goes to per-operation overhead, not arithmetic: autograd records about a dozen nodes
per step and replays each in the backward pass. :class:`SecondOrderEuler` is one autograd node per
step whose backward is the closed-form vector-Jacobian product below. It computes exactly the same
numbers as :func:`kuramoto_env.physics.plant_step` with ``plant="second_order"``,
``method="euler"`` (a test checks values and, with ``gradcheck``, the gradients).

Forward, eq. (passive_kuramoto) with forward Euler (``kappa = K / N``)::

    d_e    = theta_src(e) - theta_dst(e),   dx_e = x_src(e) - x_dst(e),   c_e = P_e cos(d_e)
    pull_i = sum_{e : dst(e) = i} c_e dx_e
    theta' = theta + dt x
    x'     = x + dt kappa u * pull

Backward, for cotangents ``(g_theta', g_x')`` and ``a = dt kappa g_x'``, ``h_e = (a u)_dst(e)``::

    g_u     = a * pull
    g_x     = g_x' + dt g_theta' + S(h c)
    g_theta = g_theta' - S(h P sin(d) dx)

where ``S(v)_i = sum_{e : src(e) = i} v_e - sum_{e : dst(e) = i} v_e``. Because the edge list holds
both directions of every undirected edge, the sum over ``src(e) = i`` equals the sum over
``dst(e) = i`` of ``v`` at the reversed edge, so ``S(v)`` is one gather and one ``index_add``.
The backward is not itself differentiable (``once_differentiable``): second derivatives through
the plant raise an error; use :func:`kuramoto_env.physics.second_order_rhs` for those.
"""

from __future__ import annotations

import weakref

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from .graphs import EdgeList

__all__ = [
    "SecondOrderEuler",
    "second_order_euler",
    "reverse_edges",
    "euler_forward",
    "euler_vjp",
    "EdgeBuffers",
    "edge_differences",
]

_REVERSE: dict[int, tuple[weakref.ref, Tensor]] = {}


def reverse_edges(edges: EdgeList) -> Tensor:
    """Index ``rev`` with ``(src, dst)[rev] == (dst, src)``: the reversed twin of every edge.

    Computed once per edge list (cached on its ``src`` tensor).

    Raises:
        ValueError: if some edge has no reversed twin of the same weight (not an undirected list).
    """
    hit = _REVERSE.get(id(edges.src))
    rev = hit[1] if hit is not None and hit[0]() is edges.src else None
    if rev is None:
        n = edges.n_nodes
        key = edges.src * n + edges.dst
        order = torch.argsort(key)
        pos = torch.searchsorted(key[order], edges.dst * n + edges.src).clamp_(max=key.numel() - 1)
        rev = order[pos]
        ok = torch.equal(edges.src[rev], edges.dst) and torch.equal(edges.dst[rev], edges.src)
        if not ok or not torch.equal(edges.weight[rev], edges.weight):
            raise ValueError("the edge list is not symmetric: every edge needs its reverse twin")
        key_id = id(edges.src)
        _REVERSE[key_id] = (weakref.ref(edges.src, lambda _: _REVERSE.pop(key_id, None)), rev)
    return rev


def euler_forward(theta, x, u, src, dst, weight, coupling, dt, work=None):
    """Forward of the fused step: ``(theta_next, x_next, saved)``, ``saved`` for :func:`euler_vjp`.

    Same order of operations as the generic path, so the numbers are bitwise those of
    :func:`kuramoto_env.physics.plant_step`. ``weight`` is ``None`` for unit weights. ``work``: an
    :class:`EdgeBuffers` that receives the edge-sized terms (without autograd; ``saved`` then
    lives in its buffers and is overwritten by the next step that uses them).
    """
    out = (None,) * 4 if work is None else work.buffers(theta.shape[:-1] + src.shape, theta)
    d_theta, d_x = edge_differences(theta, x, src, dst, (out[0], out[1], out[3]))
    cos = torch.cos(d_theta, out=out[2])
    v = torch.mul(cos, d_x, out=out[3])
    if weight is not None:
        v = torch.mul(weight, v, out=out[3])
    pull = v.new_zeros(v.shape[:-1] + x.shape[-1:]).index_add_(-1, dst, v)
    x_next = x + dt * (coupling * u * pull)
    return theta + dt * x, x_next, (u, d_theta, d_x, cos, pull)


def edge_differences(theta, x, src, dst, out=(None, None, None)):
    """``(theta[src] - theta[dst], x[src] - x[dst])`` along the last dimension.

    ``out``: buffers ``(d_theta, d_x, scratch)`` of shape ``(*B, E)`` that receive the two
    differences and the gathers at ``dst`` (without autograd), or ``None`` each for new tensors.
    """
    d_theta = torch.index_select(theta, -1, src, out=out[0])
    d_theta = torch.sub(d_theta, torch.index_select(theta, -1, dst, out=out[2]), out=out[0])
    d_x = torch.index_select(x, -1, src, out=out[1])
    d_x = torch.sub(d_x, torch.index_select(x, -1, dst, out=out[2]), out=out[1])
    return d_theta, d_x


class EdgeBuffers:
    """Four ``(*B, E)`` buffers for the edge terms of :func:`euler_forward`, reused over the steps.

    A loop without autograd needs each step's edge terms only within that step. Fresh tensors of
    that size cost page faults at every step once they exceed glibc's mmap threshold (at most
    32 MiB, e.g. ten networks of a million edges in float32): every such allocation is a new
    ``mmap`` whose pages are faulted in on first touch. Here the same operations write into
    buffers allocated once (the ``out=`` of the same operations), so the numbers are bitwise those
    of the plain step.
    """

    def __init__(self) -> None:
        self._bufs: list[Tensor] = []

    def buffers(self, shape: torch.Size, like: Tensor) -> list[Tensor]:
        """The four buffers of ``shape`` (dtype and device of ``like``), allocated on first use."""
        b = self._bufs
        if not b or b[0].shape != shape or b[0].dtype != like.dtype or b[0].device != like.device:
            self._bufs = [like.new_empty(shape) for _ in range(4)]
        return self._bufs


def euler_vjp(saved, g_theta, g_x, dst, rev, weight, coupling, dt):
    """Closed-form vector-Jacobian product of :func:`euler_forward` (module docstring).

    Returns the cotangents ``(g_theta, g_x, g_u)`` of the step's inputs, in the broadcast shape.
    """
    u, d_theta, d_x, cos, pull = saved
    c = cos if weight is None else weight * cos
    if g_theta is None:
        g_theta = torch.zeros_like(pull)
    if g_x is None:
        g_x = torch.zeros_like(pull)
    a = (dt * coupling) * g_x
    g_u = a * pull
    h = (a * u).index_select(-1, dst)
    v = h * c
    g_x_in = (g_x + dt * g_theta).index_add(-1, dst, v.index_select(-1, rev) - v)
    s = h * torch.sin(d_theta) * d_x
    if weight is not None:
        s = s * weight
    g_theta_in = g_theta.index_add(-1, dst, s - s.index_select(-1, rev))
    return g_theta_in, g_x_in, g_u


class SecondOrderEuler(torch.autograd.Function):
    """One forward-Euler step of eq. (passive_kuramoto) as one autograd node (module docstring)."""

    @staticmethod
    def forward(ctx, theta, x, u, src, dst, rev, weight, coupling, dt):
        """``(theta + dt x, x + dt (coupling u) pull)``."""
        theta_next, x_next, saved = euler_forward(theta, x, u, src, dst, weight, coupling, dt)
        ctx.save_for_backward(*saved, dst, rev, weight)
        ctx.consts = (coupling, dt)
        ctx.shapes = (theta.shape, x.shape, u.shape)
        return theta_next, x_next

    @staticmethod
    @once_differentiable
    def backward(ctx, g_theta, g_x):
        """:func:`euler_vjp`, reduced to the input shapes."""
        *saved, dst, rev, weight = ctx.saved_tensors
        grads = euler_vjp(saved, g_theta, g_x, dst, rev, weight, *ctx.consts)
        out = tuple(
            _sum_to(g, need, shape)
            for g, need, shape in zip(grads, ctx.needs_input_grad[:3], ctx.shapes, strict=True)
        )
        return (*out, None, None, None, None, None, None)


def _sum_to(grad: Tensor, needed: bool, shape: torch.Size) -> Tensor | None:
    """Reduce a broadcast gradient to the input's shape (``None`` when it is not needed)."""
    if not needed:
        return None
    return grad if grad.shape == shape else grad.sum_to_size(shape)


def second_order_euler(
    theta: Tensor, x: Tensor, u: Tensor, edges: EdgeList, coupling: float | Tensor, dt: float
) -> tuple[Tensor, Tensor]:
    """Fused forward-Euler step of the second-order plant: ``(theta_next, x_next)``.

    Same numbers as ``plant_step("second_order", ..., method="euler")`` without a disturbance, in
    one autograd node. ``coupling`` (a float or a tensor broadcastable to ``x``) gets no gradient.
    """
    rev = reverse_edges(edges)
    return SecondOrderEuler.apply(
        theta, x, u, edges.src, edges.dst, rev, edges.weight, coupling, dt
    )

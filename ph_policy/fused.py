r"""Forward-Euler step of the pH controller with a hand-written backward pass.

Training a controller by backpropagation through a rollout replays every tensor operation of every
step; for ``N = 64`` agents the cost is per-operation overhead, not arithmetic. For the Hamiltonians
of the form ``H_i = sum_r phi(z_r)``, ``z = K_i xi_i + b_i`` (``"logcosh"``: ``phi' = tanh``;
``"quadratic"``: ``phi' = z``) and a scalar input per agent (``m = 1``), :class:`AffineEulerStep` is
the Euler step of eq. (Controller) as ONE autograd node with a closed-form vector-Jacobian product.
It computes the same numbers as ``PortHamiltonianController.step(..., method="euler")`` through the
generic path (a test checks values and, with ``gradcheck``, gradients); the parameters keep their
meaning, so every structural guarantee is unchanged.

Forward (per agent ``i``; ``E_c`` communication blocks ``g_e = G_{row(e), col(e)}``, each ``n x 1``)::

    z = K xi + b,   t = phi'(z),   grad = K^T t                          (dH/dxi, closed form)
    u_j   = sum_{e : col(e) = j} g_e . grad_row(e)                       (u = G^T dH/dxi)
    inj_i = sum_{e : row(e) = i} g_e y_col(e)                            (G y)
    xi'   = xi + dt (JR grad + inj)                                      (JR = J - alpha I - Lambda)

Backward, for cotangents ``(g_xi', g_u)``, ``s = dt g_xi'``::

    g_JR   = sum_B s grad^T,            g_grad = JR^T s + sum_{e : row(e) = i} g_e g_u,col(e)
    g_g_e  = sum_B (s_row(e) y_col(e) + grad_row(e) g_u,col(e)),
    g_y_j  = sum_{e : col(e) = j} g_e . s_row(e)
    g_K    = sum_B (t g_grad^T + g_z xi^T),   g_z = phi''(z) * (K g_grad),   g_b = sum_B g_z
    g_xi   = g_xi' + K^T g_z

Not differentiable twice (``once_differentiable``); the ``"mlp"`` Hamiltonian, ``m > 1`` and the
discrete-gradient step use the generic autograd path.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from .hamiltonians import LogCoshHamiltonian, QuadraticHamiltonian

__all__ = [
    "AffineEulerStep",
    "FUSED_KINDS",
    "fused_kind",
    "euler_forward",
    "euler_vjp",
    "parameter_grads",
]

FUSED_KINDS = ("logcosh", "quadratic")


def fused_kind(controller) -> str | None:
    """``"logcosh"`` or ``"quadratic"`` if ``controller``'s Euler step can run fused, else ``None``.

    The fused step needs one of those Hamiltonians (closed-form ``phi'`` and ``phi''``) and a
    scalar input per agent (``input_dim == 1``).
    """
    if controller.input_dim != 1:
        return None
    return {LogCoshHamiltonian: "logcosh", QuadraticHamiltonian: "quadratic"}.get(
        type(controller.H)
    )


def euler_forward(xi, y, jr, g, k, b, row, col, dt, kind):
    """Forward of the fused step: ``(xi_next, u, saved)``, ``saved`` for :func:`euler_vjp`.

    ``xi``: (*B, N, n); ``y``: (*B, N, 1); returns ``xi_next`` (*B, N, n), ``u`` (*B, N, 1).
    """
    z = (k * xi.unsqueeze(-2)).sum(-1)
    if b is not None:
        z = z + b
    t = torch.tanh(z) if kind == "logcosh" else z
    grad = (k * t.unsqueeze(-1)).sum(-2)
    ge = g[..., 0]  # (E_c, n)
    y_col = y[..., 0].index_select(-1, col)  # (*B, E_c)
    u = y_col.new_zeros(grad.shape[:-1]).index_add_(
        -1, col, (ge * grad.index_select(-2, row)).sum(-1)
    )
    inj = _sum_into_agents(ge.T * y_col.unsqueeze(-2), row, grad.shape[-2])
    xi_next = xi + dt * ((jr * grad.unsqueeze(-2)).sum(-1) + inj)
    return xi_next, u.unsqueeze(-1), (xi, t, grad, y_col)


def euler_vjp(saved, g_xi_next, g_u, jr, g, k, row, col, dt, kind, need_y=True):
    """State part of the vector-Jacobian product of :func:`euler_forward` (module docstring).

    Returns ``(g_xi, g_y, factors)``: the cotangents of ``xi`` and ``y`` (``None`` unless
    ``need_y``), and the per-step factors from which :func:`parameter_grads` forms the parameter
    cotangents. Keeping those apart lets a rollout form them once for all its steps.
    """
    xi, t, grad, y_col = saved
    ge = g[..., 0]
    if g_xi_next is None:
        g_xi_next = torch.zeros_like(grad)
    s = dt * g_xi_next
    g_grad = (jr * s.unsqueeze(-1)).sum(-2)
    s_row = s.index_select(-2, row)  # (*B, E_c, n)
    gu_col = None
    if g_u is not None:
        gu_col = g_u[..., 0].index_select(-1, col)  # (*B, E_c)
        g_grad = g_grad + _sum_into_agents(ge.T * gu_col.unsqueeze(-2), row, grad.shape[-2])
    g_y = None
    if need_y:
        g_y = y_col.new_zeros(grad.shape[:-1]).index_add_(-1, col, (ge * s_row).sum(-1))
        g_y = g_y.unsqueeze(-1)
    g_z = (k * g_grad.unsqueeze(-2)).sum(-1)
    if kind == "logcosh":
        g_z = g_z * (1 - t * t)
    g_xi = g_xi_next + (k * g_z.unsqueeze(-1)).sum(-2)
    return g_xi, g_y, (s, s_row, gu_col, g_grad, g_z)


def parameter_grads(saved, factors, has_bias, row, n_batch_dims):
    """Cotangents ``(g_jr, g_g, g_k, g_b)`` of the parameters, summed over the batch dimensions.

    ``saved`` and ``factors`` are those of :func:`euler_forward` / :func:`euler_vjp`, for one step
    or stacked over the steps of a rollout (then the time dimension counts as a batch dimension).
    """
    xi, t, grad, y_col = saved
    s, s_row, gu_col, g_grad, g_z = factors
    batch = tuple(range(n_batch_dims))
    g_jr = (s.unsqueeze(-1) * grad.unsqueeze(-2)).sum(batch)
    g_g = s_row * y_col.unsqueeze(-1)
    if gu_col is not None:
        g_g = g_g + grad.index_select(-2, row) * gu_col.unsqueeze(-1)
    g_g = g_g.sum(batch).unsqueeze(-1)
    g_k = (t.unsqueeze(-1) * g_grad.unsqueeze(-2) + g_z.unsqueeze(-1) * xi.unsqueeze(-2)).sum(batch)
    g_b = g_z.sum(batch) if has_bias else None
    return g_jr, g_g, g_k, g_b


class AffineEulerStep(torch.autograd.Function):
    """One Euler step ``(xi, y) -> (xi', u)`` of eq. (Controller); see the module docstring."""

    @staticmethod
    def forward(ctx, xi, y, jr, g, k, b, row, col, dt, kind):
        """See :func:`euler_forward`."""
        xi_next, u, saved = euler_forward(xi, y, jr, g, k, b, row, col, dt, kind)
        ctx.save_for_backward(*saved, jr, g, k, row, col)
        ctx.consts = (dt, kind)
        ctx.has_bias = b is not None
        ctx.y_shape = y.shape
        return xi_next, u

    @staticmethod
    @once_differentiable
    def backward(ctx, g_xi_next, g_u):
        """:func:`euler_vjp` and :func:`parameter_grads` for one step."""
        *saved, jr, g, k, row, col = ctx.saved_tensors
        need_y = ctx.needs_input_grad[1]
        g_xi, g_y, factors = euler_vjp(
            saved, g_xi_next, g_u, jr, g, k, row, col, *ctx.consts, need_y=need_y
        )
        if g_y is not None and g_y.shape != ctx.y_shape:
            g_y = g_y.sum_to_size(ctx.y_shape)
        g_jr, g_g, g_k, g_b = parameter_grads(saved, factors, ctx.has_bias, row, g_xi.dim() - 2)
        return g_xi, g_y, g_jr, g_g, g_k, g_b, None, None, None, None


def _sum_into_agents(values_t: Tensor, index: Tensor, n_agents: int) -> Tensor:
    """``out[..., i, :] = sum_{e : index[e] = i} values[..., e, :]`` from ``values_t`` (*B, n, E).

    The sum runs along the last dimension (``index_add`` there is several times faster on CPU than
    along ``-2``); the result is returned as a ``(*B, N, n)`` view.
    """
    out = values_t.new_zeros(values_t.shape[:-1] + (n_agents,))
    return out.index_add_(-1, index, values_t).transpose(-1, -2)

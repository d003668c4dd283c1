r"""Forward-Euler step of the pH controller with a hand-written backward pass.

Training a controller by backpropagation through a rollout replays every tensor operation of every
step; for ``N = 64`` agents the cost is per-operation overhead, not arithmetic. For the Hamiltonians
of the form ``H_i = c_i sum_r phi(z_r)``, ``z = K_i xi_i + b_i`` (``"logcosh"``: ``phi' = tanh``;
``"quadratic"``: ``phi' = z``) and a scalar input per agent (``m = 1``), :class:`AffineEulerStep` is
the Euler step of eq. (Controller) as ONE autograd node with a closed-form vector-Jacobian product.
It computes the same numbers as ``PortHamiltonianController.step(..., method="euler")`` through the
generic path (a test checks values and, with ``gradcheck``, gradients); the parameters keep their
meaning, so every structural guarantee is unchanged.

Forward (per agent ``i``; ``E_c`` communication blocks ``g_e = G_{row(e), col(e)}``, each ``n x 1``)::

    z = K xi + b,   t = phi'(z),   grad = c K^T t,  c = exp(s)          (dH/dxi, closed form)
    u_j   = sum_{e : col(e) = j} g_e . grad_row(e)                       (u = G^T dH/dxi)
    inj_i = sum_{e : row(e) = i} g_e y_col(e)                            (G y)
    xi'   = xi + dt (JR grad + inj)                                      (JR = J - alpha I - Lambda)

The amplitude ``c_i = exp(s_i)`` is 1 (``s = None``) unless the Hamiltonian learns it.
Backward, for cotangents ``(g_xi', g_u)``, ``sx = dt g_xi'``::

    g_JR   = sum_B sx grad^T,           g_grad = JR^T sx + sum_{e : row(e) = i} g_e g_u,col(e)
    g_g_e  = sum_B (sx_row(e) y_col(e) + grad_row(e) g_u,col(e)),
    g_y_j  = sum_{e : col(e) = j} g_e . sx_row(e)
    g_K    = sum_B (c t g_grad^T + g_z xi^T),   g_z = c phi''(z) * (K g_grad),   g_b = sum_B g_z
    g_s    = sum_B grad . g_grad
    g_xi   = g_xi' + K^T g_z

The three block-sparse products with ``G`` (``u``, ``G y`` and, in the backward pass, the same two
with the cotangents) are sparse-dense matrix products with ``G`` in CSR form, and its cotangent
``g_g_e`` is a sampled dense-dense product on ``G``'s pattern (:class:`BlockOps`): ``O(|E_c| M)``
work and no edge-sized temporaries, where gathering ``grad_row(e)`` and ``y_col(e)`` for every
block would move ``|E_c| M n`` numbers per product.

Not differentiable twice (``once_differentiable``); the ``"mlp"`` Hamiltonian, ``m > 1`` and the
discrete-gradient step use the generic autograd path.
"""

from __future__ import annotations

import warnings
import weakref

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from .hamiltonians import LogCoshHamiltonian, QuadraticHamiltonian

__all__ = [
    "AffineEulerStep",
    "BlockOps",
    "BlockPattern",
    "structure_ops",
    "FUSED_KINDS",
    "fused_kind",
    "euler_forward",
    "euler_vjp",
    "parameter_grads",
    "to_agent_major",
    "from_agent_major",
    "sum_into",
]

FUSED_KINDS = ("logcosh", "quadratic")


def fused_kind(controller) -> str | None:
    """``"logcosh"`` or ``"quadratic"`` if ``controller``'s Euler step can run fused, else ``None``.

    The fused step needs one of those Hamiltonians (closed-form ``phi'`` and ``phi''``) and a
    scalar input per agent (``input_dim == 1``).
    """
    if controller.input_dim != 1 or getattr(controller, "certified_euler_dt", None) is not None:
        return None
    return {LogCoshHamiltonian: "logcosh", QuadraticHamiltonian: "quadratic"}.get(
        type(controller.H)
    )


def to_agent_major(v: Tensor) -> Tensor:
    """``(*B, N, n) -> (N, M, n)`` with ``M = prod(B)`` (a view where possible)."""
    n_agents, width = v.shape[-2:]
    return v.reshape(-1, n_agents, width).transpose(0, 1)


def from_agent_major(v: Tensor, batch_shape) -> Tensor:
    """``(N, M, n) -> (*B, N, n)``, the inverse of :func:`to_agent_major`."""
    return v.transpose(0, 1).reshape(*batch_shape, *v.shape[::2])


def sum_into(values: Tensor, index: Tensor, n_agents: int) -> Tensor:
    """``out[i] = sum_{e : index[e] = i} values[e]`` along the leading (edge -> agent) dimension."""
    out = values.new_zeros((n_agents, *values.shape[1:]))
    return out.index_add_(0, index, values)


def _csr(crow: Tensor, cols: Tensor, values: Tensor, size: tuple[int, int]) -> Tensor:
    with warnings.catch_warnings():  # "sparse CSR support is in beta": the products used are stable
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, cols, values, size, check_invariants=False)


class BlockPattern:
    """The CSR layouts of ``G`` ``(N n, N)`` and ``G^T`` ``(N, N n)`` for blocks ``(row, col)``.

    Block ``e`` (``n x 1``) holds ``G[row(e) n + r, col(e)] = g_e[r]``. Built once per pattern
    (:meth:`of` caches it per ``row``/``col`` tensor pair): the CSR row pointers, column indices and
    the order of the ``|E_c| n`` block entries in each matrix.
    """

    _cache: dict = {}
    _CACHE_SIZE = 16

    def __init__(self, row: Tensor, col: Tensor, n: int, n_agents: int):
        device = row.device
        r = torch.arange(n, device=device)
        rows_g = (row[:, None] * n + r).reshape(-1)  # entry e n + r of the blocks, flattened
        cols_g = col.repeat_interleave(n)
        self.n, self.n_agents = n, n_agents
        wide = n_agents * n
        self.g_order = torch.argsort(rows_g * n_agents + cols_g)
        self.t_order = torch.argsort(cols_g * wide + rows_g)
        # int32 indices where they fit: with int64 ones the CPU product (MKL) converts both index
        # arrays at every call (benchmarks/kernels.py)
        idx = torch.int32 if max(rows_g.numel(), wide) < 2**31 - 1 else torch.int64
        self.g_crow = _row_pointers(rows_g, wide).to(idx)
        self.g_cols = cols_g.index_select(0, self.g_order).to(idx)
        self.t_crow = _row_pointers(cols_g, n_agents).to(idx)
        self.t_cols = rows_g.index_select(0, self.t_order).to(idx)

    @classmethod
    def of(cls, row: Tensor, col: Tensor, n: int, n_agents: int) -> BlockPattern:
        """The pattern of ``(row, col)``, from the cache when these tensors were seen before."""
        key = (id(row), id(col), row._version, col._version, n, n_agents, row.device)
        hit = cls._cache.get(key)
        if hit is not None and hit[0]() is row and hit[1]() is col:
            return hit[2]
        pattern = cls(row, col, n, n_agents)
        if len(cls._cache) >= cls._CACHE_SIZE:
            cls._cache.pop(next(iter(cls._cache)))
        cls._cache[key] = (weakref.ref(row), weakref.ref(col), pattern)
        return pattern


def _row_pointers(rows: Tensor, n_rows: int) -> Tensor:
    crow = torch.zeros(n_rows + 1, dtype=torch.long, device=rows.device)
    crow[1:] = torch.bincount(rows, minlength=n_rows).cumsum(0)
    return crow


class BlockOps:
    """The products with the block-sparse ``G`` of one set of blocks ``g`` ``(E_c, n, 1)``.

    Agent-major tensors (``(N, M, n)`` states, ``(N, M)`` scalar signals), as the fused step's:

    - :meth:`out`: ``u_j = sum_{e : col(e) = j} g_e . a_row(e)`` (``G^T a``);
    - :meth:`inj`: ``(G y)_i = sum_{e : row(e) = i} g_e y_col(e)``;
    - :meth:`outer`: ``sum_M a_row(e) b_col(e)`` for every block, ``(E_c, n, 1)`` (the cotangent
      of ``g_e`` of a term ``a . G b``).
    """

    def __init__(self, g: Tensor, row: Tensor, col: Tensor, n_agents: int):
        n = g.shape[1]
        p = self.pattern = BlockPattern.of(row, col, n, n_agents)
        values = g.detach().reshape(-1)
        wide = n_agents * n
        self.g = _csr(p.g_crow, p.g_cols, values.index_select(0, p.g_order), (wide, n_agents))
        self.gt = _csr(p.t_crow, p.t_cols, values.index_select(0, p.t_order), (n_agents, wide))

    def out(self, a: Tensor) -> Tensor:
        """``G^T a``: ``a`` ``(N, M, n)`` -> ``(N, M)``."""
        n_agents, m, n = a.shape
        return self.gt @ a.transpose(1, 2).reshape(n_agents * n, m)

    def inj(self, y: Tensor) -> Tensor:
        """``G y``: ``y`` ``(N, M)`` -> ``(N, M, n)`` (a transposed view)."""
        p = self.pattern
        return (self.g @ y).view(p.n_agents, p.n, y.shape[-1]).transpose(1, 2)

    def outer(self, a: Tensor, b: Tensor) -> Tensor:
        """``sum_M a_row(e) b_col(e)`` of every block: ``a`` ``(N, M, n)``, ``b`` ``(N, M)``."""
        p = self.pattern
        n_agents, m, n = a.shape
        dense = a.transpose(1, 2).reshape(n_agents * n, m)
        sampled = torch.sparse.sampled_addmm(self.g, dense, b.T, beta=0.0).values()
        out = torch.empty_like(sampled).index_copy_(0, p.g_order, sampled)
        return out.view(-1, n, 1)


def structure_ops(structure, row: Tensor, col: Tensor, n_agents: int) -> BlockOps:
    """The :class:`BlockOps` of a controller's ``structure`` (``PHStructure``), built on first use.

    Kept in ``structure.cache``, keyed on ``g``'s version counter (``g`` may be the parameter
    itself, changed in place between steps): every step of a rollout that shares the structure
    shares the CSR matrices too.
    """
    g = structure.g
    key = ("block_ops", id(g), g._version, id(row), id(col))
    ops = structure.cache.get(key)
    if ops is None:
        ops = structure.cache[key] = BlockOps(g, row, col, n_agents)
    return ops


def _amplitude(s: Tensor | None) -> Tensor | None:
    """``c = exp(s)`` shaped ``(N, 1, 1)`` for the agent-major layout, or ``None``."""
    return None if s is None else torch.exp(s)[:, None, None]


def euler_forward(xi, y, jr, g, k, b, s, row, col, dt, kind, ops=None):
    """Forward of the fused step in the agent-major layout: ``(xi_next, u, saved)``.

    ``s``: the log-amplitudes ``(N,)`` of the Hamiltonian, or ``None`` (amplitude 1).
    ``xi``: ``(N, M, n)``; ``y``: ``(N, M)`` (``M`` batch entries); returns ``xi_next`` ``(N, M, n)``,
    ``u`` ``(N, M)`` and ``saved`` for :func:`euler_vjp` / :func:`parameter_grads`. Every per-agent
    product is one batched matrix multiplication over the agents, every product with ``G`` one
    sparse product (``ops``: the :class:`BlockOps` of ``g``, built here if ``None``).
    """
    n_agents = xi.shape[0]
    ops = BlockOps(g, row, col, n_agents) if ops is None else ops
    k_t = k.transpose(-1, -2)
    z = torch.bmm(xi, k_t) if b is None else torch.baddbmm(b.unsqueeze(1), xi, k_t)
    t = torch.tanh(z) if kind == "logcosh" else z
    grad = torch.bmm(t, k)  # K^T t
    amp = _amplitude(s)
    if amp is not None:
        grad = grad * amp
    u = ops.out(grad)
    y = y.contiguous()
    xi_next = torch.add(xi, torch.baddbmm(ops.inj(y), grad, jr.transpose(-1, -2)), alpha=dt)
    return xi_next, u, (xi, t, grad, y)


def euler_vjp(saved, g_xi_next, g_u, jr, g, k, s, row, col, dt, kind, ops=None):
    """State part of the vector-Jacobian product of :func:`euler_forward` (module docstring).

    Agent-major like the forward: ``g_xi_next`` ``(N, M, n)`` (or ``None``), ``g_u`` ``(N, M)`` (or
    ``None``). Returns ``(g_xi, g_y, factors)``; ``factors`` feed :func:`parameter_grads`, which a
    rollout calls once for all its steps. ``ops``: as in :func:`euler_forward`.
    """
    xi, t, grad, y = saved
    ops = BlockOps(g, row, col, xi.shape[0]) if ops is None else ops
    if g_xi_next is None:
        g_xi_next = torch.zeros_like(grad)
    sx = dt * g_xi_next
    g_grad = torch.bmm(sx, jr)  # JR^T sx
    if g_u is not None:
        g_u = g_u.contiguous()
        g_grad = g_grad + ops.inj(g_u)
    g_y = ops.out(sx)
    amp = _amplitude(s)
    g_grad_k = g_grad if amp is None else g_grad * amp  # cotangent of K^T t
    g_z = torch.bmm(g_grad_k, k.transpose(-1, -2))  # c K g_grad
    if kind == "logcosh":
        g_z = g_z * (1 - t * t)
    g_xi = torch.baddbmm(g_xi_next, g_z, k)  # + K^T g_z
    g_grad_s = None if amp is None else g_grad  # only the amplitude's cotangent needs it
    return g_xi, g_y, (sx, g_u, g_grad_k, g_z, g_grad_s)


def parameter_grads(saved, factors, has_bias, ops):
    """Cotangents ``(g_jr, g_g, g_k, g_b, g_s)`` of the parameters, summed over the batch dimension.

    ``saved`` and ``factors`` come from :func:`euler_forward` / :func:`euler_vjp`, for one step or
    concatenated along the batch dimension (``dim=1``) over the steps of a rollout; ``ops``: the
    :class:`BlockOps` of the blocks. ``g_s`` is ``None`` without a learned amplitude.
    """
    xi, t, grad, y = saved
    sx, g_u, g_grad_k, g_z, g_grad_s = factors
    g_jr = torch.bmm(sx.transpose(1, 2), grad)
    g_g = ops.outer(sx, y)
    if g_u is not None:
        g_g = g_g + ops.outer(grad, g_u)
    g_k = torch.baddbmm(torch.bmm(t.transpose(1, 2), g_grad_k), g_z.transpose(1, 2), xi)
    g_b = g_z.sum(1) if has_bias else None
    g_s = None if g_grad_s is None else (grad * g_grad_s).sum((1, 2))  # d grad / d s = grad
    return g_jr, g_g, g_k, g_b, g_s


class AffineEulerStep(torch.autograd.Function):
    """One Euler step ``(xi, y) -> (xi', u)`` of eq. (Controller); see the module docstring."""

    @staticmethod
    def forward(ctx, xi, y, jr, g, k, b, s, row, col, dt, kind, ops=None):
        """``xi``: (*B, N, n), ``y``: (*B, N, 1) -> ``xi'`` (*B, N, n), ``u`` (*B, N, 1).

        ``ops``: the :class:`BlockOps` of ``g`` (:func:`structure_ops`), built here if ``None``.
        """
        batch = xi.shape[:-2]
        xi_am = to_agent_major(xi)
        y_am = to_agent_major(y)[..., 0]
        ops = BlockOps(g, row, col, xi_am.shape[0]) if ops is None else ops
        xi_next, u, saved = euler_forward(xi_am, y_am, jr, g, k, b, s, row, col, dt, kind, ops)
        ctx.ops = ops
        ctx.save_for_backward(*saved, jr, g, k, s, row, col)
        ctx.consts = (dt, kind)
        ctx.has_bias = b is not None
        ctx.batch = batch
        return from_agent_major(xi_next, batch), from_agent_major(u.unsqueeze(-1), batch)

    @staticmethod
    @once_differentiable
    def backward(ctx, g_xi_next, g_u):
        """:func:`euler_vjp` and :func:`parameter_grads` for one step."""
        *saved, jr, g, k, s, row, col = ctx.saved_tensors
        g_xi_am = None if g_xi_next is None else to_agent_major(g_xi_next)
        g_u_am = None if g_u is None else to_agent_major(g_u)[..., 0]
        ops = ctx.ops
        g_xi, g_y, factors = euler_vjp(
            saved, g_xi_am, g_u_am, jr, g, k, s, row, col, *ctx.consts, ops=ops
        )
        g_jr, g_g, g_k, g_b, g_s = parameter_grads(saved, factors, ctx.has_bias, ops)
        g_y = from_agent_major(g_y.unsqueeze(-1), ctx.batch) if ctx.needs_input_grad[1] else None
        g_xi = from_agent_major(g_xi, ctx.batch)
        return g_xi, g_y, g_jr, g_g, g_k, g_b, g_s, None, None, None, None, None

r"""The Newton iterations of the fast discrete-gradient step as one compiled kernel (opt-in).

At ``N = 64`` the step of :mod:`ph_policy.discrete_affine` is bound by per-operation overhead:
about 300 tensor operations and 20 reads to the host per step, for a few hundred numbers. This
module writes the same Newton iteration for ``n = 2`` with every ``2 x 2`` product spelt out
element by element and no value read back to the host, so that ``torch.compile`` (inductor: C++ on
the CPU, Triton on CUDA) turns a whole round of iterations into a few fused loops.

Equation and notation as in :mod:`ph_policy.discrete_affine` (eq. DG, ``F(x) = x - base - q @ p_t``,
``dF/dx = I + q_z @ pk``, the adjugate ``I + q_z @ pk_adj``). One call of :func:`newton_round`
runs :data:`ROUND` undamped Newton iterations from ``x0`` (for a convex ``H`` the step's solution
is unique and the Jacobian never singular) and returns the final iterate with its per-agent
residual ``|F_i|_inf`` and the reference solver's per-agent bound (same ``tol``, same relative
magnitude, same rounding floor: :func:`ph_policy.discrete._threshold`). Both branches of every
``where`` are evaluated (no host read); the values are those of
:func:`ph_policy.discrete_affine.quotient` and :func:`~ph_policy.discrete_affine.slope` up to the
rounding of the fused arithmetic.

:func:`solve` reads the result once per round: accepted when every agent is within its bound,
another round from the reached iterate otherwise (at most :data:`MAX_ROUNDS`), and ``None`` when
some iterate is not finite or the rounds are used up; the caller then runs the safeguarded solver
from the start (line search, continuation, halving), so the returned step is always one that
meets the bound, and the certificate is unchanged. Undamped Newton can overshoot where that
solver's line search is needed (large states on stiff parameters); such steps pay for both.

Compilation happens once per shape, dtype and device (about 10 s on a 2-core CPU; inductor keeps
the compiled code on disk, so a later process with the same shapes loads it in about a second).
It is off by default: :func:`compile_solver` turns it on (``TrainConfig(compile=True)``,
``--compile`` on the command line).
"""

from __future__ import annotations

import torch
from torch import Tensor

from .hamiltonians import log_cosh

__all__ = ["compile_solver", "solver_compiled", "newton_round", "solve", "ROUND", "MAX_ROUNDS"]

ROUND = 4
"""Newton iterations per compiled call: 1-2 reach the bound from ``x = xi`` with trained
parameters, 3-5 with random ones (a second round, one more read, where more are needed)."""

MAX_ROUNDS = 4
"""Rounds before the step is handed to the safeguarded solver."""

_STATE: dict = {"enabled": False, "fn": None}


def compile_solver(enabled: bool = True) -> None:
    """Turn the compiled Newton kernel of the fast discrete-gradient step on (or off).

    Applies to every ``n = 2`` logcosh or quadratic controller in this process (the per-step
    path, the fused training loop and evaluation alike). Raises the dynamo recompile limit to 64
    so that a study's few shapes (training, validation and test batches, several graphs) all stay
    compiled.
    """
    _STATE["enabled"] = bool(enabled)
    if enabled and _STATE["fn"] is None:
        import torch._dynamo.config as dynamo_config

        dynamo_config.recompile_limit = max(dynamo_config.recompile_limit, 64)
        _STATE["fn"] = torch.compile(newton_round, dynamic=False, fullgraph=True)


def solver_compiled() -> bool:
    """Whether :func:`compile_solver` is on."""
    return bool(_STATE["enabled"])


def _lin(v: Tensor, m: Tensor) -> Tensor:
    """``v @ m`` per agent for ``v`` ``(N, M, 2)`` and ``m`` ``(N, 2, c)``, element by element."""
    return v[..., 0:1] * m[:, None, 0, :] + v[..., 1:2] * m[:, None, 1, :]


def _quotient(z0: Tensor, z: Tensor, lc0: Tensor, kind: str) -> tuple[Tensor, Tensor]:
    """``(q, q_z)`` of eq. (DG) at ``z``: both branches evaluated, selected elementwise."""
    if kind == "quadratic":
        return 0.5 * (z0 + z), torch.full_like(z, 0.5)
    h = 0.5 * (z - z0)
    t = torch.tanh(z - h)  # tanh of the midpoint
    small = h.abs() <= 0.5
    hn = torch.where(small, h, 0.0)
    zero = hn == 0
    u = t * torch.tanh(hn)
    artanh = 0.5 * torch.log1p(2.0 * u / (1.0 - u))  # inductor's atanh cancels at small u
    near = torch.where(zero, t, artanh / torch.where(zero, 1.0, hn))
    far = (log_cosh(z) - lc0) / torch.where(small, 1.0, 2.0 * h)
    q = torch.where(small, near, far)
    delta = torch.finfo(z.dtype).eps ** 0.25
    tiny = h.abs() < delta
    series = 0.5 * (1.0 - t * t) * (1.0 - (2.0 / 3.0) * h * t + (h * h / 6.0) * (6.0 * t * t - 2.0))
    q_z = torch.where(tiny, series, (torch.tanh(z) - q) / torch.where(tiny, 1.0, 2.0 * h))
    return q, q_z


def newton_round(x0, xi, gy, k, b, amp, p_t, pk, pk_adj, dt, tol, kind: str):
    """:data:`ROUND` Newton iterations from ``x0`` (agent-major ``(N, M, 2)``; no host read).

    ``dt`` and ``tol`` are 0-dimensional tensors (so that a new value does not recompile);
    ``b`` is ``(N, 1, 2)`` or ``None``, ``amp`` the amplitudes ``c = exp(s)`` ``(N, 1, 1)`` or
    ``None``. Returns ``(x, q, q_z, gbar, err, thr, summary)``: the iterate, the quotient and its slope at
    it, ``gbar = c K^T q``, the per-agent ``|F_i|_inf``, the per-agent bound, and
    ``[max |F_i|_inf, some agent above its bound]``.
    """

    def affine(v):  # K v + b
        z = v[..., 0:1] * k[:, None, :, 0] + v[..., 1:2] * k[:, None, :, 1]
        return z if b is None else z + b

    z0 = affine(xi)
    base = xi + dt * gy
    lc0 = log_cosh(z0) if kind == "logcosh" else z0
    x = x0
    for it in range(ROUND + 1):
        q, q_z = _quotient(z0, affine(x), lc0, kind)
        drift = _lin(q, p_t)
        f = x - base - drift
        jac = _lin(q_z, pk)
        j00, j11 = jac[..., 0] + 1.0, jac[..., 3] + 1.0
        if it == ROUND:
            break
        adj = _lin(q_z, pk_adj)
        a00, a11 = adj[..., 0] + 1.0, adj[..., 3] + 1.0
        det = j00 * a00 + jac[..., 1] * adj[..., 2]
        d0 = (a00 * f[..., 0] + adj[..., 1] * f[..., 1]) / det
        d1 = (adj[..., 2] * f[..., 0] + a11 * f[..., 1]) / det
        x = x - torch.stack([d0, d1], -1)
    err = f.abs().amax(-1)
    ax = x.abs()
    fixed = torch.maximum(xi.abs(), dt * gy.abs()).amax(-1)
    mag = torch.maximum(fixed, torch.maximum(ax, drift.abs()).amax(-1))
    row0 = j00.abs() + jac[..., 1].abs()
    row1 = jac[..., 2].abs() + j11.abs()
    floor = 64 * torch.finfo(x.dtype).eps * torch.maximum(row0, row1) * ax.amax(-1)
    thr = tol * (1.0 + mag) + floor
    gbar = q[..., 0:1] * k[:, None, 0, :] + q[..., 1:2] * k[:, None, 1, :]  # K^T q
    # the worst residual and whether some agent misses its bound (NaN included), read at once
    summary = torch.stack([err.amax(), (~(err <= thr)).any().to(err.dtype)])
    return x, q, q_z, gbar if amp is None else gbar * amp, err, thr, summary


def solve(c, xi: Tensor, gy: Tensor, tol: float):
    """Compiled rounds from ``x = xi``: ``(x, q, q_z, gbar, err, thr, emax, iterations)``.

    ``c``: the step's :class:`~ph_policy.discrete_affine.StepConstants` (``n = 2``). ``None`` when
    the kernel is off, does not apply, or did not bring every agent within its bound (the caller
    then solves the step with the safeguarded solver).
    """
    fn = _STATE["fn"]
    if not _STATE["enabled"] or fn is None or c.n != 2 or xi.numel() == 0:
        return None
    scalars = c.__dict__.setdefault("kernel_scalars", {})  # 0-d tensors, made once per step size
    key = (xi.dtype, xi.device, tol)
    if key not in scalars:
        scalars[key] = tuple(torch.tensor(v, dtype=xi.dtype, device=xi.device) for v in (c.dt, tol))
    dt, tol_t = scalars[key]
    xi, gy = xi.contiguous(), gy.contiguous()  # one compiled kernel per shape, not per layout
    x = xi
    for r in range(MAX_ROUNDS):
        out = fn(x, xi, gy, c.k, c.b, c.amp, c.p_t, c.pk, c.pk_adj, dt, tol_t, c.kind)
        emax, bad = out[6].tolist()  # the one read of a round
        if not bad:
            return (*out[:6], emax, ROUND * (r + 1))
        if emax != emax or emax == float("inf"):
            return None
        x = out[0]
    return None

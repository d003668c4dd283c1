r"""Fast discrete-gradient step for the affine Hamiltonians: closed-form Newton and backward.

:func:`ph_policy.discrete.discrete_gradient_step` is the reference solver: it works for every
Hamiltonian, builds the per-agent Jacobian from ``n`` autograd passes and differentiates through
one extra residual evaluation. For ``H_i = c_i sum_r phi(z_r)``, ``z = K_i xi_i + b_i``
(``"logcosh"``: ``phi = log cosh``; ``"quadratic"``: ``phi = z^2 / 2``, ``c_i = 1``) everything it
needs has a closed form, and this module computes the *same* step (the solution of the same
equation, to the same tolerance) with a fraction of the operations.

Equation (per agent ``i``, ``y_k`` held; see :mod:`ph_policy.discrete` for the derivation)::

    F(x) = x - xi - dt [ (J - R) gbar(xi, x) + G y ] = 0,    gbar = c K^T q(z0, z),
    z0 = K xi + b,  z = K x + b,  q_r = (phi(z_r) - phi(z0_r)) / (z_r - z0_r)       (eq. DG)

With ``P = c (J - R) K^T`` (one ``n x n`` matrix per agent, fixed over the step) and
``base = xi + dt G y``::

    F(x)  = x - base - dt P q,          dF/dx = I - dt P diag(q_z) K,

where ``q_z = dq_r/dz_r`` is the slope of the divided difference in its second argument,
``(phi'(z) - q) / (z - z0)``; for ``|z - z0| < 2 delta`` (``delta = eps_mach^(1/4)``) it is taken
from its Taylor series about the midpoint ``m`` (``h = (z - z0) / 2``, ``s = phi''(m)``)::

    q_z = s / 2 [1 - (2/3) h t + (h^2 / 6)(6 t^2 - 2)] + O(h^3)      (logcosh, t = tanh m),

which balances the series' truncation error against the cancellation of the quotient (both about
``eps_mach^(3/4)``). For the quadratic ``q_z = 1/2``.

Newton (forward, no autograd): from ``x = xi``; at every iterate the per-agent residual is compared
with the reference solver's convergence bound (same ``tol``, same relative magnitude, same rounding
floor); the Newton direction solves the ``n x n`` systems in closed form (``n <= 2``) or with one
batched ``torch.linalg.solve``; the step is safeguarded by a per-agent backtracking on
``|F_i|^2`` that costs nothing when the full step is accepted (its residual is the next
iteration's). The solver synchronises with the host once per iteration (the convergence test).
If some agent has not converged after ``max_iter`` iterations, or its line search stalls, the
step is handed to the reference solver (continuation, then halving of the period).

Backward (implicit function theorem, closed form). With ``x*`` the solution, ``Jf = dF/dx(x*)``,
cotangents ``(lam_x, lam_u)`` of ``(xi_{k+1}, u_k = G^T gbar(xi_k, xi_{k+1}))`` and
``w = G lam_u``::

    lam   = lam_x + c K^T (q_z * (K w))            (u depends on x* through gbar)
    Jf^T mu = lam,   nu = dt mu                     (d x*/d p = -Jf^{-1} dF/dp)
    gam   = (J - R)^T nu + w                        (cotangent of gbar at fixed x*)
    g_JR  = sum_B nu gbar^T,   g_y = G^T nu,   g_G_e = sum_B (nu_row y_col^T + gbar_row lam_u,col^T)
    rho   = c K gam,  rho0 = rho * q_z0,  rho1 = rho * q_z
    g_K   = sum_B (c q gam^T + rho0 xi^T + rho1 x*^T),  g_b = sum_B (rho0 + rho1),
    g_s   = sum_B gam . gbar                        (c = exp(s))
    g_xi  = mu + K^T rho0

``q_z0 = dq_r/dz0_r`` is the slope in the first argument (the same formula with the arguments
swapped). The whole step is one autograd node (:class:`DiscreteGradientStep`); it is exact
backpropagation through the solution map (not through the iterations) and a test compares it with
the reference solver's gradient.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from . import dg_kernel
from .euler_step import BlockOps, from_agent_major, structure_ops, sum_into, to_agent_major
from .hamiltonians import LogCoshHamiltonian, QuadraticHamiltonian, log_cosh

__all__ = [
    "DiscreteGradientStep",
    "block_ops",
    "StepConstants",
    "dg_kind",
    "dg_parameter_grads",
    "dg_vjp",
    "divided_difference",
    "fast_step",
    "quotient",
    "slope",
    "slope_first",
    "solve_step",
    "step_report",
]


def dg_kind(controller) -> str | None:
    """``"logcosh"`` or ``"quadratic"`` when the fast step applies to ``controller``, else ``None``."""
    if getattr(controller, "certified_euler_dt", None) is not None:  # an Euler-only controller
        return None
    return {LogCoshHamiltonian: "logcosh", QuadraticHamiltonian: "quadratic"}.get(
        type(controller.H)
    )


def _series_delta(dtype: torch.dtype) -> float:
    return torch.finfo(dtype).eps ** 0.25


def quotient(z0: Tensor, z: Tensor, kind: str, log_cosh_z0=None) -> Tensor:
    """``q(z0, z)`` of eq. (DG), elementwise (``phi'(z0)`` where ``z = z0``).

    The values of :func:`ph_policy.hamiltonians.log_cosh_divided_difference` (the same formula on
    each branch), so this step solves the reference solver's equation; branches that no entry
    needs (the far quotient, exact zeros) are skipped. ``log_cosh_z0``: a callable that returns
    ``log_cosh(z0)`` (a solver's iterations share ``z0`` and compute it once), or ``None``.
    """
    if kind == "quadratic":
        return 0.5 * (z0 + z)
    h = 0.5 * (z - z0)
    t = torch.tanh(z - h)  # tanh of the midpoint
    ah = h.abs()
    lo, hi = (float(v) for v in torch.aminmax(ah))
    small = None if hi <= 0.5 else ah <= 0.5
    hn = h if small is None else torch.where(small, h, 0.0)
    if lo == 0:  # exact zeros (at x = xi, or K_r. (x - xi) = 0): q = phi'(m), a safe divisor
        zero = ah == 0
        q = torch.where(zero, t, torch.atanh(t * torch.tanh(hn)) / torch.where(zero, 1.0, h))
    else:
        q = torch.atanh(t * torch.tanh(hn)) / h
    if small is not None:
        far_den = torch.where(small, 1.0, 2.0 * h)
        lc0 = log_cosh(z0) if log_cosh_z0 is None else log_cosh_z0()
        q = torch.where(small, q, (log_cosh(z) - lc0) / far_den)
    return q


def divided_difference(z0: Tensor, z: Tensor, kind: str) -> tuple[Tensor, Tensor]:
    """``q(z0, z)`` of eq. (DG) and its slope ``q_z = dq/dz`` (module docstring), elementwise."""
    q = quotient(z0, z, kind)
    return q, slope(z0, z, q, kind)


def slope(z0: Tensor, z: Tensor, q: Tensor, kind: str) -> Tensor:
    """``q_z = dq/dz``: ``(phi'(z) - q) / (z - z0)``, the midpoint series where ``|z - z0| < 2 delta``."""
    if kind == "quadratic":
        return torch.full_like(q, 0.5)
    return _slope(0.5 * (z - z0), torch.tanh(0.5 * (z0 + z)), torch.tanh(z), q)


def slope_first(z0: Tensor, z: Tensor, q: Tensor, kind: str) -> Tensor:
    """``q_z0 = dq/dz0``: the slope in the first argument (``q`` is symmetric in its arguments)."""
    if kind == "quadratic":
        return torch.full_like(q, 0.5)
    return _slope(0.5 * (z0 - z), torch.tanh(0.5 * (z0 + z)), torch.tanh(z0), q)


def _slope(h: Tensor, t: Tensor, tanh_end: Tensor, q: Tensor) -> Tensor:
    """``(tanh(end) - q) / (2 h)``, or the midpoint series where ``|h| < delta``.

    ``h`` is the half-difference from the fixed argument to ``end`` (the one differentiated) and
    ``t = tanh`` of the midpoint. Series: ``s/2 [1 - (2/3) h t + (h^2/6)(6 t^2 - 2)]``,
    ``s = 1 - t^2`` (module docstring).
    """
    delta = _series_delta(h.dtype)
    tiny = h.abs() < delta
    if not bool(tiny.any()):
        return (tanh_end - q) / (2.0 * h)
    s = 1.0 - t * t
    series = 0.5 * s * (1.0 - (2.0 / 3.0) * h * t + (h * h / 6.0) * (6.0 * t * t - 2.0))
    return torch.where(tiny, series, (tanh_end - q) / torch.where(tiny, 1.0, 2.0 * h))


class StepConstants:
    """What the step needs of the parameters and ``dt``, computed once per rollout.

    With ``P = c (J - R) K^T``: ``p_t = dt P^T`` (so ``dt (J - R) gbar = q @ p_t``), and the
    Jacobian ``dF/dx = I - dt P diag(q_z) K = I + q_z @ pk`` flattened to ``n^2`` entries, with
    ``pk[r] = -dt P_:r K_r:``; for ``n = 2`` also its adjugate ``adj(dF/dx) = I + q_z @ pk_adj``
    (the adjugate of a ``2 x 2`` matrix is linear in it).
    """

    def __init__(self, jr, k, b, s, dt, kind):
        n = k.shape[-1]
        self.n, self.dt, self.kind, self.params = n, dt, kind, (jr, k, b, s)
        self.k, self.k_t = k, k.transpose(-1, -2)
        self.b = None if b is None else b.unsqueeze(1)
        self.amp = None if s is None else torch.exp(s)[:, None, None]  # (N, 1, 1)
        p = torch.bmm(jr, self.k_t)
        if self.amp is not None:
            p = p * self.amp
        self.p_t = dt * p.transpose(-1, -2)
        self.pk = (-dt * p.transpose(-1, -2).unsqueeze(-1) * k.unsqueeze(-2)).reshape(-1, n, n * n)
        self.eye = torch.eye(n, dtype=k.dtype, device=k.device).reshape(1, 1, n * n)
        self.pk_adj = None
        if n == 2:
            sign = torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=k.dtype, device=k.device)
            self.pk_adj = self.pk[..., [3, 1, 2, 0]] * sign

    @staticmethod
    def of(structure, k, b, s, dt, kind) -> StepConstants:
        """The constants for ``structure`` (cached on it, keyed on ``dt`` and the parameters)."""
        key = ("dg", float(dt), kind) + tuple(
            None if t is None else (id(t), t._version) for t in (k, b, s)
        )
        consts = structure.cache.get(key)
        if consts is None:
            with torch.no_grad():
                jr, kd, bd, sd = (
                    None if t is None else t.detach() for t in (structure.jr, k, b, s)
                )
                consts = StepConstants(jr, kd, bd, sd, dt, kind)
            structure.cache[key] = consts
        return consts

    def affine(self, x: Tensor) -> Tensor:
        """``z = K x + b`` (agent-major)."""
        return torch.bmm(x, self.k_t) if self.b is None else torch.baddbmm(self.b, x, self.k_t)

    def jacobian(self, q_z: Tensor) -> Tensor:
        """``dF/dx`` flattened, ``(N, M, n^2)``."""
        return torch.baddbmm(self.eye, q_z, self.pk)

    def solve(self, q_z: Tensor, f: Tensor, transpose: bool = False) -> Tensor:
        """``(dF/dx)^{-1} f`` (or ``(dF/dx)^{-T} f``) at the slope ``q_z``."""
        n = self.n
        jac = self.jacobian(q_z)
        if n == 1:
            return f / jac
        if n == 2:  # Cramer's rule: adj / det
            adj = torch.baddbmm(self.eye, q_z, self.pk_adj).view(*jac.shape[:-1], 2, 2)
            det = (jac[..., :2] * adj[..., :, 0]).sum(-1, keepdim=True)  # row 0 . adj col 0
            if transpose:
                adj = adj.transpose(-1, -2)
            return (adj * f.unsqueeze(-2)).sum(-1) / det
        a = jac.view(*jac.shape[:-1], n, n)
        return torch.linalg.solve(a.transpose(-1, -2) if transpose else a, f.unsqueeze(-1))[..., 0]


class _Problem:
    """One step's equation ``F(x) = x - base - q @ p_t = 0`` in the agent-major layout ``(N, M, n)``."""

    def __init__(self, c: StepConstants, xi: Tensor, gy: Tensor, tol: float):
        self.c, self.xi, self.tol = c, xi, tol
        self.z0 = c.affine(xi)
        self.base = torch.add(xi, gy, alpha=c.dt)
        self.gy = gy
        self.rounding = 64 * torch.finfo(xi.dtype).eps
        self._fixed: Tensor | None = None
        self._log_cosh_z0: Tensor | None = None

    @property
    def fixed(self) -> Tensor:
        """The part of the convergence bound fixed over the step, ``max(|xi|, dt |G y|)``."""
        if self._fixed is None:
            self._fixed = torch.maximum(self.xi.abs(), self.c.dt * self.gy.abs()).amax(-1)
        return self._fixed

    def log_cosh_z0(self) -> Tensor:
        """``log_cosh(z0)``, fixed over the step: formed once, when a far quotient first needs it."""
        if self._log_cosh_z0 is None:
            self._log_cosh_z0 = log_cosh(self.z0)
        return self._log_cosh_z0

    def at(self, x: Tensor, q: Tensor | None = None) -> _Iterate:
        """The residual at ``x`` (``q`` when known)."""
        z = self.c.affine(x)
        q = quotient(self.z0, z, self.c.kind, self.log_cosh_z0) if q is None else q
        drift = torch.bmm(q, self.c.p_t)  # dt (J - R) gbar
        return _Iterate(self, x, z, q, x - self.base - drift, drift)

    def start(self) -> _Iterate:
        """The residual at ``x = xi`` (``q = phi'(z0)``, and ``q_z = phi''(z0) / 2``)."""
        if self.c.kind == "quadratic":
            return self.at(self.xi)
        t = torch.tanh(self.z0)
        it = self.at(self.xi, t)
        it._q_z = 0.5 * (1.0 - t * t)
        return it


class _Iterate:
    """A Newton iterate: ``x``, ``z``, ``q``, ``F``, ``drift``; the slope and error on demand."""

    def __init__(self, pr, x, z, q, f, drift, known=None):
        self.pr, self.x, self.z, self.q, self.f, self.drift = pr, x, z, q, f, drift
        self._q_z = self._merit = self.gbar = None
        if known is not None:  # (err, emax, q_z, gbar) of the compiled kernel's final iterate
            self.err, self.emax, self._q_z, self.gbar = known
            return
        self.err = f.abs().amax(-1)  # (N, M)
        self.emax = float(self.err.max()) if self.err.numel() else 0.0

    @property
    def q_z(self) -> Tensor:
        if self._q_z is None:
            self._q_z = slope(self.pr.z0, self.z, self.q, self.pr.c.kind)
        return self._q_z

    def merit(self) -> Tensor:
        """``|F_i|^2`` per agent (formed once: an accepted iterate's is the next descent test's)."""
        if self._merit is None:
            self._merit = (self.f * self.f).sum(-1)
        return self._merit

    def threshold(self) -> Tensor:
        """The reference solver's per-agent bound (``ph_policy.discrete._threshold``), ``(N, M)``."""
        pr, n = self.pr, self.pr.c.n
        ax = self.x.abs()
        mag = torch.maximum(pr.fixed, torch.maximum(ax, self.drift.abs()).amax(-1))
        jac = pr.c.jacobian(self.q_z).abs().view(*self.err.shape, n, n)
        floor = pr.rounding * jac.sum(-1).amax(-1) * ax.amax(-1)
        return pr.tol * (1.0 + mag) + floor


def solve_step(c: StepConstants, xi, gy, tol, max_iter):
    """Solve ``F(x) = 0`` (agent-major, no autograd): Newton from ``xi``, then continuation.

    With :func:`ph_policy.dg_kernel.compile_solver` on (``n = 2``), the compiled Newton rounds of
    :mod:`ph_policy.dg_kernel` are tried first; the safeguarded solver below runs only when they
    do not bring every agent within its bound. If Newton from ``x = xi`` fails, the same equation
    is solved along the step sizes ``dt j / M``, ``j = 1..M``, each warm-started at the previous
    solution (``M = 4, 16, 64``), as the reference solver does (the solution path is smooth for a
    convex ``H``).

    Returns ``(iterate, threshold, iterations, ok)``; ``threshold`` is the bound the residual was
    held to (``tol`` itself when every residual is below it); ``ok`` is ``False`` when some agent
    did not reach its bound.
    """
    kernel = dg_kernel.solve(c, xi, gy, tol)
    if kernel is not None:  # the compiled rounds (ph_policy.dg_kernel) reached every bound
        x, q, q_z, gbar, err, thr, emax, iters = kernel
        return _Iterate(None, x, None, q, None, None, (err, emax, q_z, gbar)), thr, iters, True
    pr = _Problem(c, xi, gy, tol)
    it, thr, total, ok = _newton(pr, pr.start(), max_iter)
    jr, k, b, s = c.params
    for m in (4, 16, 64):
        if ok:
            break
        x = xi
        for j in range(1, m + 1):
            cj = c if j == m else StepConstants(jr, k, b, s, c.dt * j / m, c.kind)
            pj = _Problem(cj, xi, gy, tol)
            it, thr, iters, ok = _newton(pj, pj.start() if j == 1 else pj.at(x), max_iter)
            x, total = it.x, total + iters
            if not ok:
                break
    return it, thr, total, ok


def _newton(pr: _Problem, it: _Iterate, max_iter: int):
    """Safeguarded Newton from the iterate ``it``: ``(iterate, threshold, iterations, ok)``."""
    tol = pr.tol
    # The bound is >= tol: below tol an iterate is accepted without forming it. It exceeds 1e3 tol
    # only where the step's terms exceed about 1e3 or at the rounding floor of a stiff step, where
    # Newton stagnates: so it is formed below 1e3 tol, when the error fell by less than 10x in the
    # last iteration, and at the last iteration (elsewhere it cannot hold); not at the starting
    # point, whose residual is the whole Euler increment (it would spare one iteration, rarely).
    coarse, previous = 1e3 * tol, float("inf")
    for k in range(max_iter + 1):
        if it.emax <= tol:
            return it, None, k, True
        thr = None
        if (k > 0 and (it.emax <= coarse or it.emax > 0.1 * previous)) or k == max_iter:
            thr = it.threshold()
            if bool((it.err <= thr).all()):
                return it, thr, k, True
        if k == max_iter:
            return it, thr, k, False
        previous = it.emax
        direction = pr.c.solve(it.q_z, it.f)
        new = pr.at(it.x - direction)
        if new.emax > tol:  # descent check (not needed for a converged point)
            merit = it.merit()
            ok = new.merit() <= merit  # False for NaN
            if not bool(ok.all()):
                # agents already within their bound need no descent (they may sit at rounding)
                good = it.err <= (it.threshold() if thr is None else thr)
                new = _backtrack(pr, it, direction, merit, ok | good, good)
                if new is None:
                    return it, thr, k, False  # stalled: no descent for some agent
        it = new
    raise AssertionError("unreachable")


def _backtrack(pr, it, direction, merit, done, good):
    """Per-agent Armijo backtracking for the agents whose full Newton step fails.

    Returns the accepted iterate (converged agents keep their point), or ``None`` when some agent
    finds no descent in 30 halvings.
    """
    x_new = it.x - direction
    step = torch.ones_like(merit)
    for _ in range(30):
        step = torch.where(done, step, 0.5 * step)
        x_b = it.x - step.unsqueeze(-1) * direction
        trial = pr.at(x_b)
        acc = (trial.merit() <= (1.0 - 1e-4 * step) * merit) & ~done
        x_new = torch.where(acc.unsqueeze(-1), x_b, x_new)
        done = done | acc
        if bool(done.all()):
            break
    if not bool(done.all()):
        return None
    return pr.at(torch.where(good.unsqueeze(-1), it.x, x_new))


def block_ops(
    g: Tensor, row: Tensor, col: Tensor, n_agents: int, structure=None
) -> BlockOps | None:
    """The sparse products with ``G`` (:class:`~ph_policy.euler_step.BlockOps`) for ``m = 1``, else ``None``.

    ``structure``: the controller's ``PHStructure`` of ``g``, whose cached products are returned
    (:func:`~ph_policy.euler_step.structure_ops`); ``None``: built here.
    """
    if g.shape[-1] != 1:
        return None
    if structure is not None:
        return structure_ops(structure, row, col, n_agents)
    return BlockOps(g, row, col, n_agents)


def injection(y: Tensor, g: Tensor, row: Tensor, col: Tensor, n_agents: int, ops=None) -> Tensor:
    """``G y`` in the agent-major layout: ``y`` ``(N, M, m)`` -> ``(N, M, n)``.

    ``ops``: the :func:`block_ops` of ``g`` (sparse products; built here for ``m = 1`` if ``None``).
    """
    ops = block_ops(g, row, col, n_agents) if ops is None else ops
    if ops is not None:
        return ops.inj(y[..., 0].contiguous())
    return sum_into(torch.bmm(y.index_select(0, col), g.transpose(-1, -2)), row, n_agents)


def output(gbar: Tensor, g: Tensor, row: Tensor, col: Tensor, n_agents: int, ops=None) -> Tensor:
    """``u = G^T gbar`` in the agent-major layout: ``(N, M, n)`` -> ``(N, M, m)`` (``ops``: as above)."""
    ops = block_ops(g, row, col, n_agents) if ops is None else ops
    if ops is not None:
        return ops.out(gbar).unsqueeze(-1)
    return sum_into(torch.bmm(gbar.index_select(0, row), g), col, n_agents)


def pullback(q: Tensor, k: Tensor, s: Tensor | None) -> Tensor:
    """``gbar = c K^T q`` in the agent-major layout."""
    gbar = torch.bmm(q, k)
    return gbar if s is None else gbar * torch.exp(s)[:, None, None]


class DiscreteGradientStep(torch.autograd.Function):
    """The fast discrete-gradient step ``(xi, y) -> (xi', u)`` as one autograd node.

    ``forward(ctx, x, q, q_z, consts, xi, y, jr, g, k, b, s, row, col)`` takes the converged
    solution ``x`` of :func:`solve_step` with its ``q`` and ``q_z`` (agent-major, detached) and the
    step's :class:`StepConstants`, and returns ``x`` with ``u = G^T c K^T q``; its backward is the
    closed-form implicit-function gradient of the module docstring.
    """

    @staticmethod
    def forward(ctx, x, q, q_z, consts, xi, y, jr, g, k, b, s, row, col, ops=None):
        """``(x, u)``: the solution (a copy) and ``u = G^T c K^T q``, agent-major.

        ``ops``: the :func:`block_ops` of ``g`` (built here if ``None``).
        """
        gbar = pullback(q, k, s)
        ops = block_ops(g, row, col, xi.shape[0]) if ops is None else ops
        u = output(gbar, g, row, col, xi.shape[0], ops)
        ctx.save_for_backward(x, xi, y, jr, g, k, b, s, row, col, q, q_z, gbar)
        ctx.consts, ctx.ops = consts, ops
        return x.clone(), u

    @staticmethod
    @once_differentiable
    def backward(ctx, g_x, g_u):
        """:func:`dg_vjp` and :func:`dg_parameter_grads` for one step."""
        x, xi, y, jr, g, k, b, s, row, col, q, q_z, gbar = ctx.saved_tensors
        saved = (xi, y, x, q, q_z, gbar)
        ops = ctx.ops
        g_xi, g_y, factors = dg_vjp(ctx.consts, saved, g_x, g_u, jr, g, k, row, col, ops)
        g_jr, g_g, g_k, g_b, g_s = dg_parameter_grads(
            factors, b is not None, s is not None, row, col, ops
        )
        return None, None, None, None, g_xi, g_y, g_jr, g_g, g_k, g_b, g_s, None, None, None


def dg_vjp(c: StepConstants, saved, g_x, g_u, jr, g, k, row, col, ops=None):
    """State part of the implicit-function backward of one step (module docstring).

    ``saved = (xi, y, x, q, q_z, gbar)`` of the step (agent-major); ``g_x``, ``g_u`` the cotangents
    of ``xi_{k+1}`` and ``u_k`` (either may be ``None``). Returns ``(g_xi, g_y, factors)``;
    ``factors`` feed :func:`dg_parameter_grads`, for one step or concatenated along the batch
    dimension over the steps of a rollout. ``ops``: as in :func:`injection`.
    """
    xi, y, x, q, q_z, gbar = saved
    n_agents = xi.shape[0]
    ops = block_ops(g, row, col, n_agents) if ops is None else ops
    q_z0 = slope_first(c.affine(xi), c.affine(x), q, c.kind)
    amp = c.amp
    lam = torch.zeros_like(x) if g_x is None else g_x
    w = None
    if g_u is not None:
        w = injection(g_u, g, row, col, n_agents, ops)  # G lam_u
        back = torch.bmm(torch.bmm(w, c.k_t) * q_z, k)  # K^T (q_z * K w)
        lam = lam + (back if amp is None else back * amp)
    mu = c.solve(q_z, lam, transpose=True)  # Jf^T mu = lam
    nu = c.dt * mu
    gam = torch.bmm(nu, jr)  # (J - R)^T nu, row-vector form
    if w is not None:
        gam = gam + w
    g_y = output(nu, g, row, col, n_agents, ops)
    rho = torch.bmm(gam, c.k_t)  # K gam
    if amp is not None:
        rho = rho * amp
    rho0 = rho * q_z0
    g_xi = torch.baddbmm(mu, rho0, k)
    cq = q if amp is None else q * amp
    factors = (nu, gbar, y, g_u, cq, gam, rho0, rho * q_z, xi, x)
    return g_xi, g_y, factors


def dg_parameter_grads(factors, has_bias: bool, has_amplitude: bool, row, col, ops=None):
    """Cotangents ``(g_jr, g_g, g_k, g_b, g_s)`` of the parameters from :func:`dg_vjp`'s factors.

    ``ops``: the :func:`block_ops` of the blocks (``None`` for ``m > 1``: gathered products).
    """
    nu, gbar, y, g_u, cq, gam, rho0, rho1, xi, x = factors
    g_jr = torch.bmm(nu.transpose(1, 2), gbar)
    if ops is not None:
        g_g = ops.outer(nu, y[..., 0])
        if g_u is not None:
            g_g = g_g + ops.outer(gbar, g_u[..., 0])
    else:
        g_g = torch.bmm(nu.index_select(0, row).transpose(1, 2), y.index_select(0, col))
        if g_u is not None:
            g_g = torch.baddbmm(
                g_g, gbar.index_select(0, row).transpose(1, 2), g_u.index_select(0, col)
            )
    g_k = torch.bmm(cq.transpose(1, 2), gam)
    g_k = torch.baddbmm(g_k, rho0.transpose(1, 2), xi)
    g_k = torch.baddbmm(g_k, rho1.transpose(1, 2), x)
    g_b = (rho0 + rho1).sum(1) if has_bias else None
    g_s = (gam * gbar).sum((1, 2)) if has_amplitude else None
    return g_jr, g_g, g_k, g_b, g_s


def fast_step(ctrl, xi, y, dt, structure, tol, max_iter):
    """One step of ``ctrl`` (batch-major layout) by :func:`solve_step`, converged or not.

    Returns ``(xi_next, u, info)`` like :func:`ph_policy.discrete.discrete_gradient_step`, for one
    period (``info["converged"]`` says whether every agent reached its bound; the caller halves
    the period when not).
    """
    h = ctrl.H
    batch = xi.shape[:-2]
    jr, g, k, b, s = structure.jr, structure.g, h.K, h.b, h.log_amplitude
    row, col, n_agents = ctrl.row, ctrl.col, ctrl.n_agents
    consts = StepConstants.of(structure, k, b, s, dt, dg_kind(ctrl))
    xi_am, y_am = to_agent_major(xi), to_agent_major(y)
    needs_grad = torch.is_grad_enabled() and any(
        t is not None and t.requires_grad for t in (xi, y, jr, g, k, b, s)
    )
    ops = block_ops(g, row, col, n_agents, structure)
    with torch.no_grad():
        gy = injection(y_am, g, row, col, n_agents, ops)
        it, thr, iters, ok = solve_step(consts, xi_am.detach(), gy, tol, max_iter)
        if needs_grad:
            q_z = it.q_z
    if needs_grad:
        xi_next, u = DiscreteGradientStep.apply(
            it.x, it.q, q_z, consts, xi_am, y_am, jr, g, k, b, s, row, col, ops
        )
    else:
        gbar = pullback(it.q, k, s) if it.gbar is None else it.gbar
        xi_next, u = it.x, output(gbar, g, row, col, n_agents, ops)
    info = step_report(it, thr, iters, ok, tol, batch)
    return from_agent_major(xi_next, batch), from_agent_major(u, batch), info


def step_report(it, thr, iters, ok, tol, batch) -> dict:
    """The solver report of a step (``PortHamiltonianController.step_info``), batch-major.

    ``threshold`` is the bound the residual was held to: ``tol`` itself where the residual is
    below it everywhere (``thr`` is ``None``), else the per-agent bound.
    """
    n_agents = it.err.shape[0]
    residual = it.err.transpose(0, 1).reshape(*batch, n_agents)
    if thr is None:
        threshold = residual.new_full((), tol).expand(residual.shape)
    else:
        threshold = thr.transpose(0, 1).reshape(*batch, n_agents)
    return {
        "residual": residual,
        "max_residual": it.emax,
        "iterations": iters,
        "substeps": 1,
        "converged": ok,
        "threshold": threshold,
        "tol": tol,
    }

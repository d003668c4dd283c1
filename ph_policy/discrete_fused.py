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

from .fused import _sum_into, from_agent_major, to_agent_major
from .hamiltonians import LogCoshHamiltonian, QuadraticHamiltonian, log_cosh

__all__ = ["DiscreteGradientStep", "dg_kind", "solve_step", "divided_difference"]


def dg_kind(controller) -> str | None:
    """``"logcosh"`` or ``"quadratic"`` when the fast step applies to ``controller``, else ``None``."""
    return {LogCoshHamiltonian: "logcosh", QuadraticHamiltonian: "quadratic"}.get(
        type(controller.H)
    )


def _series_delta(dtype: torch.dtype) -> float:
    return torch.finfo(dtype).eps ** 0.25


def divided_difference(z0: Tensor, z: Tensor, kind: str) -> tuple[Tensor, Tensor]:
    """``q(z0, z)`` of eq. (DG) and its slope ``q_z = dq/dz`` (module docstring), elementwise.

    ``q`` has the values of :func:`ph_policy.hamiltonians.log_cosh_divided_difference` (the same
    formula on each branch), so this step solves the reference solver's equation. Branches that
    no entry needs (the far quotient, exact zeros, the slope's series) are skipped.
    """
    if kind == "quadratic":
        q = 0.5 * (z0 + z)
        return q, torch.full_like(q, 0.5)
    d = z - z0
    h = 0.5 * d
    m = z - h
    t = torch.tanh(m)
    ah = h.abs()
    lo, hi = (float(v) for v in torch.aminmax(ah))
    all_small, any_tiny = hi <= 0.5, lo < _series_delta(h.dtype)
    small = None if all_small else ah <= 0.5
    hn = h if all_small else torch.where(small, h, torch.zeros_like(h))
    tiny = ah < _series_delta(h.dtype) if any_tiny else None
    if any_tiny:  # exact zeros (at x = xi, or K_r. (x - xi) = 0): q = phi'(m), a safe divisor
        zero = ah == 0
        h = torch.where(zero, torch.ones_like(h), h)
        d = 2.0 * h
    q = torch.atanh(t * torch.tanh(hn)) / h
    if any_tiny:
        q = torch.where(zero, t, q)
    if not all_small:
        far_den = torch.where(small, torch.ones_like(d), d)
        q = torch.where(small, q, (log_cosh(z) - log_cosh(z0)) / far_den)
    q_z = (torch.tanh(z) - q) / d
    if any_tiny:
        q_z = torch.where(tiny, _series(0.5 * (z - z0), t), q_z)
    return q, q_z


def slope_first(z0: Tensor, z: Tensor, q: Tensor, kind: str) -> Tensor:
    """``q_z0 = dq/dz0``: the slope in the first argument (``q`` from :func:`divided_difference`)."""
    if kind == "quadratic":
        return torch.full_like(q, 0.5)
    h0 = 0.5 * (z0 - z)  # the half-difference towards the argument differentiated
    tiny = h0.abs() < _series_delta(h0.dtype)
    h_safe = torch.where(tiny, torch.ones_like(h0), h0)
    out = (torch.tanh(z0) - q) / (2.0 * h_safe)
    return torch.where(tiny, _series(h0, torch.tanh(0.5 * (z0 + z))), out)


def _series(h: Tensor, t: Tensor) -> Tensor:
    """Midpoint series of the slope: ``s/2 [1 - (2/3) h t + (h^2/6)(6 t^2 - 2)]``, ``s = 1 - t^2``.

    ``h`` is the half-difference from the fixed argument to the one differentiated, ``t`` the
    ``tanh`` of the midpoint (``q`` is symmetric, so the same series gives both slopes).
    """
    s = 1.0 - t * t
    return 0.5 * s * (1.0 - (2.0 / 3.0) * h * t + (h * h / 6.0) * (6.0 * t * t - 2.0))


def _solve_small(a: Tensor, f: Tensor) -> Tensor:
    """``a^{-1} f`` for ``a`` ``(..., n, n)`` and ``f`` ``(..., n)``; Cramer's rule for ``n <= 2``."""
    n = f.shape[-1]
    if n == 1:
        return f / a[..., 0]
    if n == 2:  # a^{-1} = adj(a) / det(a), adj = [[a11, -a01], [-a10, a00]]
        flat = a.reshape(*a.shape[:-2], 4)
        adj = (flat[..., _ADJ_INDEX.to(a.device)] * _ADJ_SIGN.to(a.dtype)).view(a.shape)
        det = (a[..., 0, :] * adj[..., :, 0]).sum(-1, keepdim=True)
        return (adj * f.unsqueeze(-2)).sum(-1) / det
    return torch.linalg.solve(a, f[..., None])[..., 0]


_ADJ_INDEX = torch.tensor([3, 1, 2, 0])
_ADJ_SIGN = torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64)


class _Problem:
    """The per-step constants of ``F`` in the agent-major layout ``(N, M, n)``."""

    def __init__(self, xi, gy, jr, k, b, s, dt, kind, tol):
        n = xi.shape[-1]
        self.xi, self.dt, self.kind, self.tol, self.n = xi, dt, kind, tol, n
        self.k_t = k.transpose(-1, -2)
        self.b = None if b is None else b.unsqueeze(1)
        p = torch.bmm(jr, self.k_t)  # (J - R) K^T
        if s is not None:
            p = p * torch.exp(s)[:, None, None]
        self.p_t = dt * p.transpose(-1, -2)  # dt (J - R) gbar = q @ p_t
        # dF/dx = I - dt sum_r q_z,r P_:r K_r: : the rows r of -dt P_:r K_r:, flattened, (N, n, n*n)
        self.pk = (-dt * p.transpose(-1, -2).unsqueeze(-1) * k.unsqueeze(-2)).reshape(-1, n, n * n)
        self.eye = torch.eye(n, dtype=xi.dtype, device=xi.device).reshape(1, 1, n * n)
        self.z0 = self.affine(xi)
        self.base = torch.add(xi, gy, alpha=dt)
        # the parts of the convergence bound fixed over the step: |xi| and dt |G y|
        self.fixed = torch.maximum(xi.abs(), dt * gy.abs()).amax(-1)
        self.rounding = 64 * torch.finfo(xi.dtype).eps

    def affine(self, x: Tensor) -> Tensor:
        if self.b is None:
            return torch.bmm(x, self.k_t)
        return torch.baddbmm(self.b, x, self.k_t)

    def residual(self, x: Tensor, q: Tensor, q_z: Tensor):
        """``(F, q, q_z, jac, dt (J - R) gbar)`` at ``x`` with ``q``, ``q_z`` given there."""
        drift = torch.bmm(q, self.p_t)  # dt (J - R) gbar
        f = x - self.base - drift
        jac = torch.baddbmm(self.eye, q_z, self.pk)
        return f, q, q_z, jac.view(*jac.shape[:-1], self.n, self.n), drift

    def at(self, x: Tensor):
        return self.residual(x, *divided_difference(self.z0, self.affine(x), self.kind))

    def start(self):
        """The residual at ``x = xi`` (``q = phi'(z0)``, ``q_z = phi''(z0) / 2``)."""
        if self.kind == "quadratic":
            return self.at(self.xi)
        t = torch.tanh(self.z0)
        return self.residual(self.xi, t, 0.5 * (1.0 - t * t))

    def threshold(self, x, drift, jac):
        """The reference solver's per-agent bound (``ph_policy.discrete._threshold``), ``(N, M)``."""
        ax = x.abs()
        mag = torch.maximum(self.fixed, torch.maximum(ax, drift.abs()).amax(-1))
        floor = self.rounding * jac.abs().sum(-1).amax(-1) * ax.amax(-1)
        return self.tol * (1.0 + mag) + floor


def solve_step(xi, gy, jr, k, b, s, dt, kind, tol, max_iter):
    """Solve ``F(x) = 0`` (agent-major, no autograd): Newton from ``xi``, then continuation.

    If Newton from ``x = xi`` fails, the same equation is solved along the step sizes
    ``dt j / M``, ``j = 1..M``, each warm-started at the previous solution (``M = 4, 16, 64``), as
    the reference solver does (the solution path is smooth for a convex ``H``).

    Returns ``(x, q, q_z, f, threshold, iterations, ok)`` at the last iterate; ``ok`` is ``False``
    when some agent did not reach its bound (the caller then falls back to the reference solver).
    """
    pr = _Problem(xi, gy, jr, k, b, s, dt, kind, tol)
    *out, total, ok = _newton(pr, xi, pr.start(), max_iter)
    for m in (4, 16, 64):
        if ok:
            break
        x = xi
        for j in range(1, m + 1):
            pj = pr if j == m else _Problem(xi, gy, jr, k, b, s, dt * j / m, kind, tol)
            x, *out, iters, ok = _newton(pj, x, pj.start() if j == 1 else pj.at(x), max_iter)
            out = [x, *out]
            total += iters
            if not ok:
                break
    return (*out, total, ok)


def _newton(pr, x, parts, max_iter):
    """Safeguarded Newton from ``x`` (``parts``: ``pr.at(x)``); ``(x, q, q_z, f, thr, it, ok)``."""
    f, q, q_z, jac, drift = parts
    tol = pr.tol
    # The bound is >= tol and exceeds sqrt(tol) only where the step's terms are larger than
    # 1 / sqrt(tol) (1e5 in float64): below tol the iterate is accepted without forming it, above
    # sqrt(tol) it is not formed (at worst one more iteration than needed).
    coarse = tol**0.5
    thr = None
    for it in range(max_iter + 1):
        err = f.abs().amax(-1)
        emax = float(err.max()) if err.numel() else 0.0
        thr = None
        if emax <= tol:
            return x, q, q_z, f, pr.threshold(x, drift, jac), it, True
        if emax <= coarse or it == max_iter:
            thr = pr.threshold(x, drift, jac)
            if bool((err <= thr).all()):
                return x, q, q_z, f, thr, it, True
        if it == max_iter:
            break
        direction = _solve_small(jac, f)
        merit = (f * f).sum(-1)
        x_new = x - direction
        new = pr.at(x_new)
        ok = (new[0] * new[0]).sum(-1) <= merit  # False for NaN
        if not bool(ok.all()):
            # agents already within their bound need no descent (they may sit at rounding level)
            good = err <= (pr.threshold(x, drift, jac) if thr is None else thr)
            back = _backtrack(pr, x, direction, merit, ok, new, (f, q, q_z, jac, drift), good)
            if back is None:
                break  # stalled: no descent for some agent
            *new, x_new = back
        x = x_new
        f, q, q_z, jac, drift = new
    thr = pr.threshold(x, drift, jac) if thr is None else thr
    return x, q, q_z, f, thr, it, False


def _backtrack(pr, x, direction, merit, ok, new, old, good):
    """Per-agent Armijo backtracking for the agents whose full Newton step fails.

    Returns the accepted ``(f, q, q_z, jac, drift, x)`` (converged agents keep their point), or
    ``None`` when some agent finds no descent in 30 halvings.
    """
    x_new = x - direction
    parts = list(new)
    done = ok | good
    step = torch.ones_like(merit)
    for _ in range(30):
        step = torch.where(done, step, 0.5 * step)
        x_b = x - step[..., None] * direction
        trial = pr.at(x_b)
        acc = ((trial[0] * trial[0]).sum(-1) <= (1.0 - 1e-4 * step) * merit) & ~done
        x_new = torch.where(acc[..., None], x_b, x_new)
        parts = [_select(acc, t, p) for t, p in zip(trial, parts, strict=True)]
        done = done | acc
        if bool(done.all()):
            break
    if not bool(done.all()):
        return None
    x_new = torch.where(good[..., None], x, x_new)
    parts = [_select(good, o, p) for o, p in zip(old, parts, strict=True)]
    return (*parts, x_new)


def _select(mask: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """``a`` where ``mask`` (per agent and batch entry), else ``b``; any trailing dimensions."""
    return torch.where(mask.reshape(mask.shape + (1,) * (a.dim() - mask.dim())), a, b)


def injection(y: Tensor, g: Tensor, row: Tensor, col: Tensor, n_agents: int) -> Tensor:
    """``G y`` in the agent-major layout: ``y`` ``(N, M, m)`` -> ``(N, M, n)``."""
    return _sum_into(torch.bmm(y.index_select(0, col), g.transpose(-1, -2)), row, n_agents)


def output(gbar: Tensor, g: Tensor, row: Tensor, col: Tensor, n_agents: int) -> Tensor:
    """``u = G^T gbar`` in the agent-major layout: ``(N, M, n)`` -> ``(N, M, m)``."""
    return _sum_into(torch.bmm(gbar.index_select(0, row), g), col, n_agents)


def pullback(q: Tensor, k: Tensor, s: Tensor | None) -> Tensor:
    """``gbar = c K^T q`` in the agent-major layout."""
    gbar = torch.bmm(q, k)
    return gbar if s is None else gbar * torch.exp(s)[:, None, None]


class DiscreteGradientStep(torch.autograd.Function):
    """The fast discrete-gradient step ``(xi, y) -> (xi', u)`` as one autograd node.

    ``forward(ctx, x, q, q_z, xi, y, jr, g, k, b, s, row, col, dt, kind)`` takes the converged
    solution ``x`` of :func:`solve_step` with its ``q`` and ``q_z`` (agent-major, detached) and
    returns ``x`` with ``u = G^T c K^T q``; its backward is the closed-form implicit-function
    gradient of the module docstring.
    """

    @staticmethod
    def forward(ctx, x, q, q_z, xi, y, jr, g, k, b, s, row, col, dt, kind):
        gbar = pullback(q, k, s)
        u = output(gbar, g, row, col, xi.shape[0])
        ctx.save_for_backward(x, xi, y, jr, g, k, b, s, row, col, q, q_z, gbar)
        ctx.dt, ctx.kind = dt, kind
        return x.clone(), u

    @staticmethod
    @once_differentiable
    def backward(ctx, g_x, g_u):
        x, xi, y, jr, g, k, b, s, row, col, q, q_z, gbar = ctx.saved_tensors
        dt, n_agents = ctx.dt, xi.shape[0]
        k_t = k.transpose(-1, -2)
        z0, z = torch.bmm(xi, k_t), torch.bmm(x, k_t)
        if b is not None:
            z0, z = z0 + b.unsqueeze(1), z + b.unsqueeze(1)
        q_z0 = slope_first(z0, z, q, ctx.kind)
        amp = None if s is None else torch.exp(s)[:, None, None]
        lam = torch.zeros_like(x) if g_x is None else g_x
        w = None
        if g_u is not None:
            w = injection(g_u, g, row, col, n_agents)  # G lam_u
            back = torch.bmm(torch.bmm(w, k.transpose(-1, -2)) * q_z, k)  # K^T (q_z * K w)
            lam = lam + (back if amp is None else back * amp)
        # Jf^T mu = lam with Jf = I - dt P diag(q_z) K, P = c (J - R) K^T
        p = torch.bmm(jr, k.transpose(-1, -2))
        if amp is not None:
            p = p * amp
        jf = torch.eye(x.shape[-1], dtype=x.dtype, device=x.device) - dt * torch.matmul(
            p.unsqueeze(1) * q_z.unsqueeze(-2), k.unsqueeze(1)
        )
        mu = _solve_small(jf.transpose(-1, -2), lam)
        nu = dt * mu
        gam = torch.bmm(nu, jr)  # (J - R)^T nu, row-vector form
        if w is not None:
            gam = gam + w
        g_jr = torch.bmm(nu.transpose(1, 2), gbar)
        y_col = y.index_select(0, col)
        nu_row = nu.index_select(0, row)
        g_g = torch.bmm(nu_row.transpose(1, 2), y_col)
        if g_u is not None:
            g_g = torch.baddbmm(
                g_g, gbar.index_select(0, row).transpose(1, 2), g_u.index_select(0, col)
            )
        g_y = _sum_into(torch.bmm(nu_row, g), col, n_agents)
        rho = torch.bmm(gam, k.transpose(-1, -2))  # K gam
        if amp is not None:
            rho = rho * amp
        rho0, rho1 = rho * q_z0, rho * q_z
        cq = q if amp is None else q * amp
        g_k = torch.bmm(cq.transpose(1, 2), gam)
        g_k = torch.baddbmm(g_k, rho0.transpose(1, 2), xi)
        g_k = torch.baddbmm(g_k, rho1.transpose(1, 2), x)
        g_b = None if b is None else (rho0 + rho1).sum(1)
        g_s = None if s is None else (gam * gbar).sum((1, 2))
        g_xi = torch.baddbmm(mu, rho0, k)
        return None, None, None, g_xi, g_y, g_jr, g_g, g_k, g_b, g_s, None, None, None, None


def fast_step(ctrl, xi, y, dt, structure, tol, max_iter):
    """One step of ``ctrl`` (batch-major layout) by :func:`solve_step`, converged or not.

    Returns ``(xi_next, u, info)`` like :func:`ph_policy.discrete.discrete_gradient_step`, for one
    period (``info["converged"]`` says whether every agent reached its bound; the caller halves
    the period when not).
    """
    kind = dg_kind(ctrl)
    h = ctrl.H
    batch = xi.shape[:-2]
    xi_am, y_am = to_agent_major(xi), to_agent_major(y)
    jr, g, k, b, s = structure.jr, structure.g, h.K, h.b, h.log_amplitude
    row, col, n_agents = ctrl.row, ctrl.col, ctrl.n_agents
    with torch.no_grad():
        gy = injection(y_am, g, row, col, n_agents)
        x, q, q_z, f, thr, iters, ok = solve_step(xi_am, gy, jr, k, b, s, dt, kind, tol, max_iter)
    needs_grad = torch.is_grad_enabled() and any(
        t is not None and t.requires_grad for t in (xi, y, jr, g, k, b, s)
    )
    if needs_grad:
        xi_next, u = DiscreteGradientStep.apply(
            x, q, q_z, xi_am, y_am, jr, g, k, b, s, row, col, float(dt), kind
        )
    else:
        xi_next, u = x, output(pullback(q, k, s), g, row, col, n_agents)
    residual = from_agent_major(f.abs().amax(-1)[..., None], batch)[..., 0]
    threshold = from_agent_major(thr[..., None], batch)[..., 0]
    info = {
        "residual": residual,
        "max_residual": residual.max().item() if residual.numel() else 0.0,
        "iterations": iters,
        "substeps": 1,
        "converged": ok,
        "threshold": threshold,
        "tol": tol,
    }
    return from_agent_major(xi_next, batch), from_agent_major(u, batch), info

r"""Structure-preserving sampled-data step of the pH controller: an implicit discrete-gradient scheme.

The paper (Sec. Conclusion) leaves open how to keep the guarantee of Theorem 2 after discretisation;
forward Euler, which it trains with, does not keep it for large steps. This module keeps it exactly,
for every step size and every parameter value.

Derivation
----------
Let ``gbar = gbar(xi_k, xi_{k+1})`` be a discrete gradient of ``H`` (see :mod:`ph_policy.hamiltonians`):
``H(xi') - H(xi) = gbar . (xi' - xi)`` exactly (eq. (DG)). Define the step, with ``y_k`` held over
the period (zero-order hold), as the solution ``xi_{k+1}`` of::

    xi_{k+1} = xi_k + dt [ (J - R) gbar + G y_k ],      u_k = G^T gbar,      R = alpha I + Lambda.

Then, because ``J`` is skew (``gbar^T J gbar = 0``) and ``R >= alpha I`` with
``alpha >= epsilon lambda_max(G G^T)`` (so ``gbar^T R gbar >= epsilon |G^T gbar|^2``)::

    H(xi_{k+1}) - H(xi_k) = gbar . (xi_{k+1} - xi_k)
                          = dt [ -gbar^T R gbar + (G^T gbar)^T y_k ]
                          <= dt [ u_k^T y_k - epsilon |u_k|^2 ],

the discrete counterpart of the proof of Theorem 2 (eqs. (inq_1)-(inq_2) with the integral replaced
by the sum). Summing over ``k`` and completing the square as in the continuous case gives the
sampled L2 bound ``dt sum |u_k|^2 <= dt / epsilon^2 sum |y_k|^2 + (2 / epsilon) (H(xi_0) - min H)``
for every ``dt > 0``. As ``dt -> 0`` the scheme tends to eq. (Controller) (``gbar -> dH/dxi``).
Note that ``u_k`` depends on ``y_k`` (through ``xi_{k+1}``): the scheme has direct feedthrough, which is
causal in a sampled-data loop since ``y_k`` is measured at the start of the period.

Locality of the solve
---------------------
``J`` and ``R`` are block-diagonal, ``H`` is separable and ``gbar_i`` depends on ``(xi_i, xi'_i)``
only, and ``(G y_k)_i`` uses the neighbours' *known* outputs; so the implicit equation splits into
``N`` independent ``n``-dimensional systems ``F_i(xi'_i) = 0``, one per agent, solved all at once.

Solver
------
For the affine Hamiltonians (``"logcosh"``, ``"quadratic"``) the step is solved by
:mod:`ph_policy.discrete_affine`: the same equation, convergence bound, line search and
continuation as below, with closed-form per-agent Jacobians and a closed-form implicit-function
backward (one autograd node per step); :func:`reference_step` is the general solver described
here, which ``"mlp"`` uses and against which the fast one is tested.

Newton's method on ``F(x) = x - xi_k - dt [(J - R) gbar(xi_k, x) + G y_k]`` from ``x = xi_k`` (and,
if that fails, continuation in the step size on the same equation; see ``_solve``), with the
per-agent ``n x n`` Jacobian from ``n`` autograd passes and a per-agent backtracking (Armijo) line
search on ``|F_i|^2``: plain Newton diverges on stiff parameters at large ``dt``. It stops when
``|F_i|_inf <= tol * (1 + max(|x_i|, |xi_i|, dt |((J - R) gbar)_i|, dt |(G y)_i|))
+ 64 eps_mach |dF_i/dx_i|_inf |x_i|_inf`` for every agent: a *relative* residual (the terms
cancel at the solution, so rounding alone leaves ``~ eps_mach`` times their size) plus the rounding
floor of very stiff parameters; this bound is the ``threshold`` of the report (``tol`` defaults
to ``1e-10`` in float64 and ``1e-5`` in float32). The inequality above holds at a solved step; with
a residual ``F`` it holds up to ``|gbar . F|``, so the residual is reported
(:attr:`PortHamiltonianController.step_info`) and tested.

Existence and uniqueness
------------------------
For a *convex* ``H`` ("logcosh", "quadratic") the step has exactly one solution for every ``dt``
and Newton's Jacobian ``I + dt (R - J) D`` is never singular: ``gbar(xi_k, .)`` is the gradient of a
convex function (``K^T q(K x + b)`` with each ``q_r`` non-decreasing in ``z'_r``, the divided
difference of a convex ``phi``), so ``x -> (R - J)^{-1} (x - xi_k - dt G y_k) / dt + gbar`` is strongly
monotone (``(R - J)^{-1}`` has a positive definite symmetric part because ``R`` has), and the
eigenvalues of ``(R - J) D`` with ``D >= 0`` have non-negative real parts. For a non-convex ``H``
("mlp") the implicit equation can fold at large ``dt * alpha`` (singular ``dF_i/dx_i``, several
solutions). The solver then halves the period (see :func:`discrete_gradient_step`), which keeps the
inequality; if even the smallest sub-step fails, a ``RuntimeWarning`` is raised and the residual is
reported.

Gradient (training)
-------------------
The Newton iterations run without autograd. The returned state is
``xi_{k+1} = x* - Jf^{-1} F(x*)`` with ``Jf = dF/dx (x*)`` *detached* and ``F`` re-evaluated with
autograd through the parameters, ``xi_k`` and ``y_k``: its value is one more Newton correction of
``x*`` (smaller than the tolerance) and its derivative is exactly the implicit-function-theorem
gradient ``d xi_{k+1} / d theta = -Jf^{-1} dF/d theta``. Memory is that of one residual evaluation,
independent of the number of Newton iterations (not unrolled).
"""

from __future__ import annotations

import warnings

import torch
from torch import Tensor

from .discrete_affine import dg_kind, fast_step

__all__ = ["discrete_gradient_step", "reference_step", "default_tol", "SolverRecord", "record_step"]


class SolverRecord:
    """Running count of a controller's discrete-gradient solves, never reset by the solver itself.

    Every discrete-gradient step of a controller (the per-step path and the trainer's fused closed
    loop) adds to ``ctrl.solver_record``: ``steps`` (periods solved), ``failed`` (periods whose
    residual stayed above its bound, where the dissipation inequality holds only up to the
    residual) and ``max_residual`` (the largest ``|F_i|_inf`` of any returned state). Read it
    after a rollout with :meth:`as_dict`; start a new count with :meth:`reset`.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Start a new count."""
        self.steps, self.failed, self.max_residual = 0, 0, 0.0

    def add(self, max_residual: float, converged: bool, steps: int = 1) -> None:
        """Count ``steps`` solved periods whose worst residual is ``max_residual``."""
        self.steps += int(steps)
        self.failed += 0 if converged else int(steps)
        if not max_residual <= self.max_residual:  # NaN is kept: never silent
            self.max_residual = float(max_residual)

    def as_dict(self) -> dict:
        """``{"dg_steps", "dg_failed_steps", "dg_max_residual"}`` (JSON types)."""
        return {
            "dg_steps": self.steps,
            "dg_failed_steps": self.failed,
            "dg_max_residual": self.max_residual,
        }


def record_step(ctrl, max_residual: float, converged: bool, steps: int = 1) -> None:
    """Add one solve (or ``steps`` of them) to ``ctrl.solver_record``, creating it on first use."""
    rec = getattr(ctrl, "solver_record", None)
    if rec is None:
        rec = SolverRecord()
        ctrl.solver_record = rec
    rec.add(max_residual, converged, steps)


def default_tol(dtype: torch.dtype) -> float:
    """Default residual tolerance: ``1e-10`` in float64, ``1e-5`` in lower precision."""
    return 1e-10 if dtype == torch.float64 else 1e-5


def _residual(ctrl, xi: Tensor, x: Tensor, jr: Tensor, gy: Tensor, dt: float):
    gbar = ctrl.H.discrete_grad(xi, x)
    f = x - xi - dt * (torch.einsum("nab,...nb->...na", jr, gbar) + gy)
    return f, gbar


def _threshold(ctrl, xi, x, jr, gy, dt, tol, jac, gbar=None) -> Tensor:
    """Per-agent convergence bound ``tol * magnitude + 64 eps_mach |dF/dx|_inf |x|_inf``.

    The second term is the rounding floor of evaluating ``F`` near its root on ill-conditioned
    (very stiff) parameters; it is ``0`` in exact arithmetic.
    """
    floor = 64 * torch.finfo(x.dtype).eps * jac.abs().sum(-1).amax(-1) * x.abs().amax(-1)
    return tol * _magnitude(ctrl, xi, x, jr, gy, dt, gbar) + floor


def _magnitude(ctrl, xi, x, jr, gy, dt, gbar=None) -> Tensor:
    """Per-agent size ``1 + max(|x|, |xi|, dt |(J - R) gbar|, dt |G y|)`` of the residual's terms.

    The attainable residual is ``~ eps_mach`` times this (the terms cancel at the solution), so the
    tolerance is relative to it.
    """
    gbar = ctrl.H.discrete_grad(xi, x) if gbar is None else gbar
    terms = torch.stack(
        [x.abs(), xi.abs(), dt * torch.einsum("nab,...nb->...na", jr, gbar).abs(), dt * gy.abs()]
    )
    return 1.0 + terms.amax(dim=(0, -1))


def _jacobian(ctrl, xi: Tensor, x: Tensor, jr: Tensor, gy: Tensor, dt: float):
    """``F(x)``, its per-agent Jacobian blocks ``dF_i/dx_i`` ``(*B, N, n, n)``, and ``gbar``."""
    with torch.enable_grad():
        xg = x.detach().requires_grad_(True)
        f, gbar = _residual(ctrl, xi, xg, jr, gy, dt)
        n = x.shape[-1]
        rows = [
            torch.autograd.grad(f[..., a].sum(), xg, retain_graph=a < n - 1)[0] for a in range(n)
        ]
    return f.detach(), torch.stack(rows, dim=-2), gbar.detach()


def _solve(ctrl, xi_d, jr_d, gy_d, dt, tol, max_iter):
    """Newton from ``xi_k``; if it fails, continuation in the step size on the *same* equation.

    The solution ``x(s)`` of ``F_s(x) = 0`` (``dt`` replaced by ``s``) is a smooth path from
    ``x(0) = xi_k`` to ``x(dt)`` wherever ``dF/dx`` is non-singular (always, for a convex ``H``), so
    solving at ``s = dt j / M``, ``j = 1..M``, each warm-started at the previous solution, reaches the
    step's solution for ``M`` large enough (``M = 4, 16, 64`` are tried).
    """
    x, jac, total, ok = _newton(ctrl, xi_d, jr_d, gy_d, dt, tol, max_iter, xi_d)
    for m in (4, 16, 64):
        if ok:
            break
        x = xi_d
        for j in range(1, m + 1):
            x, jac, k, ok = _newton(ctrl, xi_d, jr_d, gy_d, dt * j / m, tol, max_iter, x)
            total += k
            if not ok:
                break
    return x, jac, total, ok


def _newton(ctrl, xi_d, jr_d, gy_d, dt, tol, max_iter, x0):
    """Damped Newton solve of ``F(x) = 0`` from ``x = xi_k``; returns ``(x, jac, iterations, ok)``.

    Gives up early (``ok = False``) when the line search of some unconverged agent cannot decrease
    its ``|F_i|^2`` at all (a fold of a non-convex ``H``, where ``dF_i/dx_i`` is singular).
    """
    x = x0.clone()
    f, jac, gbar = _jacobian(ctrl, xi_d, x, jr_d, gy_d, dt)
    with torch.no_grad():
        for it in range(max_iter + 1):
            good = f.abs().amax(-1) <= _threshold(ctrl, xi_d, x, jr_d, gy_d, dt, tol, jac, gbar)
            if bool(good.all()):
                return x, jac, it, True
            if it == max_iter or not bool(torch.isfinite(jac).all()):
                break
            direction = -torch.linalg.solve(jac, f[..., None])[..., 0]
            merit = (f * f).sum(-1)  # (*B, N), per agent
            step = torch.ones_like(merit)
            done = good  # converged agents need no step
            x_new, f_new = x, f
            for _ in range(30):  # backtracking: halve the step of every agent not yet accepted
                x_try = x + step[..., None] * direction
                f_try, _ = _residual(ctrl, xi_d, x_try, jr_d, gy_d, dt)
                ok = (f_try * f_try).sum(-1) <= (1.0 - 1e-4 * step) * merit
                ok = ok & torch.isfinite(f_try).all(-1)
                take = ok & ~done
                x_new = torch.where(take[..., None], x_try, x_new)
                f_new = torch.where(take[..., None], f_try, f_new)
                done = done | ok
                if bool(done.all()):
                    break
                step = torch.where(done, step, 0.5 * step)
            if not bool(done.all()):
                break  # stalled: no descent for some agent
            x = x_new
            f, jac, gbar = _jacobian(ctrl, xi_d, x, jr_d, gy_d, dt)
    return x, jac, it, False


def discrete_gradient_step(
    ctrl, xi: Tensor, y: Tensor, dt: float, structure, tol=None, max_iter=50, max_halvings=8
):
    """One discrete-gradient step of ``ctrl`` (a :class:`PortHamiltonianController`).

    When the Newton solve fails (possible only for a non-convex ``H``, i.e. ``"mlp"``; see the module
    docstring), the period is split into two half steps, recursively (at most ``max_halvings``
    times), and ``u_k`` is the time average of the sub-steps' outputs: summing the sub-steps'
    inequalities and using ``mean |u_j|^2 >= |mean u_j|^2`` gives the same inequality for the whole
    period, so the guarantee is kept.

    Args:
        ctrl: the controller (its Hamiltonian must provide ``discrete_grad``).
        xi: ``(*B, N, n)`` state ``xi_k``.
        y: ``(*B, N, m)`` held input ``y_k``.
        dt: step ``> 0``.
        structure: :class:`PHStructure` of the current parameters.
        tol: residual tolerance (see the module docstring); ``None`` for :func:`default_tol`.
        max_iter: Newton iterations at most, per (sub-)step.
        max_halvings: how many times the period may be halved when a solve fails.

    Returns:
        ``(xi_next, u, info)`` with ``u_k = G^T gbar(xi_k, xi_{k+1})`` of shape ``(*B, N, m)`` (the
        average over sub-steps, if any) and ``info`` a dict: ``residual`` (``(*B, N)`` per-agent
        ``|F_i|_inf`` at the returned state, worst over sub-steps), ``max_residual`` (float),
        ``iterations`` (Newton iterations, all sub-steps), ``substeps`` (int), ``converged`` (bool),
        ``threshold`` (``(*B, N)``, the residual bound that counts as converged), ``tol`` (float).
    """
    dt = float(dt)
    tol = default_tol(xi.dtype) if tol is None else float(tol)
    xi_next, u, info = _dg_step(ctrl, xi, y, dt, structure, tol, max_iter, max_halvings)
    record_step(ctrl, info["max_residual"], info["converged"])
    if not info["converged"]:
        warnings.warn(
            f"discrete-gradient step did not converge (max residual {info['max_residual']:.3e} > "
            f"tol {tol:.1e} after {info['substeps']} sub-steps); the dissipation inequality holds "
            "only up to the residual",
            RuntimeWarning,
            stacklevel=3,
        )
    return xi_next, u, info


def reference_step(ctrl, xi, y, dt, structure, tol=None, max_iter=50, max_halvings=8):
    """The reference solver alone (autograd Jacobians, continuation, halving), for any ``H``.

    :func:`discrete_gradient_step` uses it for the ``"mlp"`` Hamiltonian and whenever the fast
    closed-form Newton of :mod:`ph_policy.discrete_affine` fails; tests compare the two.
    Returns ``(xi_next, u, info)`` like :func:`discrete_gradient_step` (without the warning).
    """
    tol = default_tol(xi.dtype) if tol is None else float(tol)
    return _dg_step(ctrl, xi, y, float(dt), structure, tol, max_iter, max_halvings, reference=True)


def _dg_step(ctrl, xi, y, dt, structure, tol, max_iter, halvings_left, reference=False):
    fast = not reference and dg_kind(ctrl) is not None
    if fast:  # the closed-form solver (ph_policy.discrete_affine)
        xi_next, u, info = fast_step(ctrl, xi, y, dt, structure, tol, max_iter)
        if info["converged"] or halvings_left == 0:
            return xi_next, u, info
        iters, ok = info["iterations"], False
    else:
        jr = structure.jr
        gy = ctrl.input_injection(y, structure)
        jr_d, gy_d, xi_d = jr.detach(), gy.detach(), xi.detach()
        x, jac, iters, ok = _solve(ctrl, xi_d, jr_d, gy_d, dt, tol, max_iter)
    if not ok and halvings_left > 0:
        args = (structure, tol, max_iter, halvings_left - 1, reference)
        x1, u1, i1 = _dg_step(ctrl, xi, y, dt / 2, *args)
        x2, u2, i2 = _dg_step(ctrl, x1, y, dt / 2, *args)
        residual = torch.maximum(i1["residual"], i2["residual"])
        return (
            x2,
            0.5 * (u1 + u2),
            {
                "residual": residual,
                "max_residual": max(i1["max_residual"], i2["max_residual"]),
                "iterations": iters + i1["iterations"] + i2["iterations"],
                "substeps": i1["substeps"] + i2["substeps"],
                "converged": i1["converged"] and i2["converged"],
                "threshold": torch.maximum(i1["threshold"], i2["threshold"]),
                "tol": tol,
            },
        )
    needs_grad = torch.is_grad_enabled() and (
        xi.requires_grad or y.requires_grad or any(p.requires_grad for p in ctrl.parameters())
    )
    if needs_grad:
        # implicit-function-theorem gradient: one Newton correction with a detached Jacobian
        f_graph, _ = _residual(ctrl, xi, x, jr, gy, dt)
        xi_next = x - torch.linalg.solve(jac, f_graph[..., None])[..., 0]
    else:
        xi_next = x
    gbar = ctrl.H.discrete_grad(xi, xi_next)
    u = ctrl.output(gbar, structure)
    with torch.no_grad():
        f_final, _ = _residual(ctrl, xi_d, xi_next.detach(), jr_d, gy_d, dt)
        residual = f_final.abs().amax(-1)
        threshold = _threshold(ctrl, xi_d, xi_next.detach(), jr_d, gy_d, dt, tol, jac)
    max_res = residual.max().item() if residual.numel() else 0.0
    info = {
        "residual": residual,
        "max_residual": max_res,
        "iterations": iters,
        "substeps": 1,
        "converged": bool((residual <= threshold).all()),
        "threshold": threshold,
        "tol": tol,
    }
    return xi_next, u, info

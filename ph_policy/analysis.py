r"""Empirical L2 gain of a policy's input-output map ``y -> u``, by gradient ascent on the input.

Sampled data, as in the closed loop (:mod:`train.closed_loop`): the input ``y_k`` is held over the
period ``[t_k, t_{k+1})`` and ``u_k`` is the output of ``policy.step(state_k, y_k, dt)``. For a signal
``y = (y_0, .., y_{T-1})`` of shape ``(T, N, m)`` and the policy started from a given state (by
default its zero :meth:`initial_state`), the energy ratio is::

    ratio(y) = sqrt(dt sum_k |u_k|^2) / sqrt(dt sum_k |y_k|^2).

:func:`l2_gain` maximises it over ``y`` with Adam, from several random restarts and for a fixed
number of iterations. For a nonlinear policy the ratio depends on the size of ``y``, so the signal
is kept on the sphere ``sqrt(dt sum_k |y_k|^2) = amplitude``: it is parametrised as
``y = amplitude * v / |v|`` (differentiated through) and ``v`` is renormalised after every step. The
result is a *lower* bound of the L2 gain at that amplitude (the supremum over all signals of the
horizon, itself at most the infinite-horizon gain).

The certified bound it is compared with is Theorem 2 of the paper (and, for the discrete-gradient
step, its discrete counterpart in :mod:`ph_policy.discrete`): summing
``H(xi_{k+1}) - H(xi_k) <= dt (u_k^T y_k - epsilon |u_k|^2)`` over the horizon and using
Cauchy-Schwarz gives ``epsilon |u|^2 <= |u| |y| + D`` with ``D = H(xi_0) - H(xi_T)`` the storage
released, i.e. (:func:`theorem2_bound`)::

    |u| / |y| <= (1 + sqrt(1 + 4 epsilon D / |y|^2)) / (2 epsilon),

which is at most ``1 / epsilon`` whenever ``D <= 0`` (e.g. from ``xi_0 = 0`` for a Hamiltonian
without bias, whose minimum is at ``0``). The discrete-gradient step satisfies the inequality for
every ``dt`` (up to its solver residual); forward Euler only approximately, for small ``dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from .controller import resolve_step

__all__ = [
    "Certificate",
    "EulerRegion",
    "GainEstimate",
    "certificate",
    "curvature_bounds",
    "euler_region",
    "io_ratio",
    "l2_gain",
    "stiffness",
    "stored_energy",
    "theorem2_bound",
]


@dataclass(frozen=True)
class GainEstimate:
    """Result of :func:`l2_gain`.

    Attributes:
        ratio: the best energy ratio ``|u| / |y|`` found (over restarts and iterations).
        signal: the input ``y`` of shape ``(T, N, m)`` that reached it (``|y| = amplitude``),
            detached.
        ratios: the best ratio of each restart, in restart order.
        amplitude: the L2 norm ``sqrt(dt sum_k |y_k|^2)`` of every signal tried.
        dt: the sampling period.
        storage_drop: ``H(xi_0) - H(xi_T)`` along :attr:`signal` for a policy with a
            ``hamiltonian`` (the pH controller), else ``None``; see :func:`theorem2_bound`.
    """

    ratio: float
    signal: Tensor
    ratios: tuple[float, ...]
    amplitude: float
    dt: float
    storage_drop: float | None


def _positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def _count(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value


def _placement(policy: Any) -> tuple[torch.device, torch.dtype]:
    state = policy.initial_state(())
    return state.device, state.dtype


def _rollout(policy, y: Tensor, dt: float, method: str, state: Tensor, structure):
    """Run ``policy`` on ``y`` of shape ``(B, T, N, m)``; returns ``(u (B, T, N, m), final state)``."""
    outputs = []
    for k in range(y.shape[1]):
        state, u = policy.step(state, y[:, k], dt, method=method, structure=structure)
        outputs.append(u)
    return torch.stack(outputs, dim=1), state


def _initial_states(policy, batch: int, initial_state: Tensor | None) -> Tensor:
    zero = policy.initial_state((batch,))
    if initial_state is None:
        return zero
    if not isinstance(initial_state, Tensor):
        raise ValueError(f"initial_state must be a tensor, got {type(initial_state).__name__}")
    want = tuple(zero.shape[1:])
    if tuple(initial_state.shape) != want:
        raise ValueError(f"initial_state must have shape {want}, got {tuple(initial_state.shape)}")
    if not torch.isfinite(initial_state).all():
        raise ValueError("initial_state contains NaN or inf")
    state = initial_state.to(device=zero.device, dtype=zero.dtype).detach()
    return state.expand(batch, *want).clone()


def io_ratio(
    policy: nn.Module,
    y: Tensor,
    dt: float,
    method: str | None = None,
    initial_state: Tensor | None = None,
) -> Tensor:
    """The energy ratio ``sqrt(dt sum |u_k|^2) / sqrt(dt sum |y_k|^2)`` of given input signals.

    Args:
        policy: a policy with the closed-loop interface of :mod:`ph_policy` (``initial_state``,
            ``structure``, ``step``).
        y: inputs of shape ``(T, N, m)`` or a batch ``(B, T, N, m)``; none may be all zero.
        dt: sampling period ``> 0``.
        method: the step the policy runs (default: its own, :func:`ph_policy.resolve_step`).
        initial_state: the state at ``k = 0``, shape ``(N, state_dim)`` (default: zero).

    Returns:
        The ratio, shape ``()`` or ``(B,)`` (differentiable with respect to ``y``).

    Raises:
        ValueError: bad ``dt``, a ``y`` of the wrong shape, non-finite or with zero energy.
    """
    dt = _positive("dt", dt)
    method = resolve_step(policy, method)
    if not isinstance(y, Tensor) or y.dim() not in (3, 4):
        raise ValueError("y must be a tensor of shape (T, N, m) or (B, T, N, m)")
    interface: Any = policy  # the closed-loop interface, which nn.Module's type does not declare
    single = y.dim() == 3
    yb = y[None] if single else y
    want = (interface.n_agents, interface.input_dim)
    if tuple(yb.shape[-2:]) != want or yb.shape[1] < 1:
        raise ValueError(f"y must have shape (T, {want[0]}, {want[1]}), got {tuple(y.shape)}")
    if not torch.isfinite(yb).all():
        raise ValueError("y contains NaN or inf")
    y_energy = dt * (yb * yb).sum((1, 2, 3))
    if not (y_energy > 0).all():
        raise ValueError("y must have a non-zero energy")
    state = _initial_states(policy, yb.shape[0], initial_state)
    u, _ = _rollout(policy, yb, dt, method, state, interface.structure())
    ratio = torch.sqrt(dt * (u * u).sum((1, 2, 3)) / y_energy)
    return ratio[0] if single else ratio


def l2_gain(
    policy: nn.Module,
    horizon_steps: int,
    dt: float,
    *,
    amplitude: float = 1.0,
    method: str | None = None,
    restarts: int = 4,
    iterations: int = 60,
    lr: float = 0.1,
    seed: int = 0,
    initial_state: Tensor | None = None,
) -> GainEstimate:
    """Estimate the L2 gain of ``y -> u`` at a given input amplitude by gradient ascent (Adam).

    All restarts run at once as a batch. Restart 0 starts from a signal constant in time (a random
    direction in ``R^{N m}``: the worst case of a low-pass map), the others from white noise; every
    start is drawn from a ``torch.Generator`` seeded with ``seed`` (the global RNG is untouched).
    Each of the ``iterations`` Adam steps maximises the ratio of every restart; the ratio is
    evaluated before each step and once after the last one, and the best value is kept. Non-finite
    ratios (a policy that blows up) count as ``inf``. The policy's parameters are not changed and
    receive no gradient.

    Args:
        policy: a policy with the closed-loop interface of :mod:`ph_policy`; the signal gets its
            device and dtype.
        horizon_steps: ``T``, the number of periods.
        dt: sampling period ``> 0``.
        amplitude: the L2 norm ``sqrt(dt sum_k |y_k|^2)`` of the input signal ``> 0``.
        method: the step the policy runs (default: its own, :func:`ph_policy.resolve_step`).
        restarts: number of random starts ``>= 1``.
        iterations: Adam steps per restart ``>= 0``.
        lr: Adam's learning rate ``> 0``, in units of the root-mean-square entry of the
            normalised signal.
        seed: seed of the starting signals.
        initial_state: the policy's state at ``k = 0``, shape ``(N, state_dim)`` (default: zero).

    Returns:
        A :class:`GainEstimate`.

    Raises:
        ValueError: a non-positive or non-finite ``horizon_steps``, ``dt``, ``amplitude`` or
            ``lr``, a bad ``restarts`` / ``iterations`` count or a bad ``initial_state``.
    """
    horizon_steps = _count("horizon_steps", horizon_steps, 1)
    dt = _positive("dt", dt)
    method = resolve_step(policy, method)
    amplitude = _positive("amplitude", amplitude)
    restarts = _count("restarts", restarts, 1)
    iterations = _count("iterations", iterations, 0)
    lr = _positive("lr", lr)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    device, dtype = _placement(policy)
    interface: Any = policy  # the closed-loop interface, which nn.Module's type does not declare
    n, m = interface.n_agents, interface.input_dim
    shape = (restarts, horizon_steps, n, m)
    gen = torch.Generator().manual_seed(seed)
    v0 = torch.randn(shape, generator=gen, dtype=torch.float64)
    v0[0] = torch.randn((n, m), generator=gen, dtype=torch.float64)  # constant in time
    rms = math.sqrt(horizon_steps * n * m)

    def normalised(v: Tensor) -> Tensor:
        return v * (rms / v.flatten(1).norm(dim=1).clamp_min(1e-300))[:, None, None, None]

    v = normalised(v0).to(device=device, dtype=dtype).requires_grad_(True)
    state0 = _initial_states(policy, restarts, initial_state)
    with torch.no_grad():
        structure = interface.structure()
    scale = amplitude / math.sqrt(dt)
    # Adam (Kingma & Ba, default betas), written out: torch.optim's first use costs seconds.
    beta1, beta2, adam_eps = 0.9, 0.999, 1e-8
    moment1, moment2 = torch.zeros_like(v), torch.zeros_like(v)
    best = torch.full((restarts,), -math.inf, dtype=torch.float64)
    best_v = v.detach().clone()
    for it in range(iterations + 1):
        with torch.enable_grad():
            y = scale * v / v.flatten(1).norm(dim=1)[:, None, None, None]
            u, _ = _rollout(policy, y, dt, method, state0, structure)
            ratio = torch.sqrt(dt * (u * u).sum((1, 2, 3))) / amplitude
        value = ratio.detach().to(torch.float64).cpu()
        value = torch.where(torch.isfinite(value), value, torch.full_like(value, math.inf))
        better = value > best
        best = torch.where(better, value, best)
        best_v[better.to(best_v.device)] = v.detach()[better.to(v.device)]
        if it == iterations or not ratio.requires_grad:  # e.g. a policy that ignores y
            break
        (grad,) = torch.autograd.grad(-ratio.sum(), v)
        with torch.no_grad():
            grad = torch.nan_to_num(grad, nan=0.0, posinf=0.0, neginf=0.0)
            moment1.mul_(beta1).add_(grad, alpha=1 - beta1)
            moment2.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            m_hat = moment1 / (1 - beta1 ** (it + 1))
            v_hat = moment2 / (1 - beta2 ** (it + 1))
            v.sub_(lr * m_hat / (v_hat.sqrt() + adam_eps))
            v.copy_(normalised(v))
    k = int(torch.argmax(best))
    signal = scale * best_v[k] / best_v[k].norm()
    drop = None
    if hasattr(policy, "hamiltonian"):
        with torch.no_grad():
            start = state0[k : k + 1]
            _, end = _rollout(policy, signal[None], dt, method, start, structure)
            drop = float(interface.hamiltonian(start)[0] - interface.hamiltonian(end)[0])
    return GainEstimate(
        ratio=float(best[k]),
        signal=signal.detach(),
        ratios=tuple(float(r) for r in best),
        amplitude=amplitude,
        dt=dt,
        storage_drop=drop,
    )


def theorem2_bound(epsilon: float, amplitude: float, storage_drop: float | None = None) -> float:
    """Theorem 2's bound on ``|u| / |y|`` for an input of norm ``amplitude``.

    From ``epsilon |u|^2 <= |u| |y| + D`` (the summed dissipation inequality of Theorem 2, or of the
    discrete-gradient step, with ``D = H(xi_0) - H(xi_T)``; see the module docstring)::

        |u| / |y| <= (1 + sqrt(1 + 4 epsilon max(D, 0) / |y|^2)) / (2 epsilon),

    which is ``1 / epsilon`` when no storage is released (``D <= 0`` or ``None``).

    Args:
        epsilon: the controller's output strict passivity index ``> 0``.
        amplitude: ``|y| > 0``.
        storage_drop: ``D`` (e.g. :attr:`GainEstimate.storage_drop`), or ``None`` for ``0``.

    Raises:
        ValueError: a non-positive or non-finite ``epsilon`` or ``amplitude``, or a NaN ``D``.
    """
    epsilon = _positive("epsilon", epsilon)
    amplitude = _positive("amplitude", amplitude)
    d = 0.0 if storage_drop is None else float(storage_drop)
    if math.isnan(d):
        raise ValueError("storage_drop is NaN")
    d = max(d, 0.0)
    return (1.0 + math.sqrt(1.0 + 4.0 * epsilon * d / amplitude**2)) / (2.0 * epsilon)


def stored_energy(policy: nn.Module, initial_state: Tensor | None = None) -> float:
    """``H(xi_0) - inf H``: the energy the controller holds at its start, the bound's extra term.

    Every Hamiltonian of :mod:`ph_policy.hamiltonians` is ``>= 0``, and the log-cosh and quadratic
    ones reach ``0`` where ``K_i xi_i + b_i = 0`` (``K_i`` invertible), so ``H(xi_0)`` is returned:
    exact for those two, an upper bound for the neural one. ``0`` from ``xi_0 = 0`` without a bias
    (``xi = 0`` is then the Hamiltonian's minimum), the start under which the plain ``1/epsilon``
    bound holds.
    """
    interface: Any = policy
    state = _initial_states(policy, 1, initial_state)
    with torch.no_grad():
        return float(interface.hamiltonian(state)[0])


def stiffness(policy: nn.Module, initial_state: Tensor | None = None) -> float:
    """``max |lambda|`` of the linearisation ``d xi'/d xi`` of eq. (Controller) at ``xi_0``, ``y = 0``.

    The Jacobian is block diagonal (``J``, ``R`` are block diagonal and ``H`` separable): agent
    ``i``'s block is ``(J_i - R_i) Hess H_i(xi_{0,i})``, so this costs ``n`` Hessian-vector passes
    and ``N`` eigenvalue problems of size ``n``, at any ``N``. Forward Euler keeps a linear mode
    ``lambda`` stable only while ``|1 + dt lambda| < 1`` (``dt |lambda| < 2`` for a real
    ``lambda < 0``); ``dt`` times this number says how far a sampled controller is from that.
    """
    interface: Any = policy
    xi0 = _initial_states(policy, 1, initial_state)[0].detach()
    n = interface.state_dim
    with torch.no_grad():
        jr = interface.structure().jr.detach()  # (N, n, n) blocks of J - R
    columns = []
    with torch.enable_grad():
        xi = xi0.clone().requires_grad_(True)
        grad = interface.grad_hamiltonian(xi)
        for a in range(n):  # column a of every agent's (symmetric) Hessian at once
            e = torch.zeros_like(grad)
            e[..., a] = 1.0
            (col,) = torch.autograd.grad(grad, xi, e, retain_graph=a < n - 1, allow_unused=True)
            columns.append(torch.zeros_like(xi0) if col is None else col)
    hess = torch.stack(columns, dim=-1).detach()  # (N, n, n)
    blocks = (jr @ hess).to(torch.float64).cpu()
    return float(torch.linalg.eigvals(blocks).abs().max())


@dataclass(frozen=True)
class Certificate:
    """What Theorem 2 promises a pH controller as it is run, beside what is measured.

    Attributes:
        step: the step the controller runs (its own,
            :attr:`~ph_policy.PortHamiltonianController.step_method`).
        covered: whether a dissipation inequality holds per sampling period for that step: the
            discrete gradient's (Theorem 2's, for every ``dt``), or forward Euler's inside its
            region (:func:`euler_region`, ``theta < 1``); RK4 and Euler outside it: not covered.
        epsilon: the output strict passivity index.
        plain_bound: ``1 / epsilon``, the bound from a start with no stored energy.
        stored_energy: ``H(xi_0) - inf H`` (:func:`stored_energy`).
        bound: the bound at the measured amplitude with the stored energy, for every input of
            that norm: Theorem 2's (:func:`theorem2_bound` with ``D = stored_energy``), or for an
            Euler step inside its region that region's, ``(1 + sqrt(1 + 4 e (delta + E / |y|^2)))
            / (2 e)`` with ``e = (1 - theta) epsilon`` (:class:`EulerRegion`). Where ``covered``
            is false it is Theorem 2's continuous-time bound, which the step need not keep.
        gain: the measured ``|u| / |y|`` (:func:`l2_gain`, a lower bound of the true gain).
        amplitude: the input norm ``|y|`` the gain was measured at.
        dt: the sampling period.
        dt_stiffness: ``dt`` times :func:`stiffness`.
        euler_theta: :attr:`EulerRegion.theta` at ``dt`` (:func:`euler_region`; forward Euler is
            certified below ``1``), NaN for a Hamiltonian without a curvature bound.
    """

    step: str
    covered: bool
    epsilon: float
    plain_bound: float
    stored_energy: float
    bound: float
    gain: float
    amplitude: float
    dt: float
    dt_stiffness: float
    euler_theta: float

    def as_dict(self) -> dict:
        """The fields as plain data (for JSON)."""
        return dict(self.__dict__)


def certificate(
    policy: nn.Module,
    horizon_steps: int,
    dt: float,
    *,
    amplitude: float = 1.0,
    restarts: int = 4,
    iterations: int = 30,
    seed: int = 0,
    initial_state: Tensor | None = None,
) -> Certificate:
    """Measure a pH controller against both forms of Theorem 2's bound, at its own step.

    The gain is :func:`l2_gain` over ``horizon_steps`` periods of ``dt`` at input norm
    ``amplitude`` from ``initial_state`` (default: the controller's zero start), with the
    controller's own step; ``bound`` adds the stored energy to ``1/epsilon``. Where ``covered`` is
    true, ``gain <= bound`` must hold (up to the solver residual); ``gain <= plain_bound`` is
    promised only when ``stored_energy`` is ``0``.

    Raises:
        ValueError: ``policy`` is not a pH controller (it has no ``epsilon`` or Hamiltonian), or a
            bad argument of :func:`l2_gain`.
    """
    if not (hasattr(policy, "epsilon") and hasattr(policy, "hamiltonian")):
        raise ValueError(f"a certificate needs a pH controller, got {type(policy).__name__}")
    interface: Any = policy
    step = resolve_step(policy)
    est = l2_gain(
        policy,
        horizon_steps,
        dt,
        amplitude=amplitude,
        restarts=restarts,
        iterations=iterations,
        seed=seed,
        initial_state=initial_state,
    )
    energy = stored_energy(policy, initial_state)
    eps = float(interface.epsilon)
    bound = theorem2_bound(eps, amplitude, energy)
    covered = step == "discrete_gradient"
    try:
        region: EulerRegion | None = euler_region(policy, dt)
    except ValueError:  # no curvature bound (the neural Hamiltonian)
        region = None
    theta = math.nan if region is None else region.theta
    if step == "euler" and region is not None and region.inside:
        covered = True
        e = region.epsilon
        bound = (1.0 + math.sqrt(1.0 + 4.0 * e * (region.delta + energy / amplitude**2))) / (2 * e)
    return Certificate(
        step=step,
        covered=covered,
        epsilon=eps,
        plain_bound=1.0 / eps,
        stored_energy=energy,
        bound=bound,
        gain=est.ratio,
        amplitude=est.amplitude,
        dt=est.dt,
        dt_stiffness=float(dt) * stiffness(policy, initial_state),
        euler_theta=theta,
    )


@dataclass(frozen=True)
class EulerRegion:
    """Where forward Euler keeps a dissipation inequality of the pH controller (:func:`euler_region`).

    Attributes:
        theta: ``max_i dt L_i |J_i - R_i|_2^2 / lambda_min(R_i)``; the region is ``theta < 1``.
        epsilon: ``(1 - theta) epsilon``, the passivity index the Euler step keeps (``0`` outside).
        delta: ``dt max_i L_i lambda_max(G G^T)``, the input's share of the supply rate.
        gain_bound: the L2 gain bound from no stored energy,
            ``(1 + sqrt(1 + 4 epsilon' delta)) / (2 epsilon')`` (``inf`` outside the region).
    """

    theta: float
    epsilon: float
    delta: float
    gain_bound: float

    @property
    def inside(self) -> bool:
        """Whether the Euler step is certified at this ``dt`` (``theta < 1``)."""
        return self.theta < 1.0


def curvature_bounds(policy: nn.Module, scaled: bool = True) -> Tensor:
    """``L_i >= lambda_max(Hess H_i)`` everywhere, per agent ``(N,)``.

    log-cosh: ``Hess H_i = c_i K_i^T diag(sech^2 z) K_i <= c_i |K_i|_2^2 I``; quadratic:
    ``K_i^T K_i <= |K_i|_2^2 I``. The neural Hamiltonian has no such bound (its Hessian is unbounded
    in its weights and state). ``scaled``: include the factors ``s_i`` of a controller kept in the
    Euler region (:meth:`~ph_policy.PortHamiltonianController.hamiltonian_scale`).

    Raises:
        ValueError: a Hamiltonian without a curvature bound.
    """
    h: Any = getattr(policy, "H", None)
    if h is None or getattr(h, "K", None) is None:
        raise ValueError(
            f"{type(h).__name__} has no curvature bound; the Euler region needs the log-cosh or "
            "quadratic Hamiltonian"
        )
    k2 = torch.linalg.matrix_norm(h.K, ord=2) ** 2
    log_c = getattr(h, "log_amplitude", None)
    out = k2 if log_c is None else torch.exp(log_c) * k2
    interface: Any = policy
    scale = (
        interface.hamiltonian_scale() if scaled and hasattr(policy, "hamiltonian_scale") else None
    )
    return out if scale is None else scale * out


def euler_region(policy: nn.Module, dt: float) -> EulerRegion:
    r"""Whether forward Euler at ``dt`` keeps a dissipation inequality, and the gain it then certifies.

    The Euler step ``xi+ = xi + dt [(J - R) g + G y]``, ``u = G^T g`` with ``g = dH(xi)``. With
    ``L_i`` a bound of agent ``i``'s Hessian (:func:`curvature_bounds`), ``H(xi+) - H(xi) <= g^T D
    + sum_i (L_i / 2) |D_i|^2`` for the increment ``D``. The first term is ``dt (u^T y - g^T R g)``
    (``J`` is skew). With ``|a + b|^2 <= 2|a|^2 + 2|b|^2`` the second is at most
    ``dt^2 sum_i L_i |(J_i - R_i) g_i|^2 + dt^2 L_max |G y|^2``, and
    ``dt L_i |J_i - R_i|_2^2 <= theta lambda_min(R_i)`` bounds the first part by
    ``dt theta g^T R g``. Since ``R >= alpha I`` and ``alpha >= epsilon lambda_max(G G^T)``,
    ``g^T R g >= epsilon |u|^2``, so for every state and input::

        H(xi+) - H(xi) <= dt (u^T y - (1 - theta) epsilon |u|^2 + delta |y|^2),
        delta = dt L_max lambda_max(G G^T) <= dt L_max alpha / epsilon.

    Summed over a horizon from no stored energy, ``epsilon' |u|^2 <= |u| |y| + delta |y|^2``, which
    gives :attr:`EulerRegion.gain_bound`; it tends to ``1 / epsilon`` as ``dt -> 0``. Outside the
    region (``theta >= 1``) nothing is certified: the Euler step may then gain energy.

    Raises:
        ValueError: a Hamiltonian without a curvature bound, or a bad ``dt``.
    """
    dt = _positive("dt", dt)
    interface: Any = policy
    with torch.no_grad():
        lip = curvature_bounds(policy).to(torch.float64)
        s = interface.structure()
        jr = s.jr.to(torch.float64)
        r_min = torch.linalg.eigvalsh(-(jr + jr.transpose(-1, -2)) / 2)[..., 0]
        theta = float((dt * lip * torch.linalg.matrix_norm(jr, ord=2) ** 2 / r_min).max())
        delta = float(dt * lip.max() * s.alpha.to(torch.float64) / interface.epsilon)
    eps = max(0.0, 1.0 - theta) * float(interface.epsilon)
    bound = (1.0 + math.sqrt(1.0 + 4.0 * eps * delta)) / (2.0 * eps) if eps > 0 else math.inf
    return EulerRegion(theta=theta, epsilon=eps, delta=delta, gain_bound=bound)

r"""Separable Hamiltonians ``H(xi) = sum_i H_i(xi_i)`` for the pH controller.

Each module maps ``xi`` of shape ``(*B, N, n)`` to the per-agent energies ``(*B, N)`` (``forward``)
and to ``dH/dxi`` of shape ``(*B, N, n)`` (``grad``). Every ``H_i`` is ``>= 0``, continuously
differentiable and radially unbounded (Remark "Selection of Hamiltonian"), with per-agent parameters.

* ``"logcosh"``: paper eq. (hamiltonian_example), ``H_i = 1^T log cosh(K_i xi_i + b_i)`` with
  ``dH_i/dxi_i = K_i^T tanh(K_i xi_i + b_i)``; the bias ``b_i`` is optional (``bias=True``), and so
  is a learned amplitude (``amplitude=c0``): ``H_i = exp(s_i) 1^T log cosh(K_i xi_i + b_i)``,
  ``s_i`` a scalar per agent, ``log c0`` at initialisation (see :class:`LogCoshHamiltonian`).
* ``"quadratic"``: ``H_i = 1/2 |K_i xi_i + b_i|^2``, ``dH_i/dxi_i = K_i^T (K_i xi_i + b_i)``.
* ``"mlp"``: a neural Hamiltonian ``H_i = 1/2 exp(s_i) |xi_i|^2 + softplus(MLP_i(xi_i))`` with
  per-agent weights (Remark "Selection of Hamiltonian" allows MLPs); ``>= 0`` and radially unbounded
  for any weights (the quadratic term grows, the softplus is positive), gradient by autograd with
  ``create_graph`` so it trains.

Discrete gradients
------------------
Every module also offers ``discrete_grad(xi, xi_next)``: a *discrete gradient* ``gbar`` of each
``H_i`` (Gonzalez 1996; McLachlan, Quispel & Robidoux 1999), i.e. a function of the pair
``(xi_i, xi'_i)`` of agent ``i`` only, consistent (``gbar(xi, xi) = dH/dxi(xi)``) and satisfying the
discrete chain rule exactly::

    H_i(xi'_i) - H_i(xi_i) = gbar_i . (xi'_i - xi_i)                                   (DG)

* logcosh: with ``z = K_i xi_i + b_i``, ``z' = K_i xi'_i + b_i`` and the coordinate-wise divided
  difference ``q_r = (phi(z'_r) - phi(z_r)) / (z'_r - z_r)`` of ``phi = log cosh`` (``phi'(z_r)`` when
  ``z'_r = z_r``), ``gbar_i = K_i^T q``: then ``gbar_i . (xi' - xi) = q . (z' - z) = sum_r
  phi(z'_r) - phi(z_r)``. The divided difference is evaluated without cancellation through the
  identity ``phi(m + h) - phi(m - h) = 2 artanh(tanh(m) tanh(h))`` (``m`` the midpoint, ``h`` the
  half-difference), so ``q = artanh(tanh(m) tanh(h)) / h``, ``-> tanh(m)`` as ``h -> 0``.
* quadratic: the midpoint gradient ``gbar_i = K_i^T (z + z') / 2`` is exact.
* mlp: Gonzalez' midpoint discrete gradient ``gbar = dH(c) + [(H(xi') - H(xi) - dH(c) . d) / |d|^2] d``
  with ``c = (xi + xi') / 2`` and ``d = xi' - xi``, per agent (the correction, ``O(|d|^2)``, is
  dropped for ``|d| < eps_mach^(1/3)``, where its rounding noise ``~ eps_mach |H| / |d|`` would
  dominate; (DG) then holds up to ``O(|d|^3)``).
"""

from __future__ import annotations

import math
from typing import Literal, get_args

import torch
from torch import Tensor, nn

__all__ = [
    "HAMILTONIANS",
    "Hamiltonian",
    "LogCoshHamiltonian",
    "MLPHamiltonian",
    "QuadraticHamiltonian",
    "make_hamiltonian",
]

Hamiltonian = Literal["logcosh", "quadratic", "mlp"]
"""The Hamiltonians of :func:`make_hamiltonian`."""
HAMILTONIANS: tuple[str, ...] = get_args(Hamiltonian)

_LOG2 = math.log(2.0)


def log_cosh(z: Tensor) -> Tensor:
    """Overflow-free ``log cosh z = |z| + log1p(exp(-2|z|)) - log 2``."""
    a = z.abs()
    return a + torch.log1p(torch.exp(-2.0 * a)) - _LOG2


class _AffineHamiltonian(nn.Module):
    """Shared parameters ``K_i`` (``(N, n, n)``) and optional ``b_i`` (``(N, n)``).

    ``log_amplitude`` (``(N,)`` or ``None``) is the log of a learned factor on ``H``; only
    :class:`LogCoshHamiltonian` can have one (a quadratic's amplitude is already ``K`` and ``b``).
    """

    # Only on the expanded views of ph_policy.shared (how they were made: inference mode, and
    # which parameters were tracked by autograd).
    _made: tuple[bool, dict[str, bool]]

    def __init__(
        self, n_agents, state_dim, bias=False, generator=None, device=None, dtype=None
    ) -> None:
        super().__init__()
        self.log_amplitude: Tensor | None = None
        noise = 0.1 * torch.randn(n_agents, state_dim, state_dim, generator=generator, dtype=dtype)
        eye = torch.eye(state_dim, dtype=dtype)
        # tensors, not only parameters: the expanded views of ph_policy.shared hold plain tensors
        self.K: Tensor = nn.Parameter((eye + noise).to(device))
        self.b: Tensor | None = (
            nn.Parameter(torch.zeros(n_agents, state_dim, dtype=dtype, device=device))
            if bias
            else None
        )

    def affine(self, xi: Tensor) -> Tensor:
        z = torch.einsum("nab,...nb->...na", self.K, xi)
        return z if self.b is None else z + self.b

    def pullback(self, v: Tensor) -> Tensor:
        """``K_i^T v_i`` for every agent."""
        return torch.einsum("nab,...na->...nb", self.K, v)


class LogCoshHamiltonian(_AffineHamiltonian):
    r"""``H_i(xi_i) = c_i 1^T log cosh(K_i xi_i + b_i)``, paper eq. (hamiltonian_example).

    ``c_i = 1`` unless ``amplitude`` is a number ``c0 > 0``, which learns ``c_i = exp(s_i)`` (``s``
    of shape ``(N,)``, initialised at ``log c0``). Any ``c_i > 0`` keeps ``H_i >= 0``,
    smooth and radially unbounded, so Theorem 2 holds unchanged. Why it is worth a parameter: the
    storage inequality gives ``int |u|^2 dt <= (H(xi(0)) - min H) / epsilon`` with ``y = 0``, so a
    controller whose output must stay large over the horizon with small inputs (the second-order
    Kuramoto plant, ``y = x`` small) needs a large energy ``H(0) - min H ~ c_i |b_i|_1``. Without
    ``c_i`` only ``|b_i|`` can supply it, and ``K_i``, ``G`` cannot: for an output of size ``U``
    (one state, ``y = 0``) ``|z_i|`` falls towards the minimum at the rate ``epsilon U^2 / c_i``,
    so ``c_i = 1`` needs ``|b_i| ~ epsilon U^2 T``, hundreds for ``U = 10``, ``T = 3``, far beyond
    where Adam's bounded steps take ``b`` in a few thousand updates. ``c_i`` is not absorbed by
    rescaling ``xi``: ``alpha = epsilon lambda_max(G G^T)`` ties the damping to ``G``.
    """

    def __init__(
        self,
        n_agents,
        state_dim,
        bias=False,
        amplitude=None,
        generator=None,
        device=None,
        dtype=None,
    ):
        super().__init__(n_agents, state_dim, bias, generator, device, dtype)
        if amplitude is not None:
            if isinstance(amplitude, bool) or not float(amplitude) > 0 or math.isinf(amplitude):
                raise ValueError(f"amplitude must be a finite number > 0, got {amplitude!r}")
            s0 = torch.full((n_agents,), math.log(amplitude), dtype=dtype, device=device)
            self.log_amplitude = nn.Parameter(s0)

    def _scaled(self, v: Tensor) -> Tensor:
        return v if self.log_amplitude is None else torch.exp(self.log_amplitude)[:, None] * v

    def forward(self, xi: Tensor) -> Tensor:
        """Per-agent energies ``(*B, N)``."""
        h = log_cosh(self.affine(xi)).sum(-1)
        return h if self.log_amplitude is None else torch.exp(self.log_amplitude) * h

    def grad(self, xi: Tensor) -> Tensor:
        """Closed-form ``dH_i/dxi_i = c_i K_i^T tanh(K_i xi_i + b_i)``, shape ``(*B, N, n)``."""
        return self._scaled(self.pullback(torch.tanh(self.affine(xi))))

    def discrete_grad(self, xi: Tensor, xi_next: Tensor) -> Tensor:
        """Exact discrete gradient ``c_i K_i^T q`` (coordinate-wise divided difference, eq. (DG))."""
        q = log_cosh_divided_difference(self.affine(xi), self.affine(xi_next))
        return self._scaled(self.pullback(q))


class QuadraticHamiltonian(_AffineHamiltonian):
    """``H_i(xi_i) = 1/2 |K_i xi_i + b_i|^2``."""

    def forward(self, xi: Tensor) -> Tensor:
        """Per-agent energies ``(*B, N)``."""
        z = self.affine(xi)
        return 0.5 * (z * z).sum(-1)

    def grad(self, xi: Tensor) -> Tensor:
        """Closed-form ``dH_i/dxi_i = K_i^T (K_i xi_i + b_i)``, shape ``(*B, N, n)``."""
        return self.pullback(self.affine(xi))

    def discrete_grad(self, xi: Tensor, xi_next: Tensor) -> Tensor:
        """Midpoint discrete gradient ``K_i^T (z + z') / 2``, exact for a quadratic (eq. (DG))."""
        return self.pullback(0.5 * (self.affine(xi) + self.affine(xi_next)))


class MLPHamiltonian(nn.Module):
    r"""Neural Hamiltonian ``H_i(xi_i) = 1/2 exp(s_i) |xi_i|^2 + softplus(f_i(xi_i))``.

    ``f_i`` is a per-agent MLP ``R^n -> R`` (``depth`` hidden layers of width ``hidden``, tanh),
    evaluated for all agents at once with a broadcast batched matmul over per-agent weight tensors
    ``(N, out, in)`` (no loop over agents). ``H_i >= 0`` and ``H_i >= 1/2 exp(s_i) |xi_i|^2`` for
    any weights: radially unbounded (Remark "Selection of Hamiltonian"), and separable, so
    ``dH/dxi_i`` depends on ``xi_i`` only.
    ``grad`` uses autograd with ``create_graph=True`` whenever gradients are enabled, so a loss on
    ``u = G^T dH`` trains the MLP (second-order autograd through the Hamiltonian).

    Args:
        n_agents, state_dim: ``N`` and ``n``.
        hidden: width of the hidden layers.
        depth: number of hidden layers (``>= 1``).
        generator, device, dtype: initialisation (``nn.Linear``'s law, from ``generator``).
    """

    def __init__(
        self, n_agents, state_dim, hidden=16, depth=2, generator=None, device=None, dtype=None
    ):
        super().__init__()
        for name, val in (("hidden", hidden), ("depth", depth)):
            if not isinstance(val, int) or isinstance(val, bool) or val < 1:
                raise ValueError(f"mlp hamiltonian: {name} must be a positive integer, got {val!r}")
        sizes = [state_dim] + [hidden] * depth + [1]

        def uniform(shape, fan_in):
            u = torch.rand(shape, generator=generator, dtype=torch.float64)
            return ((2.0 * u - 1.0) / math.sqrt(fan_in)).to(device=device, dtype=dtype)

        self.log_scale = nn.Parameter(torch.zeros(n_agents, dtype=dtype, device=device))
        self.weights = nn.ParameterList(
            [
                nn.Parameter(uniform((n_agents, o, i), i))
                for i, o in zip(sizes[:-1], sizes[1:], strict=True)
            ]
        )
        self.biases = nn.ParameterList(
            [
                nn.Parameter(uniform((n_agents, o), i))
                for i, o in zip(sizes[:-1], sizes[1:], strict=True)
            ]
        )

    def mlp(self, xi: Tensor) -> Tensor:
        """Per-agent MLP outputs ``f_i(xi_i)``, shape ``(*B, N)``."""
        h = xi
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = (w @ h[..., None]).squeeze(-1) + b  # batched per-agent matmul (faster than einsum)
            if k < last:
                h = torch.tanh(h)
        return h.squeeze(-1)

    def forward(self, xi: Tensor) -> Tensor:
        """Per-agent energies ``(*B, N)``."""
        quad = 0.5 * torch.exp(self.log_scale) * (xi * xi).sum(-1)
        return quad + nn.functional.softplus(self.mlp(xi))

    def grad(self, xi: Tensor) -> Tensor:
        """``dH_i/dxi_i`` by autograd, shape ``(*B, N, n)`` (differentiable when grad is enabled)."""
        create = torch.is_grad_enabled()
        with torch.enable_grad():
            x = xi if xi.requires_grad else xi.detach().requires_grad_(True)
            (g,) = torch.autograd.grad(self.forward(x).sum(), x, create_graph=create)
        return g

    def discrete_grad(self, xi: Tensor, xi_next: Tensor) -> Tensor:
        """Gonzalez' midpoint discrete gradient, per agent (eq. (DG))."""
        d = xi_next - xi
        g_mid = self.grad(0.5 * (xi + xi_next))
        dh = self.forward(xi_next) - self.forward(xi)  # (*B, N)
        d2 = (d * d).sum(-1)
        # below |d| = eps_mach^(1/3) the correction (O(|d|^2)) is dominated by the rounding noise of
        # dh - g_mid . d (~ eps_mach |H| / |d|); dropping it there breaks (DG) by O(|d|^3) only
        tiny = torch.finfo(d.dtype).eps ** (2.0 / 3.0)
        safe = torch.where(d2 > tiny, d2, torch.ones_like(d2))
        coef = torch.where(d2 > tiny, (dh - (g_mid * d).sum(-1)) / safe, torch.zeros_like(d2))
        return g_mid + coef[..., None] * d


def log_cosh_divided_difference(z: Tensor, z_next: Tensor) -> Tensor:
    r"""``(log cosh z' - log cosh z) / (z' - z)`` elementwise, ``tanh(z)`` where ``z' = z``.

    Cancellation-free: with ``m = (z + z') / 2`` and ``h = (z' - z) / 2``,
    ``log cosh(m + h) - log cosh(m - h) = log((1 + t th) / (1 - t th)) = 2 artanh(t th)`` where
    ``t = tanh m`` and ``th = tanh h``; so the quotient is ``artanh(t th) / h``, used for
    ``|h| <= 1/2`` (there ``|t th| < 0.47`` and ``artanh`` is well conditioned). For ``|h| > 1/2`` the
    plain quotient has no cancellation. Differentiable everywhere (safe denominators).
    """
    m = 0.5 * (z + z_next)
    h = 0.5 * (z_next - z)
    small = h.abs() <= 0.5
    zero = h == 0
    h_safe = torch.where(zero, torch.ones_like(h), h)
    near = torch.atanh(torch.tanh(m) * torch.tanh(torch.where(small, h, torch.zeros_like(h))))
    near = torch.where(zero, torch.tanh(m), near / h_safe)
    far_den = torch.where(small, torch.ones_like(h), 2.0 * h)
    far = (log_cosh(z_next) - log_cosh(z)) / far_den
    return torch.where(small, near, far)


def make_hamiltonian(
    name: str, n_agents: int, state_dim: int, generator=None, device=None, dtype=None, **kwargs
) -> nn.Module:
    """Build the Hamiltonian called ``name`` (one of :data:`HAMILTONIANS`)."""
    classes = {
        "logcosh": LogCoshHamiltonian,
        "quadratic": QuadraticHamiltonian,
        "mlp": MLPHamiltonian,
    }
    if name not in classes:
        raise ValueError(f"unknown hamiltonian {name!r}; choose one of {HAMILTONIANS}")
    return classes[name](
        n_agents, state_dim, generator=generator, device=device, dtype=dtype, **kwargs
    )

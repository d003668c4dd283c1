r"""Separable Hamiltonians ``H(xi) = sum_i H_i(xi_i)`` for the pH controller.

Each module maps ``xi`` of shape ``(*B, N, n)`` to the per-agent energies ``(*B, N)`` (``forward``)
and to ``dH/dxi`` of shape ``(*B, N, n)`` (``grad``). Every ``H_i`` is ``>= 0``, continuously
differentiable and radially unbounded (Remark "Selection of Hamiltonian"), with per-agent parameters.

* ``"logcosh"``: paper eq. (hamiltonian_example), ``H_i = 1^T log cosh(K_i xi_i + b_i)`` with
  ``dH_i/dxi_i = K_i^T tanh(K_i xi_i + b_i)``; the bias ``b_i`` is optional (``bias=True``).
* ``"quadratic"``: ``H_i = 1/2 |K_i xi_i + b_i|^2``, ``dH_i/dxi_i = K_i^T (K_i xi_i + b_i)``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

__all__ = ["HAMILTONIANS", "LogCoshHamiltonian", "QuadraticHamiltonian", "make_hamiltonian"]

HAMILTONIANS = ("logcosh", "quadratic", "mlp")

_LOG2 = math.log(2.0)


def log_cosh(z: Tensor) -> Tensor:
    """Overflow-free ``log cosh z = |z| + log1p(exp(-2|z|)) - log 2``."""
    a = z.abs()
    return a + torch.log1p(torch.exp(-2.0 * a)) - _LOG2


class _AffineHamiltonian(nn.Module):
    """Shared parameters ``K_i`` (``(N, n, n)``) and optional ``b_i`` (``(N, n)``)."""

    def __init__(self, n_agents, state_dim, bias=False, generator=None, device=None, dtype=None):
        super().__init__()
        noise = 0.1 * torch.randn(n_agents, state_dim, state_dim, generator=generator, dtype=dtype)
        eye = torch.eye(state_dim, dtype=dtype)
        self.K = nn.Parameter((eye + noise).to(device))
        self.b = (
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
    """``H_i(xi_i) = 1^T log cosh(K_i xi_i + b_i)``, paper eq. (hamiltonian_example)."""

    def forward(self, xi: Tensor) -> Tensor:
        """Per-agent energies ``(*B, N)``."""
        return log_cosh(self.affine(xi)).sum(-1)

    def grad(self, xi: Tensor) -> Tensor:
        """Closed-form ``dH_i/dxi_i = K_i^T tanh(K_i xi_i + b_i)``, shape ``(*B, N, n)``."""
        return self.pullback(torch.tanh(self.affine(xi)))


class QuadraticHamiltonian(_AffineHamiltonian):
    """``H_i(xi_i) = 1/2 |K_i xi_i + b_i|^2``."""

    def forward(self, xi: Tensor) -> Tensor:
        """Per-agent energies ``(*B, N)``."""
        z = self.affine(xi)
        return 0.5 * (z * z).sum(-1)

    def grad(self, xi: Tensor) -> Tensor:
        """Closed-form ``dH_i/dxi_i = K_i^T (K_i xi_i + b_i)``, shape ``(*B, N, n)``."""
        return self.pullback(self.affine(xi))


def make_hamiltonian(
    name: str, n_agents: int, state_dim: int, generator=None, device=None, dtype=None, **kwargs
) -> nn.Module:
    """Build the Hamiltonian called ``name`` (one of :data:`HAMILTONIANS`)."""
    classes = {"logcosh": LogCoshHamiltonian, "quadratic": QuadraticHamiltonian}
    if name not in classes:
        raise ValueError(f"unknown hamiltonian {name!r}; choose one of {HAMILTONIANS}")
    return classes[name](
        n_agents, state_dim, generator=generator, device=device, dtype=dtype, **kwargs
    )

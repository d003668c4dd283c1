r"""A transferable pH controller: one set of weights for every agent, on any communication graph.

:class:`SharedPortHamiltonianController` is the controller of eq. (Controller) whose per-agent and
per-edge blocks are *expanded views* of a few shared parameters, the same for every agent::

    J_i      = A - A^T                                   (A: n x n, shared)
    Lambda_i = diag(exp(d))                              (d: n, shared)
    H_i      = H_shared(xi_i)                            (K, b, amplitude or MLP weights, shared)
    G_ii     = G_self,  G_ij = G_nb / sqrt(deg_i deg_j)  (j a neighbour of i, i != j)

``deg_i`` is the number of neighbours of agent ``i`` (the self-loop not counted). In Kronecker
form ``G = I_N (x) G_self + Ahat (x) G_nb`` with ``Ahat = D^{-1/2} A_c D^{-1/2}`` the symmetrically
normalised adjacency of the communication graph. No parameter depends on ``N`` or on the edges,
so the same weights run on any graph (:meth:`SharedPortHamiltonianController.on_graph`).

Why the guarantee holds for every weight value: the controller *is* a
:class:`~ph_policy.controller.PortHamiltonianController` whose ``A``, ``d``, ``G`` and Hamiltonian
parameters take these particular values; Theorem 2 holds for any values, so it holds here.
``alpha = epsilon * bound(lambda_max(G G^T))`` is computed by the parent from the expanded ``G`` of
the actual graph (the same certified ``"collatz"`` / ``"schur"`` bounds or the ``"exact"`` value),
at every call, so it is never a bound taken from another graph.

Why ``1 / sqrt(deg_i deg_j)``: ``Ahat`` is symmetric and similar to the row-stochastic
``D^{-1} A_c``, so its eigenvalues lie in ``[-1, 1]`` and ``|Ahat|_2 <= 1`` on every graph; hence
``lambda_max(G G^T) = |G|_2^2 <= (|G_self|_2 + |G_nb|_2)^2`` whatever the size, the degrees or the
topology, and ``alpha`` (the controller's damping, thus its time scale) stays of the same order
when the weights move to another graph. The row normalisation ``1 / deg_i`` does not have this
property (on a star with ``N - 1`` leaves ``|D^{-1} A_c|_2 >= sqrt(N - 1)``: the hub's column), nor
does the plain sum (``|A_c|_2`` up to the largest degree). The weight is also symmetric,
``w_ij = w_ji``, so a link carries the same weight in the injection ``G y`` and in the output
``u = G^T dH/dxi``.

Every path of the parent runs unchanged (dynamics, the Euler and discrete-gradient steps, the fused
Euler step of :mod:`ph_policy.euler_step`, the fast discrete-gradient solver of
:mod:`ph_policy.discrete_affine`, the TorchRL wrapper, :mod:`ph_policy.analysis`): ``A``, ``d`` and
``G`` are properties that expand the shared parameters at each read, and ``H`` is a Hamiltonian of
the parent's class (logcosh / quadratic) whose ``K``, ``b`` and ``log_amplitude`` are
``expand`` views of the shared ones. Views share their parameter's storage and version counter, so
an in-place change of a shared weight is seen by every later step and invalidates the
discrete-gradient constants cached on a :class:`~ph_policy.controller.PHStructure` (keyed on the
version counters); the views are rebuilt when the parameter object, its storage (``.to``,
``.double()``) or the autograd mode they need changes. The ``"mlp"`` Hamiltonian is used as is: its
per-agent batched matmul broadcasts one agent's weights over all ``N``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from .controller import PortHamiltonianController, StepMethod
from .hamiltonians import _AffineHamiltonian, make_hamiltonian

__all__ = ["SharedPortHamiltonianController"]

_SHARED = ("A_shared", "d_shared", "G_self", "G_nb")


class SharedPortHamiltonianController(PortHamiltonianController):
    r"""Weight-shared distributed pH controller: eq. (Controller) with one set of weights for all.

    Output strictly passive for any weights and on any graph (Theorem 2: L2 gain at most
    ``1/epsilon`` plus the stored-energy term, as for the parent class); see the module
    docstring for what is shared, the degree normalisation of ``G`` and why the bound holds.

    Parameters (``n = state_dim``, ``m = input_dim``): ``A_shared`` ``(n, n)``, ``d_shared``
    ``(n,)``, ``G_self`` and ``G_nb`` ``(n, m)``, and ``H_shared``, the Hamiltonian of one agent
    (``K`` ``(1, n, n)``, optional ``b`` ``(1, n)`` and ``log_amplitude`` ``(1,)``, or the MLP's
    weights). ``A``, ``d``, ``G`` and ``H`` read as in :class:`PortHamiltonianController`
    (per-agent / per-edge, expanded); they cannot be assigned. Buffers of the graph (not stored,
    rebuilt from it): ``edge_weight`` ``(E_c,)``, 1 on the self-loops and ``1 / sqrt(deg_i deg_j)``
    on the links, and the mask ``is_self`` ``(E_c,)``.

    Args:
        adjacency: communication graph (``N x N`` array or networkx graph) with at least one link.
        state_dim, input_dim, epsilon, hamiltonian, hamiltonian_kwargs, alpha_bound,
            collatz_iters, init_scale, seed, device, dtype, step_method: as for
            :class:`PortHamiltonianController` (there is no ``decentralised``: ``G_nb`` needs the
            links).

    Raises:
        ValueError: as for :class:`PortHamiltonianController`, or a graph without links.
    """

    edge_weight: Tensor  # buffers of the graph (register_buffer in _init_parameters)
    is_self: Tensor

    def __init__(
        self,
        adjacency,
        state_dim: int = 2,
        input_dim: int = 1,
        epsilon: float = 0.85,
        hamiltonian: str = "logcosh",
        hamiltonian_kwargs: dict | None = None,
        alpha_bound: str = "collatz",
        init_scale: float = 0.5,
        seed: int = 0,
        device=None,
        dtype=torch.float32,
        collatz_iters: int = 8,
        step_method: StepMethod = "discrete_gradient",
    ):
        super().__init__(
            adjacency,
            state_dim=state_dim,
            input_dim=input_dim,
            epsilon=epsilon,
            hamiltonian=hamiltonian,
            hamiltonian_kwargs=hamiltonian_kwargs,
            decentralised=False,
            alpha_bound=alpha_bound,
            init_scale=init_scale,
            seed=seed,
            device=device,
            dtype=dtype,
            collatz_iters=collatz_iters,
            step_method=step_method,
        )
        del self._init_kwargs["decentralised"]  # constructor_args() matches this signature

    def _init_parameters(self, gen, init_scale, hamiltonian, hamiltonian_kwargs, device, dtype):
        """The shared parameters and the degree weights of the edges (the parent's hook)."""
        row, col = self.row.cpu().numpy(), self.col.cpu().numpy()
        links = row != col
        if not links.any():
            raise ValueError(
                f"the communication graph has no links between its {self.n_agents} agents; "
                "a shared controller needs at least one (its neighbour block G_nb acts on them)"
            )
        deg = np.bincount(row[links], minlength=self.n_agents).astype(np.float64)
        weight = np.ones(len(row))
        weight[links] = 1.0 / np.sqrt(deg[row[links]] * deg[col[links]])
        self.register_buffer(
            "edge_weight",
            torch.as_tensor(weight, dtype=dtype, device=device),
            persistent=False,
        )
        self.register_buffer("is_self", torch.as_tensor(~links, device=device), persistent=False)
        n, m = self.state_dim, self.input_dim

        def randn(*shape):
            return (init_scale * torch.randn(*shape, generator=gen, dtype=dtype)).to(device)

        self.A_shared = nn.Parameter(randn(n, n))
        self.d_shared = nn.Parameter(torch.full((n,), -2.0, dtype=dtype, device=device))
        self.G_self = nn.Parameter(randn(n, m))
        self.G_nb = nn.Parameter(randn(n, m))
        self.H_shared = make_hamiltonian(
            hamiltonian, 1, n, generator=gen, device=device, dtype=dtype, **hamiltonian_kwargs
        )

    # ------------------------------------------------------------------ expanded views
    @property
    def A(self) -> Tensor:
        """``A_i = A_shared`` for every agent, ``(N, n, n)`` (a view)."""
        return self.A_shared.expand(self.n_agents, -1, -1)

    @property
    def d(self) -> Tensor:
        """``d_i = d_shared`` for every agent, ``(N, n)`` (a view)."""
        return self.d_shared.expand(self.n_agents, -1)

    @property
    def G(self) -> Tensor:
        """The blocks ``G_ii = G_self``, ``G_ij = G_nb / sqrt(deg_i deg_j)``, ``(E_c, n, m)``."""
        g = torch.where(self.is_self[:, None, None], self.G_self, self.G_nb)
        return g * self.edge_weight[:, None, None]

    @property
    def H(self) -> nn.Module:
        """The Hamiltonian of all ``N`` agents: ``H_shared`` expanded (logcosh / quadratic) or as is.

        For the affine Hamiltonians a module of ``H_shared``'s own class whose ``K``, ``b`` and
        ``log_amplitude`` are ``expand`` views of ``H_shared``'s parameters (so the fused and fast
        paths, which need that class and ``(N, ...)`` shapes, accept it). The same module is
        returned while the views are valid (the discrete-gradient cache keys on their identity).
        """
        shared = self.H_shared
        if not isinstance(shared, _AffineHamiltonian):
            return shared  # the MLP Hamiltonian broadcasts one agent's weights over all N
        h = self.__dict__.get("_expanded_h")
        if h is None or not _views_valid(h, shared):
            h = _expand_hamiltonian(shared, self.n_agents)
            object.__setattr__(self, "_expanded_h", h)  # not a submodule: no state of its own
        return h

    def __getstate__(self):
        """Pickle / ``copy.deepcopy`` without the views (rebuilt on first use)."""
        state = self.__dict__.copy()
        state.pop("_expanded_h", None)
        return state

    # ------------------------------------------------------------------ transfer
    def on_graph(self, adjacency, share: bool = False) -> SharedPortHamiltonianController:
        """The same controller (weights, ``epsilon``, Hamiltonian, bound) on another graph.

        Args:
            adjacency: the new communication graph (any size and topology, at least one link).
            share: ``True`` ties the new controller to these very parameters (training one trains
                both); ``False`` (default) copies them.

        Returns:
            A :class:`SharedPortHamiltonianController` on ``adjacency``, on this one's device and
            dtype; its ``alpha`` is computed from its own expanded ``G`` (Theorem 2 holds there).
        """
        kwargs = {k: v for k, v in self._init_kwargs.items() if k != "dtype"}
        like = self.G_self
        new = type(self)(adjacency, device=like.device, dtype=like.dtype, **kwargs)
        if share:
            for name in _SHARED:
                setattr(new, name, getattr(self, name))
            new.H_shared = self.H_shared
        else:
            mine = dict(self.named_parameters())
            with torch.no_grad():
                for name, p in new.named_parameters():
                    p.copy_(mine[name])
        return new


def _expand_hamiltonian(shared: _AffineHamiltonian, n_agents: int) -> _AffineHamiltonian:
    """A parameter-free module of ``shared``'s class reading ``shared``'s weights for ``N`` agents.

    The views are made with autograd on (also inside ``no_grad``), so they pass gradients whenever
    their parameter requires one; ``_made`` records how they were made for :func:`_views_valid`.
    """
    h = type(shared).__new__(type(shared))
    nn.Module.__init__(h)
    inference = torch.is_inference_mode_enabled()
    with torch.enable_grad():
        h.K = shared.K.expand(n_agents, -1, -1)
        h.b = None if shared.b is None else shared.b.expand(n_agents, -1)
        s = shared.log_amplitude
        h.log_amplitude = None if s is None else s.expand(n_agents)
    tracked = {
        name: p is not None and p.requires_grad and not inference for name, p in _params(shared)
    }
    h._made = (inference, tracked)
    return h


def _params(h: nn.Module):
    return [(name, getattr(h, name)) for name in ("K", "b", "log_amplitude")]


def _views_valid(h: _AffineHamiltonian, shared: nn.Module) -> bool:
    """Whether ``h``'s views still read ``shared``'s current parameters with the autograd needed."""
    inference, tracked = h._made
    if inference and not torch.is_inference_mode_enabled():
        return False  # views made in inference mode cannot be used outside it
    for name, p in _params(shared):
        view = getattr(h, name)
        if p is None or view is None:
            if p is not view:
                return False
            continue
        if view._base is not p or view.data_ptr() != p.data_ptr() or view.dtype != p.dtype:
            return False  # another parameter object, or moved / converted (.to, .double)
        if view.device != p.device or tracked[name] != (p.requires_grad and not inference):
            return False  # requires_grad switched since the views were made
    return True

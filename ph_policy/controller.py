r"""The distributed port-Hamiltonian controller of Zakwan & Ferrari-Trecate, eq. (Controller).

For ``N`` sub-controllers on a communication graph ``P_c`` (self-loops included: every agent sees
itself), with state ``xi`` of shape ``(*B, N, n)`` (``n = state_dim``) and input ``y`` / output ``u``
of shape ``(*B, N, m)`` (``m = input_dim``)::

    xi' = [J - (alpha I + Lambda)] dH/dxi (xi) + G y          (eq. Controller)
    u   = G^T dH/dxi (xi)

* ``J = blkdiag(J_i)``, ``J_i = A_i - A_i^T`` with ``A_i`` free: skew-symmetric for any ``A``.
* ``Lambda = diag(exp(d))`` with ``d`` free: positive diagonal.
* ``G`` block-sparse with exactly the pattern of ``P_c``: one free ``n x m`` block ``G_ij`` for every
  ``(i, j)`` with ``P_c[i, j] = 1``; ``(G y)_i = sum_{j in N_c(i)} G_ij y_j`` and
  ``u_j = sum_{i : j in N_c(i)} G_ij^T dH_i``. With ``decentralised=True``, ``G = blkdiag(G_i)`` (the
  paper's footnote).
* ``alpha >= epsilon * lambda_max(G G^T)``, recomputed from the current parameters at every call
  (Theorem 2 needs only the inequality); see :meth:`PortHamiltonianController.alpha`.
* ``H(xi) = sum_i H_i(xi_i)`` is separable across agents (see :mod:`ph_policy.hamiltonians`), so
  ``dH/dxi_i`` depends on ``xi_i`` alone and each sub-controller stays local.

Sign convention and loop closure
--------------------------------
With this ``u`` the storage function satisfies, for every ``xi`` and ``y`` (Theorem 2 / its proof)::

    dH/dt = dH^T xi' = -dH^T (alpha I + Lambda) dH + u^T y  <=  u^T y - epsilon |u|^2,

i.e. the controller is epsilon-output-strictly passive from ``y`` to ``u``: integrated,
``epsilon |u|^2 <= <u, y> + H(xi_0) - H(xi_T)``, so ``|u| <= |y| / epsilon`` plus a term for the stored energy
``H(xi_0) - min H`` (:func:`ph_policy.theorem2_bound`); the gain is at most ``1 / epsilon`` from a
state at the Hamiltonian's minimum. The paper closes the loop in *negative* feedback (Fig.
small_gain_theorem): the plant receives ``-u``. :func:`plant_gain` is that interconnection, used
everywhere the loop is closed.

Locality: ``xi_i'`` depends on ``xi_i`` and on ``y_j`` for ``j in N_c(i)``; ``u_i`` depends on ``xi_j``
for ``j`` with ``i in N_c(j)`` (= ``N_c(i)``, the graph is undirected). The forward pass costs
``O(|E_c|)``; no dense ``Nn x Nn`` object is built (only :meth:`matrices`, for tests, builds them).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import networkx as nx
import numpy as np
import torch
from torch import Tensor, nn

from .euler_step import AffineEulerStep, fused_kind, structure_ops
from .hamiltonians import HAMILTONIANS, make_hamiltonian

__all__ = [
    "PortHamiltonianController",
    "PHStructure",
    "STEP_METHODS",
    "StepMethod",
    "resolve_step",
    "ALPHA_BOUNDS",
    "AlphaBound",
    "plant_gain",
    "communication_pattern",
    "communication_edges",
    "dtype_name",
    "graph_from_record",
    "graph_record",
]

StepMethod = Literal["euler", "rk4", "discrete_gradient"]
"""The controller's own steps over one sampling period (:meth:`PortHamiltonianController.step`)."""
STEP_METHODS: tuple[str, ...] = get_args(StepMethod)


def resolve_step(policy, method: str | None = None) -> str:
    """The step a consumer runs ``policy`` with: ``method`` when given, else the policy's own.

    A pH controller carries its step (:attr:`PortHamiltonianController.step_method`, saved with
    it); a consumer told to run another one warns once per call site, naming both. Policies without
    an own step (the baselines, whose ``step`` has no method to choose) resolve to ``method`` or
    ``"euler"``.

    Raises:
        ValueError: ``method`` is not one of :data:`STEP_METHODS`.
    """
    own = getattr(policy, "step_method", None)
    if method is None:
        return own if own is not None else "euler"
    if method not in STEP_METHODS:
        raise ValueError(f"unknown step method {method!r}; choose one of {STEP_METHODS}")
    if own is not None and method != own:
        warnings.warn(
            f"{type(policy).__name__} was built with the {own!r} step; running it with "
            f"{method!r} as told",
            stacklevel=3,
        )
    return method


AlphaBound = Literal["collatz", "schur", "exact"]
"""Bounds of ``lambda_max(G G^T)`` in ``alpha`` (:meth:`PortHamiltonianController.lambda_max_bound`)."""
ALPHA_BOUNDS: tuple[str, ...] = get_args(AlphaBound)


def plant_gain(u: Tensor) -> Tensor:
    """Negative-feedback interconnection of the paper: the plant's input is ``-u``.

    ``u`` is the controller output ``G^T dH/dxi`` of shape ``(*B, N, 1)``; the returned gain has the
    plant's shape ``(*B, N)`` (a positive gain is attractive in :mod:`kuramoto_env.physics`).
    """
    return -u.squeeze(-1)


def communication_pattern(adjacency) -> np.ndarray:
    """Validate a communication graph and return its boolean ``N x N`` pattern with self-loops.

    Args:
        adjacency: an ``N x N`` array-like of 0/1 (or non-negative weights; any non-zero entry is a
            link) or an undirected ``networkx.Graph`` on nodes ``0..N-1``.

    Raises:
        ValueError: non-square, asymmetric, NaN/inf, negative entries, fewer than 2 nodes, or a directed
            graph.
    """
    if isinstance(adjacency, nx.Graph):
        if adjacency.is_directed():
            raise ValueError("the communication graph must be undirected")
        n = adjacency.number_of_nodes()
        a = nx.to_numpy_array(adjacency, nodelist=sorted(adjacency.nodes), weight=None)
    else:
        if isinstance(adjacency, Tensor):
            adjacency = adjacency.detach().cpu().numpy()
        a = np.asarray(adjacency, dtype=np.float64)
        if a.ndim != 2 or a.shape[0] != a.shape[1]:
            raise ValueError(f"adjacency must be a square N x N matrix, got shape {a.shape}")
        n = a.shape[0]
        if not np.all(np.isfinite(a)):
            raise ValueError("adjacency contains NaN or inf")
        if np.any(a < 0):
            raise ValueError("adjacency has negative entries")
        if not np.array_equal(a != 0, (a != 0).T):
            raise ValueError(
                "adjacency is not symmetric; the communication graph must be undirected"
            )
    if n < 2:
        raise ValueError(f"need at least 2 agents, got {n}")
    pattern = a != 0
    np.fill_diagonal(pattern, True)
    return pattern


def communication_edges(adjacency) -> tuple[int, np.ndarray, np.ndarray]:
    """Sparse form of :func:`communication_pattern`: ``(N, row, col)``, self-loops included.

    ``(row[e], col[e])`` are the non-zero entries of the pattern in row-major order. For a networkx
    graph (nodes in sorted order) the cost is ``O(N + |E|)`` and no ``N x N`` array is built, so
    large graphs (``N = 10^5``) are fine; arrays go through :func:`communication_pattern`.
    """
    if not isinstance(adjacency, nx.Graph):
        pattern = communication_pattern(adjacency)
        row, col = np.nonzero(pattern)
        return pattern.shape[0], row, col
    if adjacency.is_directed():
        raise ValueError("the communication graph must be undirected")
    nodes = sorted(adjacency.nodes)
    n = len(nodes)
    if n < 2:
        raise ValueError(f"need at least 2 agents, got {n}")
    index = {v: i for i, v in enumerate(nodes)}
    pairs = np.array([(index[a], index[b]) for a, b in adjacency.edges() if a != b], dtype=np.int64)
    pairs = pairs.reshape(-1, 2)
    diag = np.arange(n, dtype=np.int64)
    row = np.concatenate([pairs[:, 0], pairs[:, 1], diag])
    col = np.concatenate([pairs[:, 1], pairs[:, 0], diag])
    key = np.unique(row * n + col)
    return n, key // n, key % n


def graph_record(n: int, row, col) -> dict:
    """A communication graph as plain data: ``{"n": N, "edges": (E, 2) int64 tensor}``.

    The edges are the pairs ``i < j`` among ``(row[e], col[e])`` (self-loops and the mirrored
    pairs dropped, sorted); :func:`graph_from_record` turns the record back into a graph with the
    same :func:`communication_pattern`.

    Args:
        n: number of nodes ``N``.
        row: first endpoints of the links (any order, either direction).
        col: second endpoints.
    """
    row, col = np.asarray(row, dtype=np.int64), np.asarray(col, dtype=np.int64)
    lo, hi = np.minimum(row, col), np.maximum(row, col)
    keep = lo != hi
    key = np.unique(lo[keep] * n + hi[keep])
    edges = np.stack([key // n, key % n], axis=1)
    return {"n": int(n), "edges": torch.as_tensor(edges, dtype=torch.int64).reshape(-1, 2)}


def graph_from_record(record: dict) -> nx.Graph:
    """The undirected graph on nodes ``0..N-1`` of a :func:`graph_record`.

    Raises:
        ValueError: not a record (``n`` a positive integer, ``edges`` an ``(E, 2)`` integer array
            of nodes below ``n``).
    """
    if not isinstance(record, dict) or set(record) != {"n", "edges"}:
        raise ValueError(f"a graph record has the keys 'n' and 'edges', got {record!r:.80}")
    n, edges = record["n"], torch.as_tensor(record["edges"])
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ValueError(f"graph record: n must be a positive integer, got {n!r}")
    if edges.dtype.is_floating_point or edges.dim() != 2 or edges.shape[1] != 2:
        raise ValueError(f"graph record: edges must be an (E, 2) integer array, got {edges.shape}")
    if edges.numel() and (int(edges.min()) < 0 or int(edges.max()) >= n):
        raise ValueError(f"graph record: edges name nodes outside 0..{n - 1}")
    graph = nx.Graph()
    graph.add_nodes_from(range(n))
    graph.add_edges_from(edges.tolist())
    return graph


def dtype_name(dtype) -> str:
    """``torch.float32 -> "float32"`` (``None``: the default dtype's name)."""
    dtype = torch.get_default_dtype() if dtype is None else dtype
    if not isinstance(dtype, torch.dtype):
        raise ValueError(f"dtype must be a torch.dtype, got {dtype!r}")
    return str(dtype).removeprefix("torch.")


@dataclass(frozen=True)
class PHStructure:
    """The controller's structured matrices, materialised once per parameter value.

    Computing them once per rollout (rather than once per step) is what keeps a closed-loop
    simulation cheap: the parameters do not change within a rollout.

    Attributes:
        jr: ``(N, n, n)`` blocks of ``J - (alpha I + Lambda)``.
        g: ``(E_c, n, m)`` blocks ``G_ij`` of the block-sparse ``G``, one per communication edge.
        alpha: the scalar damping ``alpha`` (a 0-d tensor).
        cache: per-rollout constants derived from these matrices (the discrete-gradient step's,
            see :mod:`ph_policy.discrete_affine`), filled on first use.
        h_scale: ``(N,)`` factors ``s_i <= 1`` on the Hamiltonians of a controller kept in the
            Euler region (``certified_euler_dt``), else ``None``.
    """

    jr: Tensor
    g: Tensor
    alpha: Tensor
    h_scale: Tensor | None = None
    cache: dict = field(default_factory=dict, repr=False, compare=False)


class PortHamiltonianController(nn.Module):
    """Distributed pH controller, output strictly passive for any parameters (Theorem 2).

    Its L2 gain is at most ``1/epsilon`` plus the stored-energy term ``H(xi_0) - min H``
    (:func:`ph_policy.theorem2_bound`); the step that keeps this per sampling period is the
    discrete gradient (:attr:`step_method`, the default).

    Args:
        adjacency: communication graph, ``N x N`` array or networkx graph (self-loops are added).
        state_dim: ``n``, state size of each sub-controller (2 in the paper).
        input_dim: ``m``, size of each agent's ``y_i`` and ``u_i`` (1 for Kuramoto).
        epsilon: output strict passivity index ``epsilon > 0``; the L2 gain is ``<= 1/epsilon``
            plus the stored-energy term.
        hamiltonian: ``"logcosh"`` (paper eq. hamiltonian_example), ``"quadratic"`` or ``"mlp"``.
        hamiltonian_kwargs: forwarded to the Hamiltonian (e.g. ``bias=True``, ``hidden=16``).
        decentralised: use ``G = blkdiag(G_i)`` (no communication) instead of the graph's pattern.
        alpha_bound: how ``lambda_max(G G^T)`` is bounded (all certified upper bounds or exact):
            ``"collatz"`` (default, ``O(k |E_c|)``, the tightest certified one; see
            :meth:`lambda_max_bound`), ``"schur"`` (``O(|E_c|)``,
            ``lambda_max(G G^T) = |G|_2^2 <= max_i sum_j |G_ij|_F * max_j sum_i |G_ij|_F``, the
            Schur test applied to the matrix of block norms, which dominates ``|G|_2``) or
            ``"exact"`` (dense ``eigvalsh`` of ``G^T G``; small graphs only).
        collatz_iters: power iterations ``k`` of the ``"collatz"`` bound.
        certified_euler_dt: a sampling period ``dt``: keep the forward-Euler step certified at every
            period ``<= dt`` for any parameter value, by scaling each ``H_i`` by
            ``s_i = min(1, euler_theta lambda_min(R_i) / (dt L_i |J_i - R_i|_2^2))`` (``L_i`` the
            curvature bound of :func:`ph_policy.analysis.curvature_bounds`), so that
            :func:`ph_policy.euler_region`'s ``theta <= euler_theta < 1``. Needs
            ``step_method="euler"`` and the log-cosh or quadratic Hamiltonian; ``None`` (default):
            no scaling. See :meth:`hamiltonian_scale`.
        euler_theta: the region's margin ``theta`` in ``(0, 1)`` (with ``certified_euler_dt``).
        step_method: the controller's own sampled-data step (:meth:`step`), saved with the policy
            and used by every consumer that is not told otherwise: ``"discrete_gradient"`` (default,
            the step Theorem 2's inequality holds for at every ``dt``), ``"euler"`` (what the paper
            trained with; not covered for large ``dt``) or ``"rk4"``.
        init_scale: standard deviation of the initial entries of ``G`` and ``A``.
        seed: seed of the parameter initialisation (own generator; global RNG untouched).
        device, dtype: where the parameters live.

    Shapes: ``xi`` is ``(*B, N, n)``; ``y`` and ``u`` are ``(*B, N, m)``.
    """

    row: Tensor  # buffers (register_buffer): block (row, col) of G, one per communication edge
    col: Tensor

    def __init__(
        self,
        adjacency,
        state_dim: int = 2,
        input_dim: int = 1,
        epsilon: float = 0.85,
        hamiltonian: str = "logcosh",
        hamiltonian_kwargs: dict | None = None,
        decentralised: bool = False,
        alpha_bound: str = "collatz",
        init_scale: float = 0.5,
        seed: int = 0,
        device=None,
        dtype=torch.float32,
        collatz_iters: int = 8,
        step_method: StepMethod = "discrete_gradient",
        certified_euler_dt: float | None = None,
        euler_theta: float = 0.5,
    ):
        super().__init__()
        if not isinstance(epsilon, (int, float)) or not np.isfinite(epsilon) or epsilon <= 0:
            raise ValueError(f"epsilon must be a finite number > 0, got {epsilon!r}")
        for name, val in (("state_dim", state_dim), ("input_dim", input_dim)):
            if not isinstance(val, int) or isinstance(val, bool) or val < 1:
                raise ValueError(f"{name} must be a positive integer, got {val!r}")
        if hamiltonian not in HAMILTONIANS:
            raise ValueError(f"unknown hamiltonian {hamiltonian!r}; choose one of {HAMILTONIANS}")
        if alpha_bound not in ALPHA_BOUNDS:
            raise ValueError(f"unknown alpha_bound {alpha_bound!r}; choose one of {ALPHA_BOUNDS}")
        if not isinstance(collatz_iters, int) or collatz_iters < 0:
            raise ValueError(f"collatz_iters must be an integer >= 0, got {collatz_iters!r}")
        if step_method not in STEP_METHODS:
            raise ValueError(f"unknown step_method {step_method!r}; choose one of {STEP_METHODS}")
        if certified_euler_dt is not None:
            dt_ok = isinstance(certified_euler_dt, (int, float)) and not isinstance(
                certified_euler_dt, bool
            )
            if not dt_ok or not 0 < certified_euler_dt < float("inf"):
                raise ValueError(
                    f"certified_euler_dt must be a finite number > 0, got {certified_euler_dt!r}"
                )
            if not isinstance(euler_theta, (int, float)) or not 0 < euler_theta < 1:
                raise ValueError(f"euler_theta must be in (0, 1), got {euler_theta!r}")
            if step_method != "euler" or hamiltonian not in ("logcosh", "quadratic"):
                raise ValueError(
                    "certified_euler_dt needs step_method='euler' and the logcosh or quadratic "
                    f"Hamiltonian, got {step_method!r} and {hamiltonian!r}"
                )
        self.certified_euler_dt = None if certified_euler_dt is None else float(certified_euler_dt)
        self.euler_theta = float(euler_theta)
        self.collatz_iters = collatz_iters
        self.step_method: StepMethod = step_method
        n_agents, row, col = communication_edges(adjacency)
        self._graph_edges = (n_agents, row, col)  # the record is built on demand (O(|E|))
        self._init_kwargs: dict[str, Any] = {
            "state_dim": state_dim,
            "input_dim": input_dim,
            "epsilon": float(epsilon),
            "hamiltonian": hamiltonian,
            "hamiltonian_kwargs": dict(hamiltonian_kwargs or {}),
            "decentralised": bool(decentralised),
            "alpha_bound": alpha_bound,
            "init_scale": float(init_scale),
            "seed": int(seed),
            "dtype": dtype_name(dtype),
            "collatz_iters": collatz_iters,
            "step_method": step_method,
        }
        if certified_euler_dt is not None:
            self._init_kwargs["certified_euler_dt"] = self.certified_euler_dt
            self._init_kwargs["euler_theta"] = self.euler_theta
        if decentralised:
            row = col = np.arange(n_agents)
        self.n_agents = n_agents
        self.state_dim = state_dim
        self.input_dim = input_dim
        self.epsilon = float(epsilon)
        self.decentralised = decentralised
        self.alpha_bound = alpha_bound
        # block (row, col): xi_row <- y_col
        self.register_buffer("row", torch.as_tensor(row, dtype=torch.long, device=device))
        self.register_buffer("col", torch.as_tensor(col, dtype=torch.long, device=device))

        self.step_info: dict | None = None  # solver report of the last discrete-gradient step
        gen = torch.Generator().manual_seed(int(seed))
        self._init_parameters(gen, init_scale, hamiltonian, hamiltonian_kwargs or {}, device, dtype)

    def _init_parameters(self, gen, init_scale, hamiltonian, hamiltonian_kwargs, device, dtype):
        """Create the free parameters ``A``, ``d``, ``G`` and the Hamiltonian ``H`` from ``gen``.

        The one place that decides what the free parameters are; a subclass that parametrises them
        differently (:class:`ph_policy.shared.SharedPortHamiltonianController`) overrides it.
        """
        n_agents, n, m, e = self.n_agents, self.state_dim, self.input_dim, self.n_edges

        def randn(*shape):
            return (init_scale * torch.randn(*shape, generator=gen, dtype=dtype)).to(device)

        self.A = nn.Parameter(randn(n_agents, n, n))
        self.d = nn.Parameter(torch.full((n_agents, n), -2.0, dtype=dtype, device=device))
        self.G = nn.Parameter(randn(e, n, m))
        self.H = make_hamiltonian(
            hamiltonian,
            n_agents,
            n,
            generator=gen,
            device=device,
            dtype=dtype,
            **hamiltonian_kwargs,
        )

    def constructor_args(self) -> dict:
        """The constructor arguments as plain data (graph as ``n`` + edges, dtype as a name).

        ``PortHamiltonianController(**args)`` with ``args["adjacency"]`` turned back into a graph
        (:func:`graph_from_record`) and the dtype into a ``torch.dtype`` rebuilds the same
        architecture; :func:`ph_policy.save_policy` stores it with the ``state_dict``.
        """
        return {"adjacency": graph_record(*self._graph_edges), **self._init_kwargs}

    # ------------------------------------------------------------------ structure
    @property
    def l2_gain_bound(self) -> float:
        """``1 / epsilon``: Theorem 2's L2 gain bound from a start with no stored energy.

        That is a start at the Hamiltonian's minimum (e.g. ``xi(0) = 0`` without a bias). From
        any other start the bound holds with the stored-energy term ``H(xi(0)) - min H``
        (:func:`ph_policy.analysis.theorem2_bound`).
        """
        return 1.0 / self.epsilon

    @property
    def pattern(self) -> Tensor:
        """Dense boolean ``N x N`` communication pattern (self-loops included); small graphs only."""
        out = torch.zeros(self.n_agents, self.n_agents, dtype=torch.bool, device=self.row.device)
        out[self.row, self.col] = True
        return out

    @property
    def n_edges(self) -> int:
        """Number of blocks of ``G`` (communication edges, self-loops included)."""
        return int(self.row.numel())

    def skew(self) -> Tensor:
        """The blocks ``J_i = A_i - A_i^T``, shape ``(N, n, n)``."""
        return self.A - self.A.transpose(-1, -2)

    def lambda_max_bound(self, g: Tensor | None = None) -> Tensor:
        r"""An upper bound of ``lambda_max(G G^T)`` (exact with ``alpha_bound="exact"``).

        ``"collatz"`` (certified, ``O(k |E_c|)``). Let ``M`` be the ``N x N`` non-negative matrix of
        block norms ``M_ij = |G_ij|_F`` (zero off the pattern) and ``A = M^T M``.

        1. ``|G|_2 <= |M|_2``: for ``x = (x_j)``, ``|G x|^2 = sum_i |sum_j G_ij x_j|^2 <=
           sum_i (sum_j M_ij |x_j|)^2 = |M xhat|^2 <= |M|_2^2 |x|^2`` with ``xhat_j = |x_j|``
           (``|G_ij|_2 <= |G_ij|_F``), so ``lambda_max(G G^T) = |G|_2^2 <= |M|_2^2 = rho(A)``.
        2. Collatz-Wielandt: for ``A >= 0`` and *any* ``v > 0``, ``rho(A) <= c(v) = max_j (A v)_j /
           v_j``, because ``D^{-1} A D`` (``D = diag(v)``) is similar to ``A`` and its row sums are
           ``(A v)_j / v_j``, and the spectral radius is at most the max row sum (the
           infinity-norm).
        3. ``c(A v) <= c(v)``: ``A v <= c v`` entrywise and ``A >= 0`` give ``A (A v) <= c (A v)``.

        So ``v_0 = 1`` (for which ``c(1) <= max row sum * max column sum`` of ``M``, the ``"schur"``
        bound) followed by ``k`` power iterations ``v <- A v`` (two ``index_add`` over the edges
        each) yields a bound that is never above the Schur bound and tends to ``|M|_2^2`` as ``k``
        grows. The iterations are differentiated through, so ``alpha``'s gradient is that of the
        value actually used. ``v`` stays positive because ``A_jj >= M_jj^2`` and
        ``G_jj`` (the self-loop block) is free; a floor of ``1e-30 max v`` guards exact zeros.
        """
        g = self.G if g is None else g
        if self.alpha_bound == "exact":
            return torch.linalg.eigvalsh(self._dense_g(g).T @ self._dense_g(g))[-1]
        norms = torch.linalg.matrix_norm(g, ord="fro")  # (E_c,) >= spectral norm of each block
        zeros = norms.new_zeros(self.n_agents)
        if self.alpha_bound == "collatz":

            def apply_a(m: Tensor, v: Tensor) -> Tensor:  # A v = M^T (M v), O(|E_c|)
                w = zeros.index_add(0, self.row, m * v[self.col])
                return zeros.index_add(0, self.col, m * w[self.row])

            v = torch.ones_like(zeros)
            for _ in range(self.collatz_iters):  # differentiated through: alpha's exact gradient
                v = apply_a(norms, v)
                v = torch.clamp_min(v / v.max(), 1e-30)
            return (apply_a(norms, v) / v).max()
        row_sum = zeros.index_add(0, self.row, norms).max()
        col_sum = zeros.index_add(0, self.col, norms).max()
        return row_sum * col_sum

    def alpha(self) -> Tensor:
        """Damping ``alpha = epsilon * bound(lambda_max(G G^T))``, from the current parameters."""
        return self.epsilon * self.lambda_max_bound()

    def structure(self) -> PHStructure:
        """Materialise ``J - (alpha I + Lambda)``, the blocks of ``G`` and ``alpha`` once."""
        alpha = self.alpha()
        damping = torch.diag_embed(alpha + torch.exp(self.d))
        jr = self.skew() - damping
        return PHStructure(jr=jr, g=self.G, alpha=alpha, h_scale=self.hamiltonian_scale(jr))

    def hamiltonian_scale(self, jr: Tensor | None = None) -> Tensor | None:
        r"""The factors ``s_i`` on ``H_i`` that keep forward Euler in its certified region.

        ``None`` without ``certified_euler_dt``. With it, for ``dt`` that period,
        ``s_i = min(1, theta_0 lambda_min(R_i) / (dt L_i |J_i - R_i|_2^2))``: the scaled
        Hamiltonian ``s_i H_i`` has curvature bound ``s_i L_i``, so :func:`ph_policy.euler_region`'s
        ``theta = max_i dt s_i L_i |J_i - R_i|_2^2 / lambda_min(R_i) <= theta_0 < 1`` for every
        parameter value (``J_i - R_i`` does not depend on ``H``, and a positive factor keeps
        ``s_i H_i >= 0`` and radially unbounded, so Theorem 2 holds unchanged), and at every
        period ``<= dt`` (``theta`` grows with ``dt``). Differentiable (a ``min``).
        """
        if self.certified_euler_dt is None:
            return None
        from .analysis import curvature_bounds

        jr = self.structure().jr if jr is None else jr
        r_min = torch.linalg.eigvalsh(-(jr + jr.transpose(-1, -2)) / 2)[..., 0]
        spread = torch.linalg.matrix_norm(jr, ord=2) ** 2
        lip = curvature_bounds(self, scaled=False)
        cap = self.euler_theta * r_min / (self.certified_euler_dt * lip * spread)
        return torch.clamp(cap, max=1.0)

    def _dense_g(self, g: Tensor) -> Tensor:
        n, m, big_n = self.state_dim, self.input_dim, self.n_agents
        dense = g.new_zeros(big_n, n, big_n, m)
        dense[self.row, :, self.col, :] = g
        return dense.reshape(big_n * n, big_n * m)

    def matrices(self) -> dict[str, Tensor]:
        """Explicit dense ``J`` and ``R = alpha I + Lambda`` (``Nn x Nn``), ``G`` (``Nn x Nm``), alpha.

        For tests and inspection on small graphs; the forward pass never builds these.
        """
        s = self.structure()
        j = torch.block_diag(*self.skew())
        r = s.alpha * torch.eye(j.shape[0], dtype=j.dtype, device=j.device) + torch.diag(
            torch.exp(self.d).reshape(-1)
        )
        return {"J": j, "R": r, "G": self._dense_g(self.G), "alpha": s.alpha}

    # ------------------------------------------------------------------ dynamics
    def hamiltonian(self, xi: Tensor, structure: PHStructure | None = None) -> Tensor:
        """Storage function ``H(xi) = sum_i s_i H_i(xi_i) >= 0``, shape ``(*B,)``.

        ``s_i = 1`` unless the controller is kept in the Euler region (:meth:`hamiltonian_scale`).
        """
        self._check_xi(xi)
        h = self.H(xi)
        scale = self._scale(structure)
        return (h if scale is None else scale * h).sum(-1)

    def grad_hamiltonian(self, xi: Tensor, structure: PHStructure | None = None) -> Tensor:
        """``dH/dxi`` of shape ``(*B, N, n)`` (closed form for logcosh/quadratic)."""
        g = self.H.grad(xi)
        scale = self._scale(structure)
        return g if scale is None else scale[:, None] * g

    def _scale(self, structure: PHStructure | None) -> Tensor | None:
        if self.certified_euler_dt is None:
            return None
        return self.hamiltonian_scale() if structure is None else structure.h_scale

    def output(self, grad: Tensor, structure: PHStructure | None = None) -> Tensor:
        """``u = G^T dH/dxi``: ``u_j = sum_{i : j in N_c(i)} G_ij^T dH_i``, shape ``(*B, N, m)``."""
        g = self.G if structure is None else structure.g
        contrib = torch.einsum("enm,...en->...em", g, grad[..., self.row, :])
        out = grad.new_zeros(grad.shape[:-1] + (self.input_dim,))
        return out.index_add(-2, self.col, contrib)

    def input_injection(self, y: Tensor, structure: PHStructure | None = None) -> Tensor:
        """``G y``: ``(G y)_i = sum_{j in N_c(i)} G_ij y_j``, shape ``(*B, N, n)``."""
        g = self.G if structure is None else structure.g
        contrib = torch.einsum("enm,...em->...en", g, y[..., self.col, :])
        out = y.new_zeros(y.shape[:-1] + (self.state_dim,))
        return out.index_add(-2, self.row, contrib)

    def dynamics(
        self, xi: Tensor, y: Tensor, structure: PHStructure | None = None
    ) -> tuple[Tensor, Tensor]:
        """Continuous-time controller, eq. (Controller): returns ``(xi_dot, u)``.

        Args:
            xi: ``(*B, N, n)`` controller state.
            y: ``(*B, N, m)`` plant outputs seen by the controller.
            structure: the output of :meth:`structure` for the current parameters, to reuse across
                the steps of one rollout (computed here when omitted).
        """
        self._check_xi(xi)
        self._check_y(y, xi)
        s = self.structure() if structure is None else structure
        grad = self.grad_hamiltonian(xi, s)
        xi_dot = torch.einsum("nab,...nb->...na", s.jr, grad) + self.input_injection(y, s)
        return xi_dot, self.output(grad, s)

    def step(
        self,
        xi: Tensor,
        y: Tensor,
        dt: float,
        method: str | None = None,
        structure: PHStructure | None = None,
        tol: float | None = None,
        max_iter: int = 50,
        max_halvings: int = 8,
    ) -> tuple[Tensor, Tensor]:
        r"""Advance one sampling period ``dt`` with ``y`` held constant: returns ``(xi_next, u)``.

        Methods (see ``docs/ph_policy.md``); ``method=None`` runs the controller's own
        :attr:`step_method`:

        * ``"euler"`` (what the paper trained with): ``u_k = G^T dH(xi_k)``,
          ``xi_{k+1} = xi_k + dt * xi_dot(xi_k, y_k)``. Dissipativity is *not* preserved for large
          ``dt``. For the logcosh and quadratic Hamiltonians with ``m = 1`` this runs the fused step
          of :mod:`ph_policy.euler_step` (same numbers, one autograd node, not twice differentiable).
        * ``"discrete_gradient"``: the implicit structure-preserving step
          ``xi_{k+1} = xi_k + dt [(J - R) gbar + G y_k]``, ``u_k = G^T gbar`` with ``gbar`` a discrete
          gradient of ``H`` at ``(xi_k, xi_{k+1})``; it satisfies
          ``H(xi_{k+1}) - H(xi_k) <= dt (u_k^T y_k - epsilon |u_k|^2)`` for every ``dt > 0`` and every
          parameter value, up to the solver residual. See :func:`ph_policy.discrete.discrete_gradient_step`
          for the derivation, the solver and its gradient. The solver's report (residual, iterations,
          convergence) is stored in :attr:`step_info` after each call.
        * ``"rk4"``: classical Runge-Kutta on :meth:`dynamics` over the period with ``y`` held,
          ``u_k`` from ``xi_k`` (as ``"euler"``, not covered by the theorem for large ``dt``).

        Args:
            xi: ``(*B, N, n)`` controller state ``xi_k``.
            y: ``(*B, N, m)`` plant outputs ``y_k``, held over the step.
            dt: sampling period ``> 0``.
            method: ``"euler"``, ``"rk4"`` or ``"discrete_gradient"``; ``None`` (default): the
                controller's own :attr:`step_method`.
            structure: the output of :meth:`structure`, reused across the steps of one rollout.
            tol: residual tolerance of the implicit solve (default ``1e-10`` in float64, ``1e-5`` in
                float32); ignored by ``"euler"``.
            max_iter: Newton iterations at most (``"discrete_gradient"`` only).
            max_halvings: how often a period whose solve fails may be halved (non-convex ``H``
                only; ``"discrete_gradient"`` only).
        """
        if (
            not isinstance(dt, (int, float, Tensor))
            or not float(dt) > 0
            or not np.isfinite(float(dt))
        ):
            raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
        if method is None:
            method = self.step_method
        if method == "euler":
            kind = fused_kind(self)
            if kind is not None:
                # Same numbers as the generic path below, one autograd node (ph_policy.euler_step).
                self._check_xi(xi)
                self._check_y(y, xi)
                s = self.structure() if structure is None else structure
                h = self.H
                ops = structure_ops(s, self.row, self.col, self.n_agents)
                return AffineEulerStep.apply(
                    xi,
                    y,
                    s.jr,
                    s.g,
                    h.K,
                    h.b,
                    h.log_amplitude,
                    self.row,
                    self.col,
                    float(dt),
                    kind,
                    ops,
                )
            xi_dot, u = self.dynamics(xi, y, structure)
            return xi + dt * xi_dot, u
        if method == "rk4":
            s = self.structure() if structure is None else structure
            d1, u = self.dynamics(xi, y, s)
            d2, _ = self.dynamics(xi + (dt / 2) * d1, y, s)
            d3, _ = self.dynamics(xi + (dt / 2) * d2, y, s)
            d4, _ = self.dynamics(xi + dt * d3, y, s)
            return xi + (dt / 6) * (d1 + 2 * d2 + 2 * d3 + d4), u
        if method == "discrete_gradient":
            from .discrete import discrete_gradient_step

            if self.certified_euler_dt is not None:
                raise ValueError(
                    "this controller is kept in the Euler region (certified_euler_dt); it runs "
                    "the euler step, not the discrete-gradient one"
                )
            self._check_xi(xi)
            self._check_y(y, xi)
            s = self.structure() if structure is None else structure
            xi_next, u, info = discrete_gradient_step(
                self, xi, y, dt, s, tol=tol, max_iter=max_iter, max_halvings=max_halvings
            )
            self.step_info = info
            return xi_next, u
        raise ValueError(f"unknown step method {method!r}; choose one of {STEP_METHODS}")

    def initial_state(self, batch_shape=(), device=None, dtype=None) -> Tensor:
        """``xi(0) = 0`` of shape ``(*batch_shape, N, n)``."""
        p = self.G
        return torch.zeros(
            (*tuple(batch_shape), self.n_agents, self.state_dim),
            device=p.device if device is None else device,
            dtype=p.dtype if dtype is None else dtype,
        )

    def forward(self, xi: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        """Alias of :meth:`dynamics`."""
        return self.dynamics(xi, y)

    # ------------------------------------------------------------------ checks
    def _check_xi(self, xi: Tensor) -> None:
        if not isinstance(xi, Tensor):
            raise TypeError(f"xi must be a torch.Tensor, got {type(xi).__name__}")
        want = (self.n_agents, self.state_dim)
        if xi.dim() < 2 or tuple(xi.shape[-2:]) != want:
            raise ValueError(
                f"xi must have shape (*B, {want[0]}, {want[1]}), got {tuple(xi.shape)}"
            )

    def _check_y(self, y: Tensor, xi: Tensor) -> None:
        if not isinstance(y, Tensor):
            raise TypeError(f"y must be a torch.Tensor, got {type(y).__name__}")
        want = (*xi.shape[:-2], self.n_agents, self.input_dim)
        if tuple(y.shape) != want:
            raise ValueError(f"y must have shape {want} to match xi, got {tuple(y.shape)}")

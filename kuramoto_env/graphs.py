"""Coupling and communication graphs of a Kuramoto network.

Graphs are built with networkx and handed to the physics as an :class:`EdgeList`: every undirected
edge ``{i, j}`` of weight ``P_ij`` appears twice, as ``(j -> i)`` and ``(i -> j)``, so a neighbour sum
``sum_j P_ij f(z_j, z_i)`` is one gather over ``src`` and one ``index_add`` into ``dst``. Nothing in
the physics builds a dense ``N x N`` matrix; a step costs ``O(|E|)``.

Topologies follow the paper (Sec. "Synchronization in Kuramoto Oscillators") and the settings of the
authors' public code: complete, Erdos-Renyi ``G(N, 0.3)``, a ``side x side`` square lattice and
Watts-Strogatz ``(k = 5, p = 0.3)`` (networkx rounds an odd ``k`` down to the even ``k - 1``), all with
seed 1 in the paper preset (for ``N = 64``: 2016, 589, 112 and 128 edges, see ``docs/env.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import networkx as nx
import numpy as np
import torch

from .choices import TOPOLOGIES

__all__ = [
    "TOPOLOGIES",
    "EdgeList",
    "make_graph",
    "validate_graph",
    "edge_list",
    "neighbour_table",
    "laplacian",
    "LaplacianPinv",
    "DENSE_PINV_MAX_NODES",
]


def make_graph(topology: str | nx.Graph, n_agents: int, seed: int | None = 1, **params) -> nx.Graph:
    """Build (or validate) an undirected graph on nodes ``0 .. n_agents - 1``.

    Args:
        topology: one of :data:`TOPOLOGIES` or a ``networkx.Graph`` (validated, relabelled to
            ``0 .. N-1`` in sorted node order, and returned as a copy).
        n_agents: number of nodes ``N`` (>= 2). For ``"square_lattice"`` it must be a perfect square.
        seed: seed of the random topologies (``erdos_renyi``, ``watts_strogatz``).
        **params: ``p`` for ``erdos_renyi`` (default 0.3); ``k`` and ``p`` for ``watts_strogatz``
            (defaults 5 and 0.3). Unknown parameters raise ``TypeError``.

    Returns:
        An undirected ``networkx.Graph`` whose edges carry a ``"weight"`` (default 1.0).

    Raises:
        ValueError: unknown topology, ``n_agents`` < 2 or not a square for a lattice, or an invalid
            graph (see :func:`validate_graph`).
    """
    if isinstance(topology, nx.Graph):
        if params:
            raise TypeError(f"graph parameters {sorted(params)} make no sense with a given graph")
        if topology.number_of_nodes() != n_agents:
            raise ValueError(
                f"the given graph has {topology.number_of_nodes()} nodes but n_agents={n_agents}"
            )
        validate_graph(topology)
        mapping = {node: i for i, node in enumerate(sorted(topology.nodes))}
        return nx.relabel_nodes(topology, mapping, copy=True)
    if not isinstance(n_agents, int) or isinstance(n_agents, bool) or n_agents < 2:
        raise ValueError(f"n_agents must be an integer >= 2, got {n_agents!r}")
    allowed = {
        "complete": set(),
        "erdos_renyi": {"p"},
        "square_lattice": set(),
        "watts_strogatz": {"k", "p"},
    }
    if topology not in allowed:
        raise ValueError(
            f"unknown topology {topology!r}; choose one of {TOPOLOGIES} or pass a graph"
        )
    unknown = set(params) - allowed[topology]
    if unknown:
        raise TypeError(f"unknown parameters {sorted(unknown)} for topology {topology!r}")
    if topology == "complete":
        graph = nx.complete_graph(n_agents)
    elif topology == "erdos_renyi":
        p = float(params.get("p", 0.3))
        if not 0.0 < p <= 1.0:
            raise ValueError(f"erdos_renyi needs 0 < p <= 1, got {p}")
        graph = nx.erdos_renyi_graph(n_agents, p, seed=seed)
    elif topology == "square_lattice":
        side = math.isqrt(n_agents)
        if side * side != n_agents:
            raise ValueError(f"square_lattice needs a square n_agents, got {n_agents}")
        graph = nx.convert_node_labels_to_integers(nx.grid_2d_graph(side, side), ordering="sorted")
    else:
        k = int(params.get("k", 5))
        p = float(params.get("p", 0.3))
        if not 2 <= k < n_agents:
            raise ValueError(f"watts_strogatz needs 2 <= k < n_agents, got k={k}")
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"watts_strogatz needs 0 <= p <= 1, got {p}")
        graph = nx.watts_strogatz_graph(n_agents, k, p, seed=seed)
    nx.set_edge_attributes(graph, 1.0, "weight")
    validate_graph(graph, require_connected=False)
    return graph


def validate_graph(graph: nx.Graph, require_connected: bool = False) -> None:
    """Raise ``ValueError`` with the reason if ``graph`` cannot serve as a network graph.

    A valid graph is undirected, simple (no multi-edges), has at least two nodes, no self-loops and
    finite, positive edge weights. ``require_connected`` additionally demands a connected graph
    (synchronisation of the whole network needs it).
    """
    if not isinstance(graph, nx.Graph):
        raise ValueError(f"expected a networkx.Graph, got {type(graph).__name__}")
    if graph.is_directed():
        raise ValueError("the graph is directed; Kuramoto coupling needs an undirected graph")
    if graph.is_multigraph():
        raise ValueError("multigraphs are not supported; merge parallel edges into one weight")
    if graph.number_of_nodes() < 2:
        raise ValueError(f"the graph needs at least 2 nodes, got {graph.number_of_nodes()}")
    loops = list(nx.selfloop_edges(graph))
    if loops:
        raise ValueError(f"the graph has self-loops (self-weighted nodes), e.g. {loops[0]}")
    for i, j, w in graph.edges(data="weight", default=1.0):
        if not (
            isinstance(w, (int, float, np.floating, np.integer)) and math.isfinite(w) and w > 0
        ):
            raise ValueError(f"edge ({i}, {j}) has an invalid weight {w!r} (need finite and > 0)")
    if require_connected and not nx.is_connected(graph):
        n_comp = nx.number_connected_components(graph)
        raise ValueError(f"the graph is disconnected ({n_comp} components)")


@dataclass(frozen=True)
class EdgeList:
    """Directed edge list of an undirected weighted graph, both directions present.

    Attributes:
        src: ``(E,)`` int64, the neighbour ``j`` of each directed edge ``j -> i``.
        dst: ``(E,)`` int64, the node ``i`` that receives the term.
        weight: ``(E,)`` float, ``P_ij``.
        n_nodes: ``N``.
        unit_weights: ``True`` if every weight is exactly 1 (set by :func:`edge_list`); the physics
            then skips the multiplication by ``weight`` (bitwise the same result, one ``O(|E|)``
            operation less).
    """

    src: torch.Tensor
    dst: torch.Tensor
    weight: torch.Tensor
    n_nodes: int
    unit_weights: bool = False

    @property
    def n_edges(self) -> int:
        """Number of directed edges ``E`` (twice the undirected count)."""
        return int(self.src.numel())

    def to(self, device=None, dtype=None) -> EdgeList:
        """Return a copy on ``device`` with weights in ``dtype`` (indices stay int64)."""
        return EdgeList(
            self.src.to(device),
            self.dst.to(device),
            self.weight.to(device=device, dtype=dtype),
            self.n_nodes,
            self.unit_weights,
        )

    def degree(self) -> torch.Tensor:
        """Weighted degree ``sum_j P_ij`` of every node, shape ``(N,)``."""
        return torch.zeros(
            self.n_nodes, dtype=self.weight.dtype, device=self.weight.device
        ).index_add(0, self.dst, self.weight)


def edge_list(graph: nx.Graph, device=None, dtype=torch.float32) -> EdgeList:
    """Turn an undirected networkx graph on nodes ``0..N-1`` into an :class:`EdgeList`.

    ``O(N + |E| log |E|)``: the edges sorted by receiving node, then by neighbour.
    """
    validate_graph(graph)
    n = graph.number_of_nodes()
    if set(graph.nodes) != set(range(n)):
        raise ValueError("graph nodes must be 0..N-1; build it with make_graph()")
    i, j, w = _weighted_edges(graph)
    src = np.concatenate([j, i])
    dst = np.concatenate([i, j])
    order = np.lexsort((src, dst))
    weight = np.concatenate([w, w])[order]
    return EdgeList(
        torch.as_tensor(src[order], device=device),
        torch.as_tensor(dst[order], device=device),
        torch.as_tensor(weight, dtype=dtype, device=device),
        n,
        bool(np.all(weight == 1.0)),
    )


def neighbour_table(graph: nx.Graph) -> tuple[np.ndarray, np.ndarray]:
    """Padded neighbour table of a communication graph, self first.

    Returns:
        ``index`` of shape ``(N, 1 + max_degree)`` int64: row ``i`` holds ``i`` then its neighbours in
        ascending order, padded with ``i``; and ``mask`` of the same shape, ``True`` on real entries.
        Built in ``O(N W + |E| log |E|)`` (``W = 1 + max_degree``) from the edge arrays.
    """
    validate_graph(graph)
    n = graph.number_of_nodes()
    if set(graph.nodes) != set(range(n)):
        raise ValueError("graph nodes must be 0..N-1; build it with make_graph()")
    i, j, _ = _weighted_edges(graph)
    node = np.concatenate([i, j])
    nbr = np.concatenate([j, i])
    order = np.lexsort((nbr, node))
    node, nbr = node[order], nbr[order]
    count = np.bincount(node, minlength=n)
    width = 1 + int(count.max(initial=0))
    start = np.cumsum(count) - count  # first slot of each node's run in the sorted arrays
    slot = 1 + np.arange(node.size) - start[node]
    index = np.repeat(np.arange(n)[:, None], width, axis=1)
    mask = np.zeros((n, width), dtype=bool)
    mask[:, 0] = True
    index[node, slot] = nbr
    mask[node, slot] = True
    return index, mask


def _weighted_edges(graph: nx.Graph) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(i, j, w)`` arrays of the undirected edges of ``graph`` (each edge once, float64 weights)."""
    m = graph.number_of_edges()
    flat = np.fromiter(
        (v for i, j, w in graph.edges(data="weight", default=1.0) for v in (i, j, w)),
        dtype=np.float64,
        count=3 * m,
    ).reshape(m, 3)
    return flat[:, 0].astype(np.int64), flat[:, 1].astype(np.int64), flat[:, 2]


def laplacian(graph: nx.Graph):
    """The weighted Laplacian ``L = D - P`` of a graph on nodes ``0..N-1`` as a scipy CSR matrix.

    Built from the edge arrays in ``O(N + |E|)`` (``networkx.laplacian_matrix`` gives the same
    matrix, several times slower on large graphs).
    """
    import scipy.sparse as sp

    n = graph.number_of_nodes()
    i, j, w = _weighted_edges(graph)
    degree = np.bincount(i, w, minlength=n) + np.bincount(j, w, minlength=n)
    rows = np.concatenate([i, j, np.arange(n)])
    cols = np.concatenate([j, i, np.arange(n)])
    vals = np.concatenate([-w, -w, degree])
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))


DENSE_PINV_MAX_NODES = 1024
"""Up to this many nodes :class:`LaplacianPinv` uses the dense pseudo-inverse (``N x N``)."""


class LaplacianPinv:
    r"""``a = L^+ omega`` for the Laplacian ``L`` of a connected graph: what ``K_c`` needs.

    ``K_c = N max_ij |a_i - a_j|`` (:func:`kuramoto_env.critical_coupling`). Computed in float64 on
    the CPU, set-up and resets only, never in a step; nothing is computed before the first call.

    * ``N <= dense_max_nodes`` (default :data:`DENSE_PINV_MAX_NODES`): ``a = omega @ pinv(L)`` with
      the dense pseudo-inverse (``O(N^2)`` memory, ``O(N^3)`` once, ``O(N^2)`` per ``omega``).
    * Larger graphs never build an ``N x N`` array. ``L`` is singular with kernel ``1`` (connected
      graph), so ``L^+ omega`` is the solution of ``L a = omega - mean(omega)`` with ``mean(a) = 0``.
      It is solved by conjugate gradients with a Jacobi (degree) preconditioner, ``O(|E|)`` per
      iteration, to a relative residual of ``rtol``, on well-connected graphs (Erdos-Renyi,
      Watts-Strogatz, complete: a few dozen iterations); on graphs where a probe solve needs more
      than ``probe_iters`` iterations (lattices, paths: large diameter, small spectral gap) by a
      sparse LU factorisation of ``L`` with the last node grounded, computed once (little fill on
      such graphs). The relative difference to the dense pseudo-inverse is about ``1e-12``.

    Each row of a batch ``omega (*B, N)`` is solved on its own, so a network's ``a`` does not depend
    on the rest of its batch.

    Attributes:
        method: ``"dense"``, ``"cg"`` or ``"lu"`` (``None`` before the first call on a large graph).
    """

    def __init__(
        self,
        graph: nx.Graph,
        dense_max_nodes: int = DENSE_PINV_MAX_NODES,
        rtol: float = 1e-12,
        probe_iters: int = 300,
    ) -> None:
        self.graph = graph
        self.n_nodes = graph.number_of_nodes()
        self.rtol = float(rtol)
        self.probe_iters = int(probe_iters)
        self.method: str | None = "dense" if self.n_nodes <= dense_max_nodes else None
        self._pinv: torch.Tensor | None = None
        self._lap: Any = None  # scipy CSR matrix (scipy ships no types)
        self._inv_degree: np.ndarray | None = None
        self._lu: Any = None  # scipy SuperLU factorisation

    def __call__(self, omega: torch.Tensor) -> torch.Tensor:
        """``L^+ omega`` of ``omega (*B, N)`` (float64, CPU), shape ``(*B, N)``."""
        omega = omega.detach().cpu().to(torch.float64)
        if self.method == "dense":
            if self._pinv is None:
                n = self.n_nodes
                lap = nx.laplacian_matrix(self.graph, nodelist=range(n), weight="weight")
                lap = lap.toarray().astype(np.float64)
                self._pinv = torch.as_tensor(
                    np.linalg.pinv(lap, hermitian=True), dtype=torch.float64
                )
            return omega @ self._pinv
        self._prepare()
        rows = omega.reshape(-1, self.n_nodes).numpy()
        out = np.stack([self._solve(row) for row in rows]) if len(rows) else rows.copy()
        return torch.from_numpy(out).reshape(omega.shape)

    # ------------------------------------------------------------------ sparse path
    def _prepare(self) -> None:
        if self._lap is not None:
            return
        from scipy.sparse.csgraph import connected_components

        lap = laplacian(self.graph)
        if connected_components(lap, directed=False, return_labels=False) != 1:
            raise ValueError("L^+ omega by sparse solves needs a connected graph")
        self._lap = lap
        self._inv_degree = 1.0 / self._lap.diagonal()
        probe = np.random.default_rng(0).standard_normal(self.n_nodes)
        _, converged = self._cg(probe - probe.mean(), self.probe_iters)
        self.method = "cg" if converged else "lu"

    def _solve(self, omega: np.ndarray) -> np.ndarray:
        b = omega - omega.mean()
        a, converged = (None, False)
        if self.method == "cg":
            a, converged = self._cg(b, 20 * self.probe_iters)
        if not converged:
            a = self._lu_solve(b)
        assert a is not None  # from _cg when it converged, else from _lu_solve
        return a - a.mean()

    def _cg(self, b: np.ndarray, max_iter: int) -> tuple[np.ndarray, bool]:
        """Preconditioned conjugate gradients on ``L a = b`` (``b`` sums to zero)."""
        lap, dinv = self._lap, self._inv_degree
        x = np.zeros_like(b)
        r = b.copy()
        z = dinv * r
        p = z.copy()
        rz = r @ z
        tol = self.rtol * np.linalg.norm(b)
        for _ in range(max_iter):
            if np.linalg.norm(r) <= tol:
                return x, True
            ap = lap @ p
            alpha = rz / (p @ ap)
            x += alpha * p
            r -= alpha * ap
            z = dinv * r
            rz_next = r @ z
            p = z + (rz_next / rz) * p
            rz = rz_next
        return x, bool(np.linalg.norm(r) <= tol)

    def _lu_solve(self, b: np.ndarray) -> np.ndarray:
        if self._lu is None:
            from scipy.sparse.linalg import splu

            grounded = self._lap[:-1, :-1].tocsc()
            self._lu = splu(grounded, permc_spec="MMD_AT_PLUS_A")
        return np.append(self._lu.solve(b[:-1]), 0.0)

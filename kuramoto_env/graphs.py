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

import networkx as nx
import numpy as np
import torch

__all__ = ["TOPOLOGIES", "EdgeList", "make_graph", "validate_graph", "edge_list", "neighbour_table"]

TOPOLOGIES = ("complete", "erdos_renyi", "square_lattice", "watts_strogatz")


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
    """Turn an undirected networkx graph on nodes ``0..N-1`` into an :class:`EdgeList`."""
    validate_graph(graph)
    n = graph.number_of_nodes()
    if set(graph.nodes) != set(range(n)):
        raise ValueError("graph nodes must be 0..N-1; build it with make_graph()")
    rows = [(i, j, float(w)) for i, j, w in graph.edges(data="weight", default=1.0)]
    if rows:
        i, j, w = (np.asarray(c) for c in zip(*rows, strict=True))
    else:
        i = j = np.zeros(0, dtype=np.int64)
        w = np.zeros(0)
    src = np.concatenate([j, i]).astype(np.int64)
    dst = np.concatenate([i, j]).astype(np.int64)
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
    """
    validate_graph(graph)
    n = graph.number_of_nodes()
    neigh = [sorted(graph.neighbors(i)) for i in range(n)]
    width = 1 + max((len(v) for v in neigh), default=0)
    index = np.repeat(np.arange(n)[:, None], width, axis=1)
    mask = np.zeros((n, width), dtype=bool)
    for i, v in enumerate(neigh):
        index[i, 1 : 1 + len(v)] = v
        mask[i, : 1 + len(v)] = True
    return index, mask

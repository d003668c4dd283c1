import math

import networkx as nx
import numpy as np
import pytest
import torch

from kuramoto_env import edge_list, make_graph, neighbour_table, validate_graph
from kuramoto_env.graphs import LaplacianPinv, laplacian
from kuramoto_env.problem import KuramotoProblem


@pytest.mark.parametrize(
    "topology, edges",
    [("complete", 2016), ("erdos_renyi", 589), ("square_lattice", 112), ("watts_strogatz", 128)],
)
def test_paper_topologies_edge_counts(topology, edges):
    # the edge counts of the graphs of the authors' public code (seed 1), listed in docs/env.md
    g = make_graph(topology, 64, seed=1)
    assert g.number_of_nodes() == 64 and g.number_of_edges() == edges
    assert nx.is_connected(g)
    assert all(w == 1.0 for *_, w in g.edges(data="weight"))


def test_given_graph_is_relabelled_and_copied():
    g = nx.Graph()
    g.add_edge("b", "a", weight=2.0)
    g.add_edge("b", "c")
    h = make_graph(g, 3)
    assert sorted(h.nodes) == [0, 1, 2] and h[0][1]["weight"] == 2.0
    assert "a" in g  # the input is untouched


@pytest.mark.parametrize(
    "build, word",
    [
        (lambda: nx.DiGraph([(0, 1), (1, 0)]), "directed"),
        (lambda: nx.Graph([(0, 1), (1, 1)]), "self-loop"),
        (lambda: nx.empty_graph(1), "at least 2"),
        (lambda: nx.MultiGraph([(0, 1), (0, 1)]), "multigraph"),
    ],
)
def test_invalid_graphs_raise(build, word):
    with pytest.raises(ValueError, match=word):
        validate_graph(build())


def test_bad_weights_and_disconnected():
    g = nx.Graph()
    g.add_edge(0, 1, weight=float("nan"))
    with pytest.raises(ValueError, match="weight"):
        validate_graph(g)
    g[0][1]["weight"] = -1.0
    with pytest.raises(ValueError, match="weight"):
        validate_graph(g)
    two = nx.Graph([(0, 1), (2, 3)])
    validate_graph(two)  # fine unless connectivity is required
    with pytest.raises(ValueError, match="disconnected"):
        validate_graph(two, require_connected=True)
    with pytest.raises(ValueError, match="disconnected"):
        KuramotoProblem(n_agents=4, topology=two)


def test_make_graph_argument_errors():
    with pytest.raises(ValueError, match="unknown topology"):
        make_graph("ring", 8)
    with pytest.raises(ValueError, match="n_agents"):
        make_graph("complete", 1)
    with pytest.raises(ValueError, match="square"):
        make_graph("square_lattice", 10)
    with pytest.raises(TypeError, match="unknown parameters"):
        make_graph("complete", 4, p=0.5)
    with pytest.raises(ValueError, match="nodes"):
        make_graph(nx.complete_graph(3), 4)


def test_edge_list_both_directions_sorted_and_degree():
    g = nx.Graph()
    g.add_weighted_edges_from([(0, 1, 1.0), (1, 2, 2.0), (0, 3, 0.5)])
    e = edge_list(g, dtype=torch.float64)
    assert e.n_edges == 6 and e.n_nodes == 4
    pairs = {(int(s), int(d)): float(w) for s, d, w in zip(e.src, e.dst, e.weight, strict=True)}
    for i, j, w in g.edges(data="weight"):
        assert pairs[(i, j)] == w and pairs[(j, i)] == w
    assert torch.all(e.dst[1:] >= e.dst[:-1])
    torch.testing.assert_close(e.degree(), torch.tensor([1.5, 3.0, 2.0, 0.5], dtype=torch.float64))
    e32 = e.to(dtype=torch.float32)
    assert e32.weight.dtype == torch.float32 and e32.src.dtype == torch.int64


def test_neighbour_table_padding():
    g = nx.star_graph(3)
    index, mask = neighbour_table(g)
    assert index.shape == (4, 4)
    assert index[0].tolist() == [0, 1, 2, 3] and mask[0].all()
    assert index[2].tolist() == [2, 0, 2, 2] and mask[2].tolist() == [True, True, False, False]


def test_lattice_degrees():
    g = make_graph("square_lattice", 16)
    deg = sorted(d for _, d in g.degree())
    assert deg.count(2) == 4 and deg.count(3) == 8 and deg.count(4) == 4
    assert math.isclose(np.mean(deg), 2 * 24 / 16)


def test_unit_weight_flag():
    assert edge_list(make_graph("complete", 4)).unit_weights
    assert edge_list(make_graph("complete", 4)).to(dtype=torch.float64).unit_weights
    g = nx.path_graph(3)
    g[0][1]["weight"] = 2.0
    assert not edge_list(g).unit_weights


def _reference_tables(graph):
    # the loops edge_list / neighbour_table were written as before they were vectorised
    n = graph.number_of_nodes()
    rows = [(i, j, float(w)) for i, j, w in graph.edges(data="weight", default=1.0)]
    i, j, w = (np.asarray(c) for c in zip(*rows, strict=True))
    src, dst = np.concatenate([j, i]), np.concatenate([i, j])
    order = np.lexsort((src, dst))
    neigh = [sorted(graph.neighbors(k)) for k in range(n)]
    width = 1 + max(len(v) for v in neigh)
    index = np.repeat(np.arange(n)[:, None], width, axis=1)
    mask = np.zeros((n, width), dtype=bool)
    for k, v in enumerate(neigh):
        index[k, 1 : 1 + len(v)] = v
        mask[k, : 1 + len(v)] = True
    return src[order], dst[order], np.concatenate([w, w])[order], index, mask


@pytest.mark.parametrize("seed", [0, 1])
def test_edge_list_and_neighbour_table_match_the_loops(seed):
    rng = np.random.default_rng(seed)
    g = nx.gnm_random_graph(40, 90, seed=seed)
    g.add_edges_from([(0, k) for k in range(1, 40, 3)])  # one high-degree node
    for a, b in g.edges:
        g[a][b]["weight"] = float(rng.uniform(0.5, 2.0))
    src, dst, w, index, mask = _reference_tables(g)
    e = edge_list(g, dtype=torch.float64)
    assert torch.equal(e.src, torch.as_tensor(src)) and torch.equal(e.dst, torch.as_tensor(dst))
    assert torch.equal(e.weight, torch.as_tensor(w))
    got_index, got_mask = neighbour_table(g)
    assert np.array_equal(got_index, index) and np.array_equal(got_mask, mask)
    assert got_index.dtype == np.int64
    iso = nx.empty_graph(3)
    iso.add_edge(0, 1)  # node 2 isolated: a row of padding
    assert neighbour_table(iso)[0].tolist() == [[0, 1], [1, 0], [2, 2]]


def test_laplacian_matches_networkx():
    g = make_graph("watts_strogatz", 30, seed=3)
    a, b = next(iter(g.edges))
    g[a][b]["weight"] = 2.5
    lap = laplacian(g)
    want = nx.laplacian_matrix(g, nodelist=range(30), weight="weight").toarray()
    assert np.array_equal(lap.toarray(), want)


@pytest.mark.parametrize(
    "graph, method, probe_iters",
    [
        (lambda: nx.fast_gnp_random_graph(300, 0.05, seed=1), "cg", 300),
        (lambda: make_graph("square_lattice", 400), "lu", 10),
        (lambda: make_graph("watts_strogatz", 200, seed=2), "lu", 1),
        (lambda: make_graph("complete", 50), "cg", 300),
    ],
)
def test_sparse_pseudo_inverse_matches_dense(graph, method, probe_iters):
    g = graph()
    assert nx.is_connected(g)
    n = g.number_of_nodes()
    for a, b in list(g.edges)[::7]:
        g[a][b]["weight"] = 1.7
    omega = torch.as_tensor(np.random.default_rng(0).normal(0, 1, (3, n)))
    dense = LaplacianPinv(g)
    sparse = LaplacianPinv(g, dense_max_nodes=0, probe_iters=probe_iters)
    want, got = dense(omega), sparse(omega)
    assert dense.method == "dense" and sparse.method == method
    torch.testing.assert_close(got, want, rtol=0, atol=1e-10 * float(want.abs().max()))
    kc_dense = n * (want.amax(-1) - want.amin(-1))
    kc_sparse = n * (got.amax(-1) - got.amin(-1))
    torch.testing.assert_close(kc_sparse, kc_dense, rtol=1e-10, atol=0)
    # each network on its own: the rows of a batch are those of single solves, bitwise
    for k in range(3):
        assert torch.equal(sparse(omega[k]), got[k])
    assert torch.equal(sparse(torch.zeros(n)), torch.zeros(n))


@pytest.mark.slow
def test_network_beyond_the_dense_size_builds_no_dense_matrix():
    net = KuramotoProblem(n_agents=1600, topology="square_lattice")
    omega = net.sample_omega((2,), torch.Generator().manual_seed(0))
    kc = net.critical_coupling(omega)
    assert net._lap_pinv.method in ("cg", "lu") and net._lap_pinv._pinv is None
    ref = LaplacianPinv(net.graph, dense_max_nodes=2000)(omega)
    torch.testing.assert_close(kc, 1600 * (ref.amax(-1) - ref.amin(-1)), rtol=1e-10, atol=0)


def test_sparse_pseudo_inverse_needs_a_connected_graph():
    g = nx.disjoint_union(nx.path_graph(3), nx.path_graph(3))
    with pytest.raises(ValueError, match="connected"):
        LaplacianPinv(g, dense_max_nodes=0)(torch.zeros(6))

import math

import networkx as nx
import numpy as np
import pytest
import torch

from kuramoto_env import edge_list, make_graph, neighbour_table, validate_graph
from kuramoto_env.network import KuramotoNetwork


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
        KuramotoNetwork(n_agents=4, topology=two)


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

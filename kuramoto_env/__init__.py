"""Kuramoto oscillator networks: batched physics and PettingZoo / Gymnasium / TorchRL environments."""

from . import physics
from .graphs import TOPOLOGIES, EdgeList, edge_list, make_graph, neighbour_table, validate_graph
from .physics import critical_coupling, order_parameter, plant_step, stage_cost

__all__ = [
    "TOPOLOGIES",
    "EdgeList",
    "critical_coupling",
    "edge_list",
    "make_graph",
    "neighbour_table",
    "order_parameter",
    "physics",
    "plant_step",
    "stage_cost",
    "validate_graph",
]

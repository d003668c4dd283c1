"""Distributed port-Hamiltonian controllers with an L2-gain guarantee, and MLP baselines."""

from .baselines import CentralisedMLP, DistributedGRU, DistributedMLP
from .controller import (
    ALPHA_BOUNDS,
    STEP_METHODS,
    PHStructure,
    PortHamiltonianController,
    communication_edges,
    communication_pattern,
    plant_gain,
)
from .hamiltonians import HAMILTONIANS

__all__ = [
    "ALPHA_BOUNDS",
    "HAMILTONIANS",
    "STEP_METHODS",
    "CentralisedMLP",
    "DistributedGRU",
    "DistributedMLP",
    "PHStructure",
    "PortHamiltonianController",
    "communication_edges",
    "communication_pattern",
    "plant_gain",
]

"""Distributed port-Hamiltonian controllers with an L2-gain guarantee, and MLP baselines."""

from .controller import PHStructure, PortHamiltonianController, communication_pattern, plant_gain
from .hamiltonians import HAMILTONIANS

__all__ = [
    "HAMILTONIANS",
    "PHStructure",
    "PortHamiltonianController",
    "communication_pattern",
    "plant_gain",
]

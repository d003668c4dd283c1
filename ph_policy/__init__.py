"""Distributed port-Hamiltonian controllers with an L2-gain guarantee, baselines, and their files."""

from .analysis import (
    Certificate,
    EulerRegion,
    GainEstimate,
    certificate,
    euler_region,
    io_ratio,
    l2_gain,
    stiffness,
    stored_energy,
    theorem2_bound,
)
from .baselines import (
    CentralisedMLP,
    ConstantGain,
    DecayingGain,
    DistributedGRU,
    DistributedMLP,
    Droop,
    ZeroGain,
)
from .controller import (
    ALPHA_BOUNDS,
    STEP_METHODS,
    PHStructure,
    PortHamiltonianController,
    communication_edges,
    communication_pattern,
    plant_gain,
    resolve_step,
)
from .dg_kernel import compile_solver
from .hamiltonians import HAMILTONIANS
from .shared import SharedPortHamiltonianController
from .storage import PolicyFileError, load_policy, save_policy

__all__ = [
    "ALPHA_BOUNDS",
    "HAMILTONIANS",
    "STEP_METHODS",
    "Certificate",
    "CentralisedMLP",
    "ConstantGain",
    "DecayingGain",
    "DistributedGRU",
    "DistributedMLP",
    "EulerRegion",
    "Droop",
    "GainEstimate",
    "PHStructure",
    "PolicyFileError",
    "PortHamiltonianController",
    "SharedPortHamiltonianController",
    "ZeroGain",
    "certificate",
    "communication_edges",
    "compile_solver",
    "communication_pattern",
    "euler_region",
    "io_ratio",
    "l2_gain",
    "load_policy",
    "plant_gain",
    "resolve_step",
    "save_policy",
    "stiffness",
    "stored_energy",
    "theorem2_bound",
]

"""Shared helpers of the ph_policy tests: random controllers with arbitrary (scaled) parameters."""

import networkx as nx
import numpy as np
import torch

from ph_policy import PortHamiltonianController

GRAPHS = {
    "cycle6": nx.cycle_graph(6),
    "star5": nx.star_graph(4),
    "er8": nx.erdos_renyi_graph(8, 0.4, seed=3),
    "complete4": nx.complete_graph(4),
}
HAMS = ("logcosh", "quadratic", "mlp")


def random_controller(
    graph="er8", hamiltonian="logcosh", seed=0, scale=1.0, state_dim=2, input_dim=1, **kwargs
):
    """A float64 controller whose every parameter is redrawn ``scale * N(0, 1)`` from ``seed``.

    With ``scale=None`` the constructor's (seeded) initialisation is kept.
    """
    g = GRAPHS[graph] if isinstance(graph, str) else graph
    hk = {"bias": True} if hamiltonian != "mlp" else {"hidden": 8}
    ctrl = PortHamiltonianController(
        g,
        state_dim=state_dim,
        input_dim=input_dim,
        hamiltonian=hamiltonian,
        hamiltonian_kwargs=hk,
        seed=seed,
        dtype=torch.float64,
        **kwargs,
    )
    if scale is None:
        return ctrl
    gen = torch.Generator().manual_seed(1000 + seed)
    with torch.no_grad():
        for p in ctrl.parameters():
            p.copy_(scale * torch.randn(p.shape, generator=gen, dtype=p.dtype))
    return ctrl


def random_signals(ctrl, seed=0, batch=(3,), scale=1.0):
    gen = torch.Generator().manual_seed(2000 + seed)
    xi = scale * torch.randn(
        *batch, ctrl.n_agents, ctrl.state_dim, generator=gen, dtype=torch.float64
    )
    y = scale * torch.randn(
        *batch, ctrl.n_agents, ctrl.input_dim, generator=gen, dtype=torch.float64
    )
    return xi, y


def pattern_of(ctrl) -> np.ndarray:
    return ctrl.pattern.cpu().numpy()

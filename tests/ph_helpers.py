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
HAMS = ("logcosh", "logcosh_amplitude", "quadratic", "mlp")
"""Hamiltonian cases; ``logcosh_amplitude`` is logcosh with a learned amplitude ``exp(s_i)``."""


def hamiltonian_args(name: str) -> tuple[str, dict]:
    """``(hamiltonian, hamiltonian_kwargs)`` of the constructor for a case of :data:`HAMS`."""
    if name == "mlp":
        return "mlp", {"hidden": 8}
    if name == "logcosh_amplitude":
        return "logcosh", {"bias": True, "amplitude": 1.0}
    return name, {"bias": True}


def random_controller(
    graph="er8",
    hamiltonian="logcosh",
    seed=0,
    scale=1.0,
    state_dim=2,
    input_dim=1,
    cls=PortHamiltonianController,
    **kwargs,
):
    """A float64 controller whose every parameter is redrawn ``scale * N(0, 1)`` from ``seed``.

    With ``scale=None`` the constructor's (seeded) initialisation is kept. ``cls``: the controller
    class (:class:`PortHamiltonianController` or :class:`SharedPortHamiltonianController`).
    """
    g = GRAPHS[graph] if isinstance(graph, str) else graph
    hamiltonian, hk = hamiltonian_args(hamiltonian)
    ctrl = cls(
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
        for name, p in ctrl.named_parameters():
            # log-amplitudes N(0, 1) whatever the scale: amplitudes exp(+-2), not exp(+-20)
            k = 1.0 if name.endswith("log_amplitude") else scale
            p.copy_(k * torch.randn(p.shape, generator=gen, dtype=p.dtype))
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

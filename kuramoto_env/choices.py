"""The allowed values of every option of the envs, each defined once.

A ``Literal`` type annotates the configuration fields (:class:`kuramoto_env.KuramotoConfig`, the
trainers' configurations and command lines take them from here); the tuple beside it
(``typing.get_args`` of the type) is what validation and help texts list.
"""

from __future__ import annotations

from typing import Literal, get_args

__all__ = [
    "Topology",
    "TOPOLOGIES",
    "PlantKind",
    "PLANTS",
    "Integrator",
    "INTEGRATORS",
    "CostOn",
    "COST_SIGNALS",
    "GridCase",
    "GRID_CASE_NAMES",
    "GridEvent",
    "GRID_EVENTS",
    "MachineData",
    "MACHINE_DATA",
    "RewardMode",
    "REWARD_MODES",
    "ThetaDist",
    "THETA_DISTRIBUTIONS",
    "DType",
    "DTYPES",
]

Topology = Literal["complete", "erdos_renyi", "square_lattice", "watts_strogatz"]
"""Named coupling and communication graphs (``kuramoto_env.graphs.make_graph``)."""
TOPOLOGIES: tuple[str, ...] = get_args(Topology)

PlantKind = Literal["first_order", "second_order", "swing"]
"""The plants of ``kuramoto_env.physics``: eq. (kuramoto), eq. (passive_kuramoto), the swing
equation of a power grid."""
PLANTS: tuple[str, ...] = get_args(PlantKind)

Integrator = Literal["euler", "rk4"]
"""The plant's integrator over one sampling period (the input held)."""
INTEGRATORS: tuple[str, ...] = get_args(Integrator)

CostOn = Literal["phase", "frequency", "deviation"]
"""The signal of the stage cost: ``sum_j P_ij sin^2(z_j - z_i)`` on the phases or on the
frequencies, or the squared frequency deviation ``x_i^2`` (the swing plant's)."""
COST_SIGNALS: tuple[str, ...] = get_args(CostOn)

GridCase = Literal["case9", "case39", "case118"]
"""The bundled IEEE test cases of the swing plant (``kuramoto_env.power_grid``)."""
GRID_CASE_NAMES: tuple[str, ...] = get_args(GridCase)

GridEvent = Literal["none", "trip", "load", "fluctuation"]
"""The disturbance a grid env draws at every reset (``KuramotoConfig.grid_event``,
:mod:`kuramoto_env.events`)."""
GRID_EVENTS: tuple[str, ...] = get_args(GridEvent)

MachineData = Literal["uniform", "published"]
"""The machines' inertia and reactance: the documented defaults, or a case's published data."""
MACHINE_DATA: tuple[str, ...] = get_args(MachineData)

RewardMode = Literal["local", "global"]
"""Per-agent rewards: each agent's own cost, or the network's mean shared by every agent."""
REWARD_MODES: tuple[str, ...] = get_args(RewardMode)

ThetaDist = Literal["normal", "uniform"]
"""The law of the initial phases."""
THETA_DISTRIBUTIONS: tuple[str, ...] = get_args(ThetaDist)

DType = Literal["float32", "float64"]
"""Floating-point type of the physics."""
DTYPES: tuple[str, ...] = get_args(DType)

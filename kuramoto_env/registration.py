"""Registration of the environments with PettingZoo's and Gymnasium's registries."""

from __future__ import annotations

__all__ = [
    "register_envs",
    "GYM_ID",
    "PETTINGZOO_ID",
    "DEFAULT_MAX_STEPS",
    "GRID_TASK",
    "GRID_GYM_IDS",
    "GRID_PETTINGZOO_IDS",
    "GRID_TRIP_TASK",
    "GRID_TRIP_GYM_IDS",
    "GRID_TRIP_PETTINGZOO_IDS",
]

GYM_ID = "KuramotoSync-v0"
PETTINGZOO_ID = "kuramoto_sync_v0"
DEFAULT_MAX_STEPS = 29
"""Episode limit: ``29 * dt = 3`` time units at ``dt = 3/29`` (the paper's ``T``); the default of
``KuramotoConfig.max_steps``."""

GRID_TASK = {
    "plant": "swing",
    "cost_on": "deviation",
    "integrator": "rk4",
    "dt": 0.05,
    "max_steps": 200,
    "theta_scale": 0.05,
    "x_std": 0.1,
    "action_low": -10.0,
    "action_high": 10.0,
    "divergence_threshold": 100.0,
}
"""The configuration of the grid ids besides ``grid`` (``docs/grids.md``): the swing plant, cost
``|theta'|^2``, RK4 at ``dt = 0.05`` s for 10 s, initial conditions ``theta* + N(0, 0.05^2)`` rad and
``N(0, 0.1^2)`` rad/s, injections within +-10 p.u. (1 GW on the 100 MVA base), divergence at
100 rad/s."""

GRID_GYM_IDS = {
    "case9": "GridFrequency9-v0",
    "case39": "GridFrequency39-v0",
    "case118": "GridFrequency118-v0",
}
"""Gymnasium ids of the grid tasks, one per grid case."""

GRID_PETTINGZOO_IDS = {
    "case9": "grid_frequency9_v0",
    "case39": "grid_frequency39_v0",
    "case118": "grid_frequency118_v0",
}
"""PettingZoo ids (parallel and AEC) of the grid tasks."""

GRID_TRIP_TASK = {
    **GRID_TASK,
    "grid_event": "trip",
    "max_steps": 100,
    "theta_scale": 0.02,
    "x_std": 0.05,
    "beta": 10.0,
    "grid_params": {"comm_threshold": 0.2},
    "dtype": "float64",
}
"""The generator-trip ids besides ``grid``: at every reset one machine with ``P_g > 0`` loses its
mechanical power for the episode (``grid_event="trip"``); 5 s, ``theta* + N(0, 0.02^2)`` rad,
``N(0, 0.05^2)`` rad/s, cost ``|theta'|^2 + 10 |u|^2``, communication over the couplings
``>= 0.2 max K`` and a spanning tree, float64: the plant and law of ``train.grid``'s
``grid39-trip-v1`` and ``grid118-trip-v1``."""

GRID_TRIP_GYM_IDS = {"case39": "GridTrip39-v0", "case118": "GridTrip118-v0"}
"""Gymnasium ids of the generator-trip tasks."""

GRID_TRIP_PETTINGZOO_IDS = {"case39": "grid_trip39_v0", "case118": "grid_trip118_v0"}
"""PettingZoo ids (parallel and AEC) of the generator-trip tasks."""


def _grid_ids(ids: dict[str, str]) -> dict[str, dict]:
    """Every grid id with its default keyword arguments."""
    out = {v: {**GRID_TASK, "grid": case} for case, v in ids["plain"].items()}
    out.update({v: {**GRID_TRIP_TASK, "grid": case} for case, v in ids["trip"].items()})
    return out


def register_envs() -> None:
    """Register ``kuramoto_sync_v0`` (PettingZoo, parallel and AEC) and ``KuramotoSync-v0`` (Gymnasium).

    Also the grid tasks: :data:`GRID_PETTINGZOO_IDS` and :data:`GRID_GYM_IDS`, each with
    :data:`GRID_TASK` and its ``grid`` as default keyword arguments, and the generator trips
    :data:`GRID_TRIP_PETTINGZOO_IDS` and :data:`GRID_TRIP_GYM_IDS` with :data:`GRID_TRIP_TASK` (a
    keyword argument of ``make`` overrides them).

    The envs truncate their episodes themselves after ``max_steps`` (default
    :data:`DEFAULT_MAX_STEPS`), so the registries add no limit of their own: ``max_steps`` (or
    PettingZoo's ``max_cycles``) passed to ``make`` sets the episode length. Idempotent: an id
    already present is left alone.
    """
    import pettingzoo
    from pettingzoo.env_registry.exceptions import PettingZooRegistryError

    entry_points = {
        "parallel": "kuramoto_env.pettingzoo_env:parallel_env",
        "aec": "kuramoto_env.pettingzoo_env:env",
    }
    pz_ids = {PETTINGZOO_ID: {}}
    pz_ids.update(_grid_ids({"plain": GRID_PETTINGZOO_IDS, "trip": GRID_TRIP_PETTINGZOO_IDS}))
    for env_id, kwargs in pz_ids.items():
        for kind, entry_point in entry_points.items():
            try:  # the registry stores the id normalised ("kuramoto_sync-v0")
                pettingzoo.spec(kind, env_id)
            except PettingZooRegistryError:
                pettingzoo.register(kind, env_id, entry_point=entry_point, kwargs=dict(kwargs))
    import gymnasium

    gym_ids = {GYM_ID: {}}
    gym_ids.update(_grid_ids({"plain": GRID_GYM_IDS, "trip": GRID_TRIP_GYM_IDS}))
    for env_id, kwargs in gym_ids.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="kuramoto_env.gym_env:KuramotoGymEnv",
                vector_entry_point="kuramoto_env.gym_env:make_vector_env",
                kwargs=dict(kwargs),
            )

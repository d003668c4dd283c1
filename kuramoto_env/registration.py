"""Registration of the environments with PettingZoo's and Gymnasium's registries."""

from __future__ import annotations

__all__ = ["register_envs", "GYM_ID", "PETTINGZOO_ID", "DEFAULT_MAX_STEPS"]

GYM_ID = "KuramotoSync-v0"
PETTINGZOO_ID = "kuramoto_sync_v0"
DEFAULT_MAX_STEPS = 29
"""Episode limit: ``29 * dt = 3`` time units at ``dt = 3/29`` (the paper's ``T``); the default of
``KuramotoConfig.max_steps``."""


def register_envs() -> None:
    """Register ``kuramoto_sync_v0`` (PettingZoo, parallel and AEC) and ``KuramotoSync-v0`` (Gymnasium).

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
    for kind, entry_point in entry_points.items():
        try:  # the registry stores the id normalised ("kuramoto_sync-v0")
            pettingzoo.spec(kind, PETTINGZOO_ID)
        except PettingZooRegistryError:
            pettingzoo.register(kind, PETTINGZOO_ID, entry_point=entry_point)
    import gymnasium

    if GYM_ID not in gymnasium.registry:
        gymnasium.register(
            id=GYM_ID,
            entry_point="kuramoto_env.gym_env:KuramotoGymEnv",
            vector_entry_point="kuramoto_env.gym_env:make_vector_env",
        )

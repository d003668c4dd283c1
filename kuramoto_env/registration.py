"""Registration of the environments with PettingZoo's and Gymnasium's registries."""

from __future__ import annotations

__all__ = ["register_envs", "GYM_ID", "PETTINGZOO_ID", "DEFAULT_MAX_STEPS"]

GYM_ID = "KuramotoSync-v0"
PETTINGZOO_ID = "kuramoto_sync_v0"
DEFAULT_MAX_STEPS = 29
"""Episode limit in the registries: ``29 * dt = 3`` time units at ``dt = 3/29`` (paper's ``T``)."""


def register_envs() -> None:
    """Register ``kuramoto_sync_v0`` (PettingZoo, parallel) and ``KuramotoSync-v0`` (Gymnasium).

    Idempotent: an id already present is left alone.
    """
    import pettingzoo

    if PETTINGZOO_ID not in pettingzoo.parallel_registry:
        pettingzoo.register(
            "parallel",
            PETTINGZOO_ID,
            entry_point="kuramoto_env.pettingzoo_env:parallel_env",
            max_cycles=DEFAULT_MAX_STEPS,
        )
    import gymnasium

    if GYM_ID not in gymnasium.registry:
        gymnasium.register(
            id=GYM_ID,
            entry_point="kuramoto_env.gym_env:KuramotoGymEnv",
            vector_entry_point="kuramoto_env.gym_env:make_vector_env",
            max_episode_steps=DEFAULT_MAX_STEPS,
            kwargs={"max_steps": None},
        )

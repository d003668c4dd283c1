"""Registration of every task of :mod:`kuramoto_env.tasks` with Gymnasium's and PettingZoo's registries."""

from __future__ import annotations

from .tasks import TASKS

__all__ = ["register_envs"]


def register_envs() -> None:
    """Register every task under ``kuramoto/<name>`` (Gymnasium, and PettingZoo parallel and AEC).

    The id's default keyword argument is ``task=<name>``, so ``make`` builds the task's env and
    its other keyword arguments override fields of the task's configuration. The envs truncate
    their episodes themselves after ``max_steps`` (the task's horizon), so the registries add no
    limit of their own: ``max_steps`` (or PettingZoo's ``max_cycles``) passed to ``make`` sets the
    episode length. Idempotent: an id already present is left alone.
    """
    import gymnasium
    import pettingzoo
    from pettingzoo.env_registry.exceptions import PettingZooRegistryError

    entry_points = {
        "parallel": "kuramoto_env.pettingzoo_env:parallel_env",
        "aec": "kuramoto_env.pettingzoo_env:env",
    }
    for task in TASKS.values():
        kwargs = {"task": task.name}
        for kind, entry_point in entry_points.items():
            try:
                pettingzoo.spec(kind, task.env_id)
            except PettingZooRegistryError:
                pettingzoo.register(kind, task.env_id, entry_point=entry_point, kwargs=dict(kwargs))
        if task.env_id not in gymnasium.registry:
            gymnasium.register(
                id=task.env_id,
                entry_point="kuramoto_env.gym_env:KuramotoGymEnv",
                vector_entry_point="kuramoto_env.gym_env:make_vector_env",
                kwargs=dict(kwargs),
            )

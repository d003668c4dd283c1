"""Fixtures shared by the test modules."""

import pytest
import torch

# The suite runs in two worker processes on small tensors: one intra-op thread each (more only
# oversubscribes the cores and makes every small operation wait on the others).
torch.set_num_threads(1)


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "slow: a test of several seconds (`pytest -m 'not slow'` runs the others; `make test` all)",
    )


@pytest.fixture
def one_thread():
    """Run the test on one torch thread (the suite runs in parallel processes)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def tiny_study_task(monkeypatch, base="effort-v1", name="tiny-v1", n_val=6, n_test=5, env=None,
                    train=None, **study):  # fmt: skip
    """A small registered task and the benchmark's plan on it (both registries patched)."""
    from experiments.study import tasks as study_tasks
    from kuramoto_env import tasks as registry
    from train.config import from_task

    source = study_tasks.get_task(base)
    env = {"n_agents": 8, "max_steps": 6, "dtype": "float64", **(env or {})}
    reg = registry.get_task(base).replace(name=name, summary="a tiny task", n_val=n_val, **env)
    reg = reg.replace(n_test=n_test)
    monkeypatch.setitem(registry.TASKS, name, reg)
    cfg = from_task(name, base=source.config, **(train or {}))
    kw = dict(
        config=cfg,
        topologies=("watts_strogatz",),
        policies=("ph", "distributed_mlp"),
        seeds=(0, 1),
        gains=(0.0, 2.0, 20.0),
    )
    kw.update(study)
    task = study_tasks.StudyTask(**kw)
    monkeypatch.setitem(study_tasks.TASKS, name, task)
    return task


def with_tasks(study: dict, registered: dict, job, item):
    """``job(item)`` with the study tasks ``study`` and the registered tasks ``registered`` (both
    ``{name: task}``) in their registries: the patch of :func:`tiny_study_task`, in a worker."""
    from experiments.study import tasks as study_tasks
    from kuramoto_env import tasks as registry

    study_tasks.TASKS.update(study)
    registry.TASKS.update(registered)
    return job(item)


def tiny_grid_task(monkeypatch, name: str) -> str:
    """``grid9-trip-v1`` made small (4 / 6 / 5 conditions, 12 steps), registered as ``name``."""
    from kuramoto_env import tasks as registry

    task = registry.get_task("grid9-trip-v1").replace(
        name=name, n_train=4, n_val=6, n_test=5, max_steps=12
    )
    monkeypatch.setitem(registry.TASKS, name, task)
    return name

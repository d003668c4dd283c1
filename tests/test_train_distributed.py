"""Data-parallel training (train.distributed): two gloo processes make one process's updates."""

import socket
import time

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from train import distributed
from train.config import TrainConfig
from train.direct import build_problem, make_policy, rollout, train

CFG = TrainConfig().replace(
    n_agents=6,
    topology="watts_strogatz",
    n_train=7,
    batch_size=5,  # mini-batches of 5 and 2: shards of 2 + 3 (unequal) and 1 + 1
    epochs=3,
    lr=2e-2,
    max_steps=8,
    dtype="float64",
    n_test=4,
    hold_factor=1,
    fine_check=False,
    checkpoint_every=2,
)
WORLD = 2
WORKER_TIMEOUT_S = 300


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _grads(policy):
    return torch.cat([p.grad.flatten() for p in policy.parameters()])


def _worker(rank: int, port: int, folder: str) -> None:
    import os

    torch.set_num_threads(1)  # before any parallel region of the forked child
    os.environ.update(
        WORLD_SIZE=str(WORLD),
        RANK=str(rank),
        LOCAL_RANK=str(rank),
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )
    # 1) one step's gradient: DDP over the shards == the mean cost's gradient on the union
    ctx = distributed.setup("cpu")
    assert ctx is not None and ctx.owns_group and (ctx.rank, ctx.world_size) == (rank, WORLD)
    problem = build_problem(CFG)
    policy = make_policy(CFG, problem.comm_graph)
    ro = rollout(CFG, problem, policy, problem.train.head(5))
    ro.cost.backward()
    want = _grads(policy)
    policy.zero_grad(set_to_none=True)
    objective = distributed.wrap(
        policy, lambda pol, index: rollout(CFG, problem, pol, problem.train[index]), ctx
    )
    part = distributed.shard(5, ctx)
    loss, cost_sum, _ = objective(torch.arange(5)[part], 5, WORLD)
    loss.backward()
    torch.testing.assert_close(_grads(policy), want, rtol=1e-12, atol=1e-16)
    torch.testing.assert_close(cost_sum, ro.cost_per_ic[part].sum(), rtol=1e-12, atol=0)
    # 2) training (the group is the caller's now: train() must leave it alone)
    trained, metrics = train(CFG, out=f"{folder}/dp", progress=False)
    assert dist.is_initialized()
    result = {
        "params": [p.detach().clone() for p in trained.parameters()],
        "losses": metrics["losses"],
        "evaluated": "final_loss" in metrics,
    }
    torch.save(result, f"{folder}/rank{rank}.pt")
    distributed.teardown(ctx)


@pytest.mark.slow
def test_two_processes_make_the_single_process_updates(tmp_path):
    single, metrics = train(CFG, out=tmp_path / "single", progress=False)
    # spawned, not forked: a child forked from a parent whose OpenMP pool has run can hang
    workers = mp.start_processes(
        _worker,
        args=(_free_port(), str(tmp_path)),
        nprocs=WORLD,
        start_method="spawn",
        join=False,
    )
    deadline = time.monotonic() + WORKER_TIMEOUT_S
    while not workers.join(timeout=1.0):
        if time.monotonic() > deadline:
            for process in workers.processes:
                process.kill()
            pytest.fail(f"the {WORLD} workers did not finish within {WORKER_TIMEOUT_S} s")
    out = tmp_path / "dp"
    results = [torch.load(tmp_path / f"rank{r}.pt") for r in range(WORLD)]
    for rank in range(WORLD):
        for p, q in zip(results[rank]["params"], single.parameters(), strict=True):
            torch.testing.assert_close(p, q.detach(), rtol=1e-10, atol=1e-12)
        assert results[rank]["losses"] == pytest.approx(metrics["losses"], rel=1e-12)
    assert results[0]["evaluated"] and not results[1]["evaluated"]  # rank 0 evaluates
    # rank 0 wrote the run folder, as one process does
    names = {p.name for p in out.iterdir()}
    assert names == {p.name for p in (tmp_path / "single").iterdir()}
    assert "metrics.json" in names


def test_shards_and_batch_checks():
    ctxs = [distributed.Context(r, 3, r, "gloo", False) for r in range(3)]
    parts = [distributed.shard(8, c) for c in ctxs]
    assert [(p.start, p.stop) for p in parts] == [(0, 2), (2, 5), (5, 8)]
    distributed.check_batches(9, 3, ctxs[0])
    distributed.check_batches(7, 4, ctxs[0])  # mini-batches of 4 and 3
    distributed.check_batches(7, 3, None)  # one process: any batch
    with pytest.raises(ValueError, match="at least 3 initial conditions in every mini-batch"):
        distributed.check_batches(7, 3, ctxs[0])  # 3, 3 and 1


def test_single_process_without_launch_variables(monkeypatch):
    for name in distributed.ENV_VARS:
        monkeypatch.delenv(name, raising=False)
    assert distributed.setup("cpu") is None
    monkeypatch.setenv("WORLD_SIZE", "1")
    assert distributed.setup("cpu") is None
    monkeypatch.setenv("WORLD_SIZE", "2")
    with pytest.raises(ValueError, match="RANK is not"):
        distributed.setup("cpu")

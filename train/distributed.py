r"""Data-parallel direct training over the initial conditions (``torch.distributed``, DDP).

Launch one process per core group or GPU with ``torchrun``; :func:`train.direct.train` reads the
variables it sets (``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``, ``MASTER_ADDR``, ``MASTER_PORT``) and
initialises the process group unless the caller already did (backend ``gloo`` on CPU, ``nccl`` on
CUDA, where process ``LOCAL_RANK`` uses GPU ``LOCAL_RANK``)::

    torchrun --nproc-per-node 2 -m train direct --preset paper_multi --out runs/dp

Every process builds the same problem (the seeds fix the network and the initial conditions) and
the same policy, and draws the same mini-batch order (the shuffling generator is seeded alike on
every rank). Process ``r`` of ``W`` simulates the contiguous shard ``I_r`` of each mini-batch ``I``
(:func:`shard`; sizes differ by at most one) and back-propagates

    L_r = (W / |I|) sum_{s in I_r} J_s,

where ``J_s`` is the cost of eq. (opt_prob) of initial condition ``s``. DistributedDataParallel
averages the gradients over the processes, ``(1/W) sum_r grad L_r = (1/|I|) sum_{s in I} grad J_s``:
the gradient of the mini-batch's mean cost, the one a single process computes on the union of the
shards (up to the order of the sums), for shards of any sizes. Every Adam step is therefore the
single process's step, and the parameters stay identical on every rank. Every mini-batch needs at
least ``W`` initial conditions (:func:`check_batches`).

The epoch's loss, ``r_min`` and the Ctrl-C flag are reduced over the processes once per epoch, so
every rank takes the same decisions (``keep_best``, divergence, interruption). Only rank 0 writes
the run folder (``config.json``, checkpoints, ``policy.pt``, ``metrics.json``), shows the progress
bar and evaluates the trained policy; the other ranks return the training fields only.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from torch import Tensor, nn

__all__ = [
    "Context",
    "ENV_VARS",
    "env_rank",
    "setup",
    "teardown",
    "check_batches",
    "shard",
    "ShardObjective",
    "wrap",
    "start_run",
    "epoch_stats",
]

ENV_VARS = ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")
"""The variables ``torchrun`` sets for every process (``LOCAL_RANK`` defaults to ``RANK``)."""


@dataclass(frozen=True)
class Context:
    """This process's place in a data-parallel run.

    Attributes:
        rank: global rank ``r`` in ``0 .. world_size - 1``; rank 0 writes the run folder.
        world_size: number of processes ``W > 1``.
        local_rank: rank on this machine (the GPU a CUDA process uses).
        backend: ``"gloo"`` or ``"nccl"``.
        owns_group: whether :func:`setup` initialised the process group (and :func:`teardown`
            destroys it).
    """

    rank: int
    world_size: int
    local_rank: int
    backend: str
    owns_group: bool

    @property
    def is_main(self) -> bool:
        """Whether this is rank 0."""
        return self.rank == 0


def env_rank() -> int:
    """This process's ``RANK`` as set by ``torchrun`` (0 outside a launch)."""
    return int(os.environ.get("RANK", "0") or 0)


def _env_int(name: str, default: int | None = None) -> int:
    value = os.environ.get(name)
    if value is None:
        if default is None:
            raise ValueError(
                f"WORLD_SIZE is set but {name} is not: launch the processes with torchrun "
                f"(it sets {', '.join(ENV_VARS)})"
            )
        return default
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"the environment variable {name}={value!r} is not an integer") from None


def setup(device: str) -> Context | None:
    """The data-parallel context of this process, or ``None`` for a single-process run.

    Distributed when the process group is already initialised with more than one process, or when
    ``WORLD_SIZE > 1`` is set: then the group is initialised from the environment (``env://``),
    with ``gloo`` for a CPU ``device`` and ``nccl`` for CUDA (after
    ``torch.cuda.set_device(LOCAL_RANK)``, so that ``device="cuda"`` is this process's GPU).

    Raises:
        ValueError: a launch variable is missing or not an integer, the device is neither CPU nor
            CUDA, or a CUDA device with an explicit index is shared by several processes.
    """
    if not dist.is_available():
        if _env_int("WORLD_SIZE", 1) > 1:
            raise ValueError("WORLD_SIZE > 1 but this torch build has no torch.distributed")
        return None
    dev = torch.device(device)
    if dist.is_initialized():
        world, rank, owns = dist.get_world_size(), dist.get_rank(), False
        if world == 1:
            return None
        local = _env_int("LOCAL_RANK", rank)
        backend = str(dist.get_backend())
    else:
        world = _env_int("WORLD_SIZE", 1)
        if world <= 1:
            return None
        rank = _env_int("RANK")
        local = _env_int("LOCAL_RANK", rank)
        for name in ("MASTER_ADDR", "MASTER_PORT"):
            if not os.environ.get(name):
                _env_int(name)  # the one-line error naming the variable
        backend, owns = ("nccl" if dev.type == "cuda" else "gloo"), True
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"data-parallel training runs on cpu or cuda devices, got {device!r}")
    if dev.type == "cuda":
        if dev.index is not None and _env_int("LOCAL_WORLD_SIZE", 1) > 1:
            raise ValueError(
                f"--device {device}: with several processes per machine give --device cuda "
                "(process LOCAL_RANK uses GPU LOCAL_RANK)"
            )
        if dev.index is None:
            torch.cuda.set_device(local)
    if owns:
        dist.init_process_group(backend, rank=rank, world_size=world)
    return Context(rank, world, local, backend, owns)


def teardown(ctx: Context | None) -> None:
    """Destroy the process group if :func:`setup` initialised it."""
    if ctx is not None and ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def check_batches(n_train: int, batch_size: int, ctx: Context | None) -> None:
    """``ValueError`` unless every mini-batch has at least one initial condition per process."""
    if ctx is None:
        return
    smallest = min(batch_size, n_train % batch_size or batch_size)
    if smallest < ctx.world_size:
        raise ValueError(
            f"data-parallel training over {ctx.world_size} processes needs at least "
            f"{ctx.world_size} initial conditions in every mini-batch; with n_train={n_train} "
            f"and batch_size={batch_size} one has {smallest} (change --batch-size or --n-train, "
            "or use fewer processes)"
        )


def shard(n: int, ctx: Context) -> slice:
    """This rank's contiguous part ``[r n / W, (r + 1) n / W)`` of a mini-batch of ``n``."""
    return slice(ctx.rank * n // ctx.world_size, (ctx.rank + 1) * n // ctx.world_size)


class ShardObjective(nn.Module):
    """The scaled loss ``L_r`` of one shard (module docstring), as a module for DDP to wrap.

    DistributedDataParallel averages gradients only for a forward pass that runs through its
    wrapper, and the closed loop is not the policy's ``forward``: this module's ``forward`` runs
    ``rollout(policy, index)`` (a :class:`train.closed_loop.Rollout` from the training conditions
    ``index``) and returns ``(L_r, cost_sum, r_min)``: the loss to back-propagate, the shard's
    summed cost and its least ``r(T)`` (both detached).
    """

    def __init__(self, policy: nn.Module, rollout: Callable):
        super().__init__()
        self.policy = policy
        self._rollout = rollout

    def forward(self, index: Tensor, batch_size: int, world_size: int):
        """``(L_r, cost_sum, r_min)`` for the shard ``index`` of a mini-batch of ``batch_size``."""
        ro = self._rollout(self.policy, index)
        cost_sum = ro.cost_per_ic.sum()
        loss = cost_sum * (world_size / batch_size)
        return loss, cost_sum.detach(), ro.r_final.detach().min()


def wrap(policy: nn.Module, rollout: Callable, ctx: Context) -> nn.Module:
    """``DistributedDataParallel(ShardObjective(policy, rollout))`` on this rank's device.

    The parameters are broadcast from rank 0 (they are equal already: same seed, same checkpoint);
    the policy's buffers (index tables) never change, so they are not re-broadcast every step.
    """
    from torch.nn.parallel import DistributedDataParallel

    device = next(policy.parameters()).device
    ids = [device.index if device.index is not None else ctx.local_rank]
    return DistributedDataParallel(
        ShardObjective(policy, rollout),
        device_ids=ids if device.type == "cuda" else None,
        broadcast_buffers=False,
    )


def start_run(ctx: Context, out: Path | None, cfg, resume: bool, resumable) -> dict | None:
    """:func:`train.runio.start_run` on rank 0 only; the checkpoint to resume from on every rank.

    Rank 0 checks everything and writes ``config.json`` and ``env.json``; its error (if any) is
    sent to every rank, which raises it too (the same type and message), so that no process is
    left waiting. The other ranks then check their device and read the checkpoint.
    """
    from . import runio

    ckpt, error = None, None
    if ctx.is_main:
        try:
            ckpt = runio.start_run(out, cfg, resume, resumable)
        except Exception as err:  # noqa: BLE001 - every rank raises it, none is left waiting
            error = err
    message = [None if error is None else (type(error).__name__, str(error))]
    dist.broadcast_object_list(message, src=0, device=_collective_device(ctx))
    if error is not None:
        raise error
    if message[0] is not None:
        kind, text = message[0]
        if kind == "RunFileError":
            raise runio.RunFileError(text)
        if kind in ("ValueError", "ConfigError"):
            raise ValueError(text)
        raise RuntimeError(f"rank 0 could not start the run: {kind}: {text}")
    if not ctx.is_main:
        runio.check_device(cfg.env.device)
        if out is not None and resume:
            ckpt = runio.load_checkpoint(out, map_location=cfg.env.device)
    return ckpt


def epoch_stats(ctx: Context, loss: float | Tensor, r_min: float | Tensor, stop: bool):
    """``(loss, r_min, stop)`` over all ranks: the summed loss, the least ``r``, any Ctrl-C."""
    device = _collective_device(ctx)
    total = torch.stack([torch.as_tensor(loss, dtype=torch.float64), torch.tensor(float(stop))])
    total = total.to(device)
    least = torch.as_tensor(r_min, dtype=torch.float64).reshape(1).to(device)
    dist.all_reduce(total, op=dist.ReduceOp.SUM)
    dist.all_reduce(least, op=dist.ReduceOp.MIN)
    return total[0].cpu(), least[0].cpu(), bool(total[1] > 0)


def _collective_device(ctx: Context) -> torch.device:
    """Where small tensors of a collective live: the current GPU for nccl, else the CPU."""
    if ctx.backend == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")

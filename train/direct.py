r"""Direct differentiable training of a closed-loop policy on a Kuramoto network.

Reads top to bottom: :func:`build_problem` (the network of ``cfg.env`` and its splits,
:func:`kuramoto_env.tasks.draw_splits`) -> :func:`make_policy` -> :func:`train` (Adam on the cost of
eq. (opt_prob), gradients by backpropagation through the closed loop
:func:`train.closed_loop.closed_loop_rollout`, or by the adjoint method) -> :func:`evaluate` (the
numbers of ``metrics.json``). On a grid the conditions carry its event (a trip, a load step or a
fluctuating load), so grid tasks train like every other task.

Randomness: one ``torch.Generator`` per purpose, never the global RNG. ``env.seed`` draws ``omega``
(unless ``env.omega_seed`` fixes it) and then the training initial conditions, and initialises the
parameters; ``seed + 1`` drives the mini-batch shuffling (its state is checkpointed); the held-out
set is drawn with ``test_seed`` (default ``seed + 10_000``), the validation set of ``keep_best``
with ``val_seed`` (default ``seed + 20_000``). The graphs use ``env.graph_seed``.

Output folder (:mod:`train.runio`): ``config.json``, ``env.json``, ``policy.pt``, ``checkpoint.pt``
(model, optimizer, generator state, epoch, loss history; written atomically every
``checkpoint_every`` epochs, on Ctrl-C and at the end, the previous one kept) and ``metrics.json``.

Data-parallel training: launched by ``torchrun`` (``WORLD_SIZE > 1``), :func:`train` splits every
mini-batch over the processes and averages the gradients with DistributedDataParallel, so that each
Adam step is the single process's (:mod:`train.distributed`); rank 0 writes the run folder.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import networkx as nx
import torch
from torch import Tensor, nn

import ph_policy
from kuramoto_env import Conditions, KuramotoConfig
from kuramoto_env.physics import order_parameter
from kuramoto_env.tasks import TaskData, draw_splits

from . import distributed, runio
from .closed_loop import Rollout, closed_loop_rollout, is_discrete_time, trajectory_cost
from .config import TrainConfig
from .logs import make_logger
from .metrics import grid_metrics
from .runio import (
    ENV_FILE,
    METRICS_FILE,
    POLICY_FILE,
    Interrupted,
    RunFileError,
    deferred_interrupt,
    finished_run,
    read_json,
    save_checkpoint,
    start_run,
    write_json,
)

__all__ = [
    "Run",
    "Interrupted",
    "build_problem",
    "make_policy",
    "rollout",
    "train",
    "resume",
    "evaluate",
    "finite_mean",
    "references",
    "summary_line",
    "load_run",
    "METRIC_FIELDS",
    "RESUMABLE_FIELDS",
]

METRIC_FIELDS = (
    "train_seconds",
    "epochs",
    "final_loss",
    "r_final_train",
    "r_final_test_mean",
    "r_final_test_min",
    "r_hold_test_mean",
    "control_energy",
)
"""The fields ``metrics.json`` always holds (more are added, see :func:`evaluate`)."""

RESUMABLE_FIELDS = ("epochs", "threads", "log_every", "checkpoint_every", "segments", "logger")
"""Settings that ``--resume`` may change: the run's length and what does not enter the arithmetic
(``segments`` trades memory for time; the gradients agree to rounding)."""


def build_problem(
    cfg: TrainConfig, n_test: int | None = None, test_seed: int | None = None
) -> TaskData:
    """The network of ``cfg.env`` and its splits for the run's seed (:func:`kuramoto_env.tasks.draw_splits`).

    ``omega`` (unless ``env.omega_seed`` fixes it) and then the ``n_train`` training conditions from
    the generator of ``seed``; the validation conditions (``n_val > 0``) from ``val_seed``'s; the
    held-out conditions from ``test_seed``'s. ``n_test`` and ``test_seed`` override the
    configuration's (for :mod:`train.evaluation`). A grid's conditions carry its event
    (``env.grid_event``). The conditions are drawn with the law every env of this configuration
    draws from at a reset.
    """
    seed = cfg.resolved_test_seed(cfg.env) if test_seed is None else test_seed
    n = cfg.n_test if n_test is None else n_test
    return draw_splits(cfg.env, cfg.seed, cfg.n_train, cfg.n_val, n, cfg.resolved_val_seed(), seed)


def make_policy(cfg: TrainConfig, graph: nx.Graph) -> nn.Module:
    """The policy named by ``cfg.policy``, built from :mod:`ph_policy` on the communication ``graph``.

    ``ph``: :class:`ph_policy.PortHamiltonianController` (eq. Controller; learned ``J``, ``Lambda``,
    block-sparse ``G`` on the graph's pattern, log-cosh Hamiltonian, ``epsilon``); ``shared_ph``:
    :class:`ph_policy.SharedPortHamiltonianController`, the same with one set of weights for every
    agent (``G`` blocks by role, degree-normalised), which runs on any graph. Baselines:
    :class:`ph_policy.CentralisedMLP`, :class:`ph_policy.DistributedMLP` (shared weights) and
    :class:`ph_policy.DistributedGRU`, with ``cfg.hidden`` units. All are seeded with ``seed``.
    """
    env = cfg.env
    kw: dict[str, Any] = {"seed": cfg.seed, "device": env.device, "dtype": env.torch_dtype}
    if cfg.policy in ("ph", "shared_ph"):
        region: dict[str, Any] = {}
        if cfg.euler_theta:  # the Euler step kept in its certified region at the task's dt
            region = {"certified_euler_dt": env.dt, "euler_theta": cfg.euler_theta}
        cls = (
            ph_policy.PortHamiltonianController
            if cfg.policy == "ph"
            else ph_policy.SharedPortHamiltonianController
        )
        return cls(
            graph,
            state_dim=cfg.state_dim,
            epsilon=cfg.epsilon,
            hamiltonian=cfg.hamiltonian,
            hamiltonian_kwargs=_hamiltonian_kwargs(cfg),
            alpha_bound=cfg.alpha_bound,
            init_scale=cfg.init_scale,
            step_method=cfg.controller_step,
            **region,
            **kw,
        )
    if cfg.policy == "centralised_mlp":
        return ph_policy.CentralisedMLP(env.n_agents, hidden=cfg.hidden, **kw)
    if cfg.policy == "distributed_mlp":
        return ph_policy.DistributedMLP(graph, hidden=cfg.hidden, **kw)
    return ph_policy.DistributedGRU(graph, hidden=cfg.hidden, **kw)


def _hamiltonian_kwargs(cfg: TrainConfig) -> dict:
    """The Hamiltonian's keyword arguments: the bias and amplitude of the affine ones (none for mlp)."""
    if cfg.hamiltonian == "mlp":
        return {}
    return {"bias": cfg.bias} | ({"amplitude": cfg.amplitude} if cfg.amplitude else {})


def rollout(
    cfg: TrainConfig,
    data: TaskData,
    policy: nn.Module,
    cond: Conditions,
    n_steps: int | None = None,
    record: bool = False,
    gradient: str = "bptt",
) -> Rollout:
    """The closed loop of ``cfg`` (:func:`train.closed_loop.closed_loop_rollout`) from ``cond``.

    With the run's plant (its integrator from ``cfg``), controller step and cost, the conditions'
    disturbance (a grid's event),
    ``n_steps`` periods (default the horizon's) and, with ``gradient="bptt"`` and autograd on,
    ``cfg.segments`` checkpointing segments.
    """
    env = cfg.env
    n = cfg.n_steps if n_steps is None else n_steps
    plant = data.plant
    if plant.integrator != env.integrator:  # cfg sets the run's integrator (the fine-step check)
        plant = plant.replace(integrator=env.integrator)
    return closed_loop_rollout(
        policy,
        plant,
        cond.theta0,
        cond.x0,
        env.dt,
        n,
        controller_step=cfg.controller_step,
        w=cond.disturbance(n, env.dt),
        cost_on=env.cost_on,
        beta=env.beta,
        record=record,
        gradient=gradient,
        segments=cfg.segments if gradient == "bptt" else 1,
    )


# --------------------------------------------------------------------------- training
def train(
    cfg: TrainConfig,
    out: str | os.PathLike | None = None,
    resume: bool = False,
    progress: bool = True,
) -> tuple[nn.Module, dict]:
    """Train ``cfg.policy`` on ``cfg``'s problem; return the trained policy and its metrics.

    Each epoch is one pass over the ``S`` training initial conditions in mini-batches of
    ``batch_size`` (all at once when 0), one Adam step per mini-batch, on the cost of eq. (opt_prob).
    With ``out``, writes the run folder (module docstring); every check (device, folder) happens
    before anything is written. ``resume`` continues the run found in ``out`` (use :func:`resume`
    to continue from the folder alone); it ends with the same parameters as an uninterrupted run.
    Ctrl-C writes a checkpoint at the end of the current epoch and raises :class:`Interrupted`.
    With ``cfg.keep_best`` the run ends with its best parameters: of lowest validation cost when
    ``cfg.n_val > 0`` (checked every ``cfg.val_every`` epochs and at the end; the choice reads no
    held-out condition unless ``val_seed`` equals ``test_seed``), else of lowest training loss.

    Under ``torchrun`` (``WORLD_SIZE > 1``, or a process group initialised by the caller) the
    training is data-parallel over the initial conditions (:mod:`train.distributed`): the same
    updates as one process; rank 0 writes ``out``, shows the bar and returns the full metrics, the
    other ranks return the trained policy and the training fields only.
    """
    if not isinstance(cfg, TrainConfig):
        raise TypeError(f"expected a TrainConfig, got {type(cfg).__name__}")
    out_path = Path(out) if out is not None else None
    if out_path is not None and resume and cfg.lr_schedule != "constant":
        old = load_config(out_path)
        if cfg.epochs != old.epochs:
            raise ValueError(
                f"--resume: a {cfg.lr_schedule} schedule is fixed by the run's epochs "
                f"({old.epochs}); only a run with a constant learning rate can be extended"
            )
    ctx = distributed.setup(cfg.env.device)
    try:
        distributed.check_batches(cfg.n_train, cfg.batch_size or cfg.n_train, ctx)
        if ctx is None:
            ckpt = start_run(out_path, cfg, resume, RESUMABLE_FIELDS)
            done = finished_run(out_path, ckpt, cfg.epochs, "epoch", "--epochs")
            if done is not None:
                return done
        else:
            ckpt = distributed.start_run(ctx, out_path, cfg, resume, RESUMABLE_FIELDS)
        old_threads = torch.get_num_threads()
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        try:
            return _train(cfg, out_path, ckpt, progress, ctx)
        finally:
            torch.set_num_threads(old_threads)
    finally:
        distributed.teardown(ctx)


def resume(out: str | os.PathLike, progress: bool = True, **changes) -> tuple[nn.Module, dict]:
    """Continue the run in ``out`` from its own ``config.json``.

    ``changes`` may set :data:`RESUMABLE_FIELDS` (e.g. ``epochs=800`` to extend a run with a
    constant learning rate); a change of any other field the run's policy reads raises
    ``ValueError``.
    """
    return train(load_config(out).replace(**changes), out=out, resume=True, progress=progress)


def load_config(out: str | os.PathLike) -> TrainConfig:
    """The :class:`TrainConfig` of the run in ``out`` (a clear error naming a bad file)."""
    return runio.load_config(out, TrainConfig)


def _train(cfg: TrainConfig, out_path: Path | None, ckpt: dict | None, progress: bool, ctx=None):
    from tqdm.auto import tqdm

    main = ctx is None or ctx.is_main  # the process that writes the run folder and shows the bar
    progress = progress and main
    data = build_problem(cfg)
    policy = make_policy(cfg, data.problem.comm_graph)
    # foreach: one multi-tensor update instead of a loop over the parameters (on the CPU too,
    # where it is not the default); the same numbers as the loop
    optimizer = torch.optim.Adam(policy.parameters(), lr=cfg.lr, foreach=True)
    s = cfg.n_train
    batch = s if cfg.batch_size == 0 else cfg.batch_size
    n_updates = cfg.epochs * math.ceil(s / batch)
    scheduler = (
        torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=n_updates)
        if cfg.lr_schedule == "cosine"
        else None
    )
    params = [p for p in policy.parameters() if p.requires_grad]
    shuffle = torch.Generator().manual_seed(cfg.seed + 1)
    start, losses, seconds = 0, [], 0.0
    # keep_best: the parameters an epoch started from, for the epoch of lowest loss (validation
    # cost with n_val > 0; else the training loss: with mini-batches the mean over the epoch's
    # steps, exact for full-batch training). "epoch" counts the epochs of updates they had.
    on_val = cfg.keep_best and data.validation is not None
    best: dict[str, Any] = {"loss": math.inf, "epoch": -1, "model": None}
    val_costs: list[list[float]] = []  # [epoch, validation cost] of every check
    if ckpt is not None:
        policy.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        if scheduler is not None:
            scheduler.load_state_dict(ckpt["scheduler"])
        shuffle.set_state(ckpt["shuffle_generator"])
        start, losses, seconds = ckpt["epoch"], list(ckpt["losses"]), ckpt["train_seconds"]
        best = ckpt.get("best", best)
        val_costs = [list(v) for v in ckpt.get("val_costs", [])]
        if start > cfg.epochs:
            raise ValueError(f"--resume: the run is at epoch {start}, past --epochs {cfg.epochs}")
    log = make_logger(cfg.logger, out_path if main else None)
    objective = None
    if ctx is not None:  # after loading: DDP broadcasts rank 0's parameters (equal already)
        objective = distributed.wrap(
            policy,
            lambda pol, index: rollout(cfg, data, pol, data.train[index], gradient=cfg.gradient),
            ctx,
        )

    def validate(epoch: int) -> None:
        """The validation cost of the current parameters; keep them if they are the best."""
        nonlocal best
        assert data.validation is not None  # only called with on_val
        with torch.no_grad():
            ro = rollout(cfg, data, policy, data.validation)
        cost = finite_mean(ro.cost_per_ic)
        val_costs.append([epoch, cost])
        if log is not None:
            log.log_scalar("validation_cost", cost, step=epoch)
        if cost < best["loss"]:  # NaN and inf are never best
            best = {"loss": cost, "epoch": epoch, "model": _snapshot(policy)}

    def checkpoint(epoch: int) -> None:
        if out_path is None or not main:
            return
        state = {
            "model": policy.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": None if scheduler is None else scheduler.state_dict(),
            "shuffle_generator": shuffle.get_state(),
            "epoch": epoch,
            "losses": [float(v) for v in losses],
            "train_seconds": seconds + time.perf_counter() - t0,
            "best": best,
            "val_costs": val_costs,
        }
        save_checkpoint(out_path, state)
        ph_policy.save_policy(policy, out_path / POLICY_FILE)

    bar = tqdm(
        range(start, cfg.epochs),
        initial=start,
        total=cfg.epochs,
        disable=not progress,
        desc=f"{cfg.policy} {cfg.env.topology}",
        dynamic_ncols=True,
    )
    t0 = time.perf_counter()
    diverged = None
    device = cfg.env.device
    with deferred_interrupt() as interrupt:
        for epoch in bar:
            if on_val and epoch % cfg.val_every == 0:
                validate(epoch)
            elif cfg.keep_best and not on_val:
                at_start = _snapshot(policy)
            order = torch.randperm(s, generator=shuffle) if batch < s else None
            epoch_loss: float | Tensor  # a tensor after the first batch
            r_min: float | Tensor
            epoch_loss, r_min = 0.0, 1.0
            for b in range(0, s, batch):
                idx = None if order is None else order[b : b + batch].to(device)
                if objective is None:
                    cond = data.train if idx is None else data.train[idx]
                    ro = rollout(cfg, data, policy, cond, gradient=cfg.gradient)
                    optimizer.zero_grad(set_to_none=True)
                    ro.cost.backward()
                    cost_sum, r_batch = ro.cost.detach() * len(cond), ro.r_final.detach().min()
                else:  # this rank's shard; DDP averages the gradients in backward
                    if idx is None:
                        idx = torch.arange(s, device=device)
                    part = idx[distributed.shard(len(idx), ctx)]
                    optimizer.zero_grad(set_to_none=True)
                    shard_loss, cost_sum, r_batch = objective(part, len(idx), ctx.world_size)
                    shard_loss.backward()
                if cfg.grad_clip:
                    torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
                optimizer.step()
                if scheduler is not None:
                    scheduler.step()
                epoch_loss += cost_sum / s
                r_min = torch.minimum(torch.as_tensor(r_min), r_batch)
            stop = interrupt["stop"]
            if ctx is not None:  # every rank takes the same decisions below
                epoch_loss, r_min, stop = distributed.epoch_stats(ctx, epoch_loss, r_min, stop)
            losses.append(epoch_loss)
            if log is not None:
                log.log_scalar("train_loss", float(epoch_loss), step=epoch + 1)
                log.log_scalar("lr", optimizer.param_groups[0]["lr"], step=epoch + 1)
            loss = float(epoch_loss)
            if cfg.keep_best and not on_val and loss < best["loss"]:  # NaN is never best
                best = {"loss": loss, "epoch": epoch, "model": at_start}
            if not math.isfinite(loss):
                # the parameters are no longer finite: no later epoch can recover, so stop here
                if not (cfg.keep_best and best["model"] is not None):
                    raise FloatingPointError(
                        f"training diverged: the loss is {loss} at epoch {epoch} "
                        f"({cfg.policy} on {cfg.env.topology}); try a smaller lr or --grad-clip"
                        + ("" if cfg.keep_best else ", or --keep-best")
                    )
                diverged = epoch
                break
            if progress and (epoch % cfg.log_every == 0 or epoch == cfg.epochs - 1):
                bar.set_postfix(loss=f"{loss:.3e}", r_min=f"{float(r_min):.6f}")
            if stop and epoch + 1 < cfg.epochs:
                bar.close()
                checkpoint(epoch + 1)
                where = f"; checkpoint in {out_path}" if out_path is not None else ""
                raise Interrupted(f"interrupted after epoch {epoch + 1} of {cfg.epochs}{where}")
            if (epoch + 1) % cfg.checkpoint_every == 0 and epoch + 1 < cfg.epochs:
                checkpoint(epoch + 1)
    bar.close()
    losses[:] = [float(v) for v in losses]
    if on_val and diverged is None and (not val_costs or val_costs[-1][0] < cfg.epochs):
        validate(cfg.epochs)  # the last parameters
    if cfg.keep_best and best["model"] is not None:
        policy.load_state_dict(best["model"])
    if start < cfg.epochs or ckpt is None:
        checkpoint(cfg.epochs)
    seconds += time.perf_counter() - t0
    solves = _solver_record(policy)  # the training rollouts' discrete-gradient solves
    metrics = evaluate(cfg, data, policy, progress=progress) if main else {}
    metrics.update({f"training_{k}": v for k, v in solves.items()})
    if main:
        _warn_failed_solves(solves)
    metrics.update(
        train_seconds=seconds,
        epochs=cfg.epochs,
        initial_loss=losses[0] if losses else math.nan,
        last_epoch_loss=losses[-1] if losses else math.nan,
        losses=losses,
    )
    if on_val:
        metrics.update(
            best_epoch=best["epoch"], best_validation_cost=best["loss"], validation_costs=val_costs
        )
    elif cfg.keep_best:
        metrics.update(best_epoch=best["epoch"], best_epoch_loss=best["loss"])
    if diverged is not None:
        metrics.update(diverged_epoch=diverged)
    if out_path is not None and main:
        write_json(out_path / METRICS_FILE, metrics)
    return policy, metrics


def _snapshot(policy: nn.Module) -> dict:
    """A detached copy of ``policy``'s parameters and buffers (for ``keep_best``)."""
    return {k: v.detach().clone() for k, v in policy.state_dict().items()}


# --------------------------------------------------------------------------- evaluation
def finite_mean(v: Tensor) -> float:
    """The mean of ``v`` with every non-finite entry counted as ``inf``.

    A diverged condition makes the mean infinite, never NaN, so it is never chosen as the lowest.
    """
    v = torch.where(torch.isfinite(v), v, torch.full_like(v, math.inf))
    return float(v.mean())


def _warn_failed_solves(solves: dict) -> None:
    """Print a warning to stderr if some of training's discrete-gradient solves failed."""
    if solves["dg_failed_steps"]:
        print(
            f"warning: {solves['dg_failed_steps']} of {solves['dg_steps']} discrete-gradient "
            f"solves of training did not converge (worst residual {solves['dg_max_residual']:.3e}); "
            "the dissipation inequality holds only up to the residual there",
            file=sys.stderr,
        )


def _solver_record(policy: nn.Module) -> dict:
    """The policy's discrete-gradient solver record so far (zeros if it never solved), reset."""
    rec = getattr(policy, "solver_record", None)
    if rec is None:
        return {"dg_steps": 0, "dg_failed_steps": 0, "dg_max_residual": 0.0}
    out = rec.as_dict()
    rec.reset()
    return out


@torch.no_grad()
def evaluate(cfg: TrainConfig, data: TaskData, policy: nn.Module, progress: bool = False) -> dict:
    """The numbers of ``metrics.json`` for the current parameters (``progress``: a bar by stage).

    ``final_loss``: the cost on the training set (BPTT rollout); ``r_final_train``: min over the
    training initial conditions of ``r(T)``; on the held-out set, ``r(T)`` mean and min and the mean
    ``r(hold_factor T)`` (the closed loop simulated past the horizon); ``control_energy``: the mean
    over the held-out set of ``int_0^T |u|^2 dt`` (``u`` the plant's gain). Also: the same on the
    training set, ``r(0)``, ``max |u|``, ``K_c``, and the 10x finer-step check. ``r`` is on the
    cost's signal (``env.cost_on``); ``r_phase_*`` and ``r_frequency_*`` give both.
    ``test_cost``: the task's cost ``J`` on the held-out set over ``[0, T]``, beside the
    references of :func:`references` on the same conditions. On a grid
    (``plant="swing"``) also the test means of :func:`train.metrics.grid_metrics` over ``[0, T]``
    (``nadir_hz_test_mean``, ...).
    """
    from tqdm.auto import tqdm

    stages = ["training set", "held-out set", "finer step", "references"]
    bar = tqdm(
        total=len(stages),
        disable=not progress,
        desc=f"evaluating on {cfg.n_test} held-out conditions",
        unit="stage",
        dynamic_ncols=True,
    )

    def stage(k: int) -> None:
        if k:
            bar.update(1)
        if k < len(stages):
            bar.set_postfix_str(stages[k])

    stage(0)
    tr = rollout(cfg, data, policy, data.train)
    stage(1)
    n_hold = cfg.n_steps * cfg.hold_factor
    te = rollout(cfg, data, policy, data.test, n_hold, record=True)
    assert te.u is not None  # recorded
    on_freq = cfg.env.cost_on != "phase"  # "deviation" (swing plant) is on the frequencies too
    r_phase, r_freq = order_parameter(te.theta), order_parameter(te.x)
    r = r_freq if on_freq else r_phase  # (n_hold + 1, n_test)
    r_T, r_hold = r[cfg.n_steps], r[-1]
    u_T = te.u[: cfg.n_steps]
    energy = cfg.env.dt * (u_T * u_T).sum(-1).sum(0)
    z0 = data.test.x0 if on_freq else data.test.theta0
    stage(2)
    fine = _fine_step_check(cfg, data, policy)
    test_cost = trajectory_cost(
        te.theta, te.x, te.u, data.edges, cfg.env.cost_on, cfg.env.beta, cfg.n_steps
    )[0]
    grid = {}
    if cfg.env.plant == "swing":  # the frequency metrics of a grid over [0, T]
        at_t = te if cfg.hold_factor == 1 else rollout(cfg, data, policy, data.test, record=True)
        assert data.problem.inertia is not None  # the swing plant's M
        per_ic = grid_metrics(at_t, data.problem.inertia, cfg.env.dt)
        grid = {f"{k}_test_mean": float(v.mean()) for k, v in per_ic.items()}
    stage(3)
    refs = references(cfg, data)
    stage(4)
    bar.close()
    return {
        **grid,
        **fine,
        **diagnostics(cfg, policy, u_T),
        **refs,
        "test_cost": finite_mean(test_cost),
        "final_loss": float(tr.cost),
        "r_final_train": float(tr.r_final.min()),
        "r_final_train_mean": float(tr.r_final.mean()),
        "r_final_test_mean": float(r_T.mean()),
        "r_final_test_min": float(r_T.min()),
        "r_hold_test_mean": float(r_hold.mean()),
        "r_hold_test_min": float(r_hold.min()),
        "r_initial_test_mean": float(order_parameter(z0).mean()),
        "r_phase_final_test_mean": float(r_phase[cfg.n_steps].mean()),
        "r_frequency_final_test_mean": float(r_freq[cfg.n_steps].mean()),
        "control_energy": float(energy.mean()),
        "control_energy_train": float(tr.energy.mean()),
        "u_max_abs_test": float(u_T.abs().max()),
        "hold_time": cfg.horizon * cfg.hold_factor,
        "k_c": data.k_c,
        "coupling_K": data.coupling * cfg.env.n_agents,
        "n_parameters": sum(p.numel() for p in policy.parameters()),
        **_solver_record(policy),  # the evaluation's solves (training's: training_dg_*)
    }


REFERENCE_GAINS = (0.0, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0)
"""The constant gains the run's reference is chosen from (:func:`references`)."""
REFERENCE_KAPPAS = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
"""The droop values ``kappa = 1 / R`` a grid run's reference is chosen from."""


@torch.no_grad()
def references(cfg: TrainConfig, data: TaskData) -> dict:
    """What the run's numbers mean: no control and the best constant control, on its held-out set.

    The zero gain (:class:`ph_policy.ZeroGain`) and the constant gain of :data:`REFERENCE_GAINS`
    (on a grid, the droop of :data:`REFERENCE_KAPPAS`, :class:`ph_policy.Droop`) of lowest cost on
    the validation set (the training set without one), then both on the held-out set: its cost
    ``J`` over ``[0, T]`` and its mean ``r(T)`` on the cost's signal. A reference is chosen
    without reading the held-out set.
    """
    n = cfg.env.n_agents
    grid = data.problem.grid
    candidates: dict[float, nn.Module]
    if grid is not None:
        candidates = {k: ph_policy.Droop.from_kappa(grid, k) for k in REFERENCE_KAPPAS}
        label = "droop kappa = {:g}"
    else:
        candidates = {g: ph_policy.ConstantGain(n, g) for g in REFERENCE_GAINS}
        label = "constant gain u = {:g}"
    choose_on = data.validation if data.validation is not None else data.train
    costs = {
        v: finite_mean(rollout(cfg, data, p, choose_on).cost_per_ic) for v, p in candidates.items()
    }
    best = min(costs, key=lambda v: (costs[v], v))
    out = {}
    for key, policy in (("zero_gain", ph_policy.ZeroGain(n)), ("reference", candidates[best])):
        ro = rollout(cfg, data, policy, data.test)
        out[f"{key}_test_cost"] = finite_mean(ro.cost_per_ic)
        out[f"{key}_r_test_mean"] = float(ro.r_final.mean())
    return {**out, "reference": label.format(best), "reference_value": best}


def summary_line(metrics: dict) -> str:
    """One line: the held-out cost and ``r(T)`` beside the zero gain's and the reference's."""
    if "test_cost" not in metrics:
        return "held-out numbers: see metrics.json"
    return (
        f"held-out cost J = {metrics['test_cost']:.4g} (zero gain {metrics['zero_gain_test_cost']:.4g}, "
        f"{metrics['reference']}: {metrics['reference_test_cost']:.4g}); "
        f"r(T) = {metrics['r_final_test_mean']:.4f} (zero gain {metrics['zero_gain_r_test_mean']:.4f}, "
        f"{metrics['reference']}: {metrics['reference_r_test_mean']:.4f})" + _step_note(metrics)
    )


def _step_note(metrics: dict) -> str:
    step = metrics.get("controller_step")
    if not step:
        return ""
    if metrics.get("certified") and step == "euler":
        return "; euler controller step, kept in its certified region (ph_policy.euler_region)"
    covered = "covered by" if metrics.get("certified") else "not covered by"
    return f"; {step} controller step, {covered} the L2-gain theorem"


@torch.no_grad()
def diagnostics(cfg: TrainConfig, policy: nn.Module, u: Tensor) -> dict:
    """Where the control effort comes from, from the held-out gains ``u`` ``(n_steps, S, N)``.

    ``u_sign_flip_rate``: the fraction of steps at which a node's gain changes sign (about 1 for a
    period-2 oscillation). For the pH controller, ``euler_stiffness = dt alpha max_i c_i |K_i|_2^2``
    (``c_i`` the Hamiltonian's amplitude, 1 without one; forward Euler on the damped part is stable
    only below about 2) and ``bias_max_abs = max |b|``. ``controller_step``: the step the pH
    controller ran (``None`` for the baselines); ``certified``: whether a dissipation inequality
    covers the controller as run (a pH controller with the ``discrete_gradient`` step, or with the
    Euler step kept in its region, ``certified_euler_dt``).
    """
    flips = (u[1:] * u[:-1] < 0).double().mean() if u.shape[0] > 1 else torch.tensor(math.nan)
    out: dict[str, Any] = {
        "u_sign_flip_rate": float(flips),
        "euler_stiffness": math.nan,
        "bias_max_abs": math.nan,
    }
    own = getattr(policy, "step_method", None)  # a pH controller's own step (saved with it)
    out["controller_step"] = None if own is None else cfg.controller_step
    region_dt = getattr(policy, "certified_euler_dt", None)  # an Euler step kept in its region
    in_region = region_dt is not None and cfg.controller_step == "euler" and cfg.env.dt <= region_dt
    out["certified"] = own is not None and (cfg.controller_step == "discrete_gradient" or in_region)
    if hasattr(policy, "alpha") and hasattr(getattr(policy, "H", None), "K"):
        ph: Any = policy  # the pH controller: alpha() and H, beyond nn.Module's type
        k2 = torch.linalg.matrix_norm(ph.H.K, ord=2) ** 2
        if ph.H.log_amplitude is not None:
            k2 = torch.exp(ph.H.log_amplitude) * k2
        out["euler_stiffness"] = float(cfg.env.dt * ph.alpha() * k2.max())
        b = getattr(ph.H, "b", None)
        out["bias_max_abs"] = 0.0 if b is None else float(b.abs().max())
    return out


FINE_FACTOR = 10
"""How much finer the step of the discretisation check is (see :func:`_fine_step_check`)."""
FINE_ICS = 32
"""How many held-out initial conditions the discretisation check uses (it is 10x longer)."""


def _fine_step_check(cfg: TrainConfig, data: TaskData, policy: nn.Module) -> dict:
    """Held-out ``r(T)`` and ``r(hold_factor T)`` when the trained loop runs with a 10x finer step.

    The controller was trained in a sampled-data loop with step ``dt``; a controller that works
    only because of its discretisation (e.g. a period-2 oscillation of the forward-Euler step that
    the Euler plant turns into a contraction) loses its performance when the same parameters run
    at ``dt / 10`` (forward Euler for the first-order and second-order plants, the controller's own
    step, the first ``FINE_ICS`` held-out conditions). The GRU is discrete-time: it is not checked (NaN).
    """
    if is_discrete_time(policy) or not cfg.fine_check:
        return {"r_final_test_mean_fine": math.nan, "r_hold_test_mean_fine": math.nan}
    # the swing plant keeps its integrator: forward Euler amplifies its lightly damped modes unless
    # dt is about 2 ms (docs/grids.md)
    integrator = cfg.env.integrator if cfg.env.plant == "swing" else "euler"
    fine = cfg.replace(
        dt=cfg.env.dt / FINE_FACTOR,
        max_steps=cfg.n_steps * FINE_FACTOR,
        integrator=integrator,
    )
    n = cfg.n_steps * FINE_FACTOR
    cond = data.test.head(FINE_ICS)
    ro = rollout(fine, data, policy, cond, n_steps=n * cfg.hold_factor, record=True)
    z = ro.x if cfg.env.cost_on != "phase" else ro.theta
    return {
        "r_final_test_mean_fine": float(order_parameter(z[n]).mean()),
        "r_hold_test_mean_fine": float(order_parameter(z[-1]).mean()),
        "fine_step_dt": fine.env.dt,
    }


# --------------------------------------------------------------------------- loading
@dataclass
class Run:
    """A saved run, loaded by :func:`load_run`.

    Attributes:
        config: its :class:`TrainConfig`.
        env_config: the env it trained on (``env.json``): pass it to any front-end.
        data: :func:`build_problem` of ``config`` (the network and the splits).
        policy: the trained policy (``policy.pt``).
        metrics: ``metrics.json`` (``None`` while the run is unfinished).
    """

    config: TrainConfig
    env_config: KuramotoConfig
    data: TaskData
    policy: nn.Module
    metrics: dict | None


def load_run(out: str | os.PathLike, map_location: str | None = None) -> Run:
    """Load a finished (or checkpointed) run folder.

    A missing or corrupt file raises a one-line :class:`~train.runio.RunFileError` naming it.
    """
    out = Path(out)
    if not out.is_dir():
        raise RunFileError(f"{out}: no such run folder")
    cfg = load_config(out)
    if map_location is not None:
        cfg = cfg.replace(device=str(map_location))
    env_path = out / ENV_FILE
    try:
        env_config = KuramotoConfig.from_json(read_json(env_path))
    except ValueError as err:
        raise RunFileError(f"{env_path}: {err}") from None
    policy = ph_policy.load_policy(out / POLICY_FILE, map_location=cfg.env.device)
    metrics_path = out / METRICS_FILE
    metrics = read_json(metrics_path) if metrics_path.exists() else None
    return Run(cfg, env_config, build_problem(cfg), policy, metrics)

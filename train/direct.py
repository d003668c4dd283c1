r"""Direct differentiable training of a closed-loop policy on a Kuramoto network.

Reads top to bottom: :func:`build_problem` (graph, ``omega``, ``K``, initial conditions) ->
:func:`make_policy` -> :func:`train` (Adam on the cost of eq. (opt_prob), gradients by
backpropagation through :func:`train.rollout.closed_loop_rollout` or by the adjoint method) ->
:func:`evaluate` (the numbers of ``metrics.json``).

Randomness: one ``torch.Generator`` per purpose, never the global RNG. ``seed`` draws ``omega`` and
the training initial conditions (in that order) and initialises the parameters; ``seed + 1`` drives
the mini-batch shuffling (its state is checkpointed); the held-out set is drawn with
``test_seed`` (default ``seed + 10_000``). The graphs use ``graph_seed`` (1, as the authors).

Output folder: ``config.json`` (the full :class:`~train.config.TrainConfig`), ``checkpoint.pt``
(model, optimizer, generator state, epoch, loss history, written atomically every
``checkpoint_every`` epochs) and ``metrics.json`` at the end.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import torch
from torch import Tensor, nn

from kuramoto_env.graphs import EdgeList, edge_list, make_graph
from kuramoto_env.physics import critical_coupling, order_parameter

from .config import TrainConfig, config_from_dict, unused_fields, validate
from .rollout import Rollout, adjoint_rollout, closed_loop_rollout
from .runio import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    METRICS_FILE,
    prepare_out,
    save_checkpoint,
    write_json,
)

__all__ = [
    "Problem",
    "build_problem",
    "sample_initial_conditions",
    "make_policy",
    "rollout",
    "train",
    "evaluate",
    "load_run",
    "METRIC_FIELDS",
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

# Settings that may change between an interrupted run and its resumption (they do not change the
# numbers: device placement is checked elsewhere, threads and logging do not enter the arithmetic).
RESUMABLE_FIELDS = ("threads", "log_every", "checkpoint_every")


@dataclass
class Problem:
    """Everything fixed by the configuration: graph, physics constants, initial conditions.

    Attributes:
        graph: the coupling (= communication) graph.
        edges: its :class:`EdgeList` on the run's device and dtype.
        omega: ``(N,)`` natural frequencies.
        k_c: critical coupling ``K_c``; ``coupling = coupling_ratio * K_c / N`` is ``K / N``.
        coupling: ``K / N``.
        train_theta0, train_x0: ``(S, N)`` training initial conditions.
        test_theta0, test_x0: ``(n_test, N)`` held-out initial conditions (another seed).
    """

    graph: nx.Graph
    edges: EdgeList
    omega: Tensor
    k_c: float
    coupling: float
    train_theta0: Tensor
    train_x0: Tensor
    test_theta0: Tensor
    test_x0: Tensor


def _dtype(cfg: TrainConfig) -> torch.dtype:
    return getattr(torch, cfg.dtype)


def sample_initial_conditions(
    cfg: TrainConfig, n: int, generator: torch.Generator, omega: Tensor
) -> tuple[Tensor, Tensor]:
    """Draw ``n`` initial conditions ``(theta(0), x(0))``, each ``(n, N)``, from ``cfg``'s law.

    ``theta(0) ~ N(0, theta0_scale^2)`` or ``U(-theta0_scale, theta0_scale)``; for the second-order
    plant ``x(0) ~ N(0, x0_std^2)``; for the first-order plant ``x(0) = omega`` (its frequency before
    the controller acts, ``theta' = omega`` at zero gain). Drawn in float64 on the CPU with
    ``generator``, then cast: the same seed gives the same set on every device and dtype.
    """
    shape = (n, cfg.n_agents)
    if cfg.theta0_dist == "normal":
        theta = cfg.theta0_scale * torch.randn(shape, generator=generator, dtype=torch.float64)
    else:
        draw = torch.rand(shape, generator=generator, dtype=torch.float64)
        theta = cfg.theta0_scale * (2.0 * draw - 1.0)
    x = cfg.x0_std * torch.randn(shape, generator=generator, dtype=torch.float64)
    if cfg.plant == "first_order":
        x = omega.detach().cpu().to(torch.float64).expand(shape).clone()
    kw = {"device": cfg.device, "dtype": _dtype(cfg)}
    return theta.to(**kw), x.to(**kw)


def build_problem(cfg: TrainConfig) -> Problem:
    """Graph, ``omega``, ``K = coupling_ratio K_c`` and both sets of initial conditions."""
    validate(cfg)
    graph = make_graph(cfg.topology, cfg.n_agents, seed=cfg.graph_seed)
    if not nx.is_connected(graph):
        raise ValueError(
            f"the {cfg.topology} graph with N={cfg.n_agents}, graph_seed={cfg.graph_seed} is "
            "disconnected: the network cannot synchronise; pick another graph_seed"
        )
    dtype = _dtype(cfg)
    gen = torch.Generator().manual_seed(cfg.seed)
    omega64 = cfg.omega_std * torch.randn(cfg.n_agents, generator=gen, dtype=torch.float64)
    k_c = critical_coupling(graph, omega64.numpy())
    coupling = cfg.coupling_ratio * k_c / cfg.n_agents
    omega = omega64.to(device=cfg.device, dtype=dtype)
    train_theta0, train_x0 = sample_initial_conditions(cfg, cfg.n_train, gen, omega)
    test_gen = torch.Generator().manual_seed(cfg.resolved_test_seed)
    test_theta0, test_x0 = sample_initial_conditions(cfg, cfg.n_test, test_gen, omega)
    return Problem(
        graph=graph,
        edges=edge_list(graph, device=cfg.device, dtype=dtype),
        omega=omega,
        k_c=k_c,
        coupling=coupling,
        train_theta0=train_theta0,
        train_x0=train_x0,
        test_theta0=test_theta0,
        test_x0=test_x0,
    )


def make_policy(cfg: TrainConfig, graph: nx.Graph) -> nn.Module:
    """The policy named by ``cfg.policy``, built from :mod:`ph_policy` on ``graph``.

    ``ph``: :class:`ph_policy.PortHamiltonianController` (eq. Controller; learned ``J``, ``Lambda``,
    block-sparse ``G`` on the graph's pattern, log-cosh Hamiltonian, ``epsilon``). Baselines:
    :class:`ph_policy.CentralisedMLP`, :class:`ph_policy.DistributedMLP` (shared weights) and
    :class:`ph_policy.DistributedGRU`, with ``cfg.hidden`` units. All take ``cfg.seed``.
    """
    import ph_policy

    kw = {"seed": cfg.seed, "device": cfg.device, "dtype": _dtype(cfg)}
    if cfg.policy == "ph":
        return ph_policy.PortHamiltonianController(
            graph,
            state_dim=cfg.state_dim,
            epsilon=cfg.epsilon,
            hamiltonian=cfg.hamiltonian,
            hamiltonian_kwargs={"bias": cfg.bias}
            | ({"amplitude": cfg.amplitude} if cfg.amplitude else {}),
            alpha_bound=cfg.alpha_bound,
            init_scale=cfg.init_scale,
            **kw,
        )
    if cfg.policy == "centralised_mlp":
        return ph_policy.CentralisedMLP(cfg.n_agents, hidden=cfg.hidden, **kw)
    if cfg.policy == "distributed_mlp":
        return ph_policy.DistributedMLP(graph, hidden=cfg.hidden, **kw)
    if cfg.policy == "gru":
        return ph_policy.DistributedGRU(graph, hidden=cfg.hidden, **kw)
    raise ValueError(f"unknown policy {cfg.policy!r}")


def rollout(
    cfg: TrainConfig,
    problem: Problem,
    policy: nn.Module,
    theta0: Tensor,
    x0: Tensor,
    n_steps: int | None = None,
    record: bool = False,
    gradient: str = "bptt",
) -> Rollout:
    """Closed-loop rollout of ``policy`` from ``(theta0, x0)`` with ``cfg``'s settings."""
    if gradient == "adjoint":
        return adjoint_rollout(
            policy,
            cfg.plant,
            theta0,
            x0,
            problem.omega,
            problem.edges,
            problem.coupling,
            cfg.horizon,
            beta=cfg.beta,
            cost_on=cfg.cost_on,
        )
    return closed_loop_rollout(
        policy,
        cfg.plant,
        theta0,
        x0,
        problem.omega,
        problem.edges,
        problem.coupling,
        cfg.dt,
        cfg.n_steps if n_steps is None else n_steps,
        method=cfg.integrator,
        beta=cfg.beta,
        cost_on=cfg.cost_on,
        record=record,
        policy_method=cfg.controller_step,
    )


def _prepare_out(out: Path, cfg: TrainConfig, resume: bool) -> dict | None:
    return prepare_out(
        out,
        cfg.to_dict(),
        resume,
        normalise=lambda d: config_from_dict(d).to_dict(),
        # fields that the policy never reads cannot change the run either
        resumable=(*RESUMABLE_FIELDS, *unused_fields(cfg.policy)),
        map_location=cfg.device,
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
    With ``out``, writes ``config.json``, checkpoints and ``metrics.json`` there (see the module
    docstring); ``resume`` continues the run found in ``out`` and ends with the same parameters as an
    uninterrupted run (the checkpoint holds everything that the remaining epochs depend on).
    With ``cfg.keep_best`` the run ends with the parameters of its epoch of lowest training loss
    (a guard against a late divergence of Adam; ``best_epoch`` in the metrics says which).
    """
    validate(cfg)
    out_path = Path(out) if out is not None else None
    ckpt = _prepare_out(out_path, cfg, resume) if out_path is not None else None
    if out_path is not None:
        write_json(out_path / CONFIG_FILE, cfg.to_dict())
    old_threads = torch.get_num_threads()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    try:
        return _train(cfg, out_path, ckpt, progress)
    finally:
        torch.set_num_threads(old_threads)


def _train(cfg, out_path, ckpt, progress):
    from tqdm.auto import tqdm

    problem = build_problem(cfg)
    policy = make_policy(cfg, problem.graph)
    optimizer = torch.optim.Adam(policy.parameters(), lr=cfg.lr)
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
    # keep_best: the parameters an epoch started from, for the epoch of lowest loss; with
    # mini-batches the epoch's loss is the mean over its steps (exact for full-batch training)
    best = {"loss": math.inf, "epoch": -1, "model": None}
    if ckpt is not None:
        policy.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        if scheduler is not None:
            scheduler.load_state_dict(ckpt["scheduler"])
        shuffle.set_state(ckpt["shuffle_generator"])
        start, losses, seconds = ckpt["epoch"], list(ckpt["losses"]), ckpt["train_seconds"]
        best = ckpt.get("best", best)

    def checkpoint(epoch: int) -> None:
        if out_path is None:
            return
        state = {
            "model": policy.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": None if scheduler is None else scheduler.state_dict(),
            "shuffle_generator": shuffle.get_state(),
            "epoch": epoch,
            "losses": losses,
            "train_seconds": seconds + time.perf_counter() - t0,
            "config": cfg.to_dict(),
            "best": best,
        }
        save_checkpoint(out_path / CHECKPOINT_FILE, state)

    theta0, x0 = problem.train_theta0, problem.train_x0
    bar = tqdm(
        range(start, cfg.epochs),
        initial=start,
        total=cfg.epochs,
        disable=not progress,
        desc=f"{cfg.policy} {cfg.topology}",
        dynamic_ncols=True,
    )
    t0 = time.perf_counter()
    diverged = None
    for epoch in bar:
        if cfg.keep_best:
            at_start = {k: v.detach().clone() for k, v in policy.state_dict().items()}
        order = torch.randperm(s, generator=shuffle) if batch < s else None
        epoch_loss, r_min = 0.0, 1.0
        for b in range(0, s, batch):
            idx = None if order is None else order[b : b + batch].to(cfg.device)
            th, xx = (theta0, x0) if idx is None else (theta0[idx], x0[idx])
            ro = rollout(cfg, problem, policy, th, xx, gradient=cfg.gradient)
            optimizer.zero_grad(set_to_none=True)
            ro.cost.backward()
            if cfg.grad_clip:
                torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            optimizer.step()
            if scheduler is not None:
                scheduler.step()
            epoch_loss += ro.cost.detach() * th.shape[0] / s
            r_min = torch.minimum(torch.as_tensor(r_min), ro.r_final.detach().min())
        losses.append(epoch_loss)
        loss = float(epoch_loss)
        if cfg.keep_best and loss < best["loss"]:  # NaN is never best
            best = {"loss": loss, "epoch": epoch, "model": at_start}
        if not math.isfinite(loss):
            # the parameters are no longer finite: no later epoch can recover, so stop here
            if not (cfg.keep_best and best["model"] is not None):
                raise FloatingPointError(
                    f"training diverged: the loss is {loss} at epoch {epoch} "
                    f"({cfg.policy} on {cfg.topology}); try a smaller lr or --grad-clip"
                    + ("" if cfg.keep_best else ", or --keep-best true")
                )
            diverged = epoch
            break
        if progress and (epoch % cfg.log_every == 0 or epoch == cfg.epochs - 1):
            bar.set_postfix(loss=f"{loss:.3e}", r_min=f"{float(r_min):.6f}")
        if (epoch + 1) % cfg.checkpoint_every == 0 and epoch + 1 < cfg.epochs:
            losses[:] = [float(v) for v in losses]
            checkpoint(epoch + 1)
    bar.close()
    losses[:] = [float(v) for v in losses]
    if cfg.keep_best and best["model"] is not None:
        policy.load_state_dict(best["model"])
    if start < cfg.epochs or ckpt is None:
        checkpoint(cfg.epochs)
    seconds += time.perf_counter() - t0
    metrics = evaluate(cfg, problem, policy)
    metrics.update(
        train_seconds=seconds,
        epochs=cfg.epochs,
        initial_loss=losses[0] if losses else math.nan,
        last_epoch_loss=losses[-1] if losses else math.nan,
        losses=losses,
    )
    if cfg.keep_best:
        metrics.update(best_epoch=best["epoch"], best_epoch_loss=best["loss"])
    if diverged is not None:
        metrics.update(diverged_epoch=diverged)
    if out_path is not None:
        write_json(out_path / METRICS_FILE, metrics)
    return policy, metrics


@torch.no_grad()
def evaluate(cfg: TrainConfig, problem: Problem, policy: nn.Module) -> dict:
    """The numbers of ``metrics.json`` for the current parameters.

    ``final_loss``: the cost on the training set (BPTT rollout); ``r_final_train``: min over the
    training initial conditions of ``r(T)``; on the held-out set, ``r(T)`` mean and min and the mean
    ``r(hold_factor T)`` (the closed loop simulated past the horizon); ``control_energy``: the mean
    over the held-out set of ``int_0^T |u|^2 dt`` (``u`` the plant's gain). Also: the same on the
    training set, ``r(0)``, the uncontrolled held-out ``r(T)``, ``max |u|`` and ``K_c``.
    """
    tr = rollout(cfg, problem, policy, problem.train_theta0, problem.train_x0)
    n_hold = cfg.n_steps * cfg.hold_factor
    te = rollout(cfg, problem, policy, problem.test_theta0, problem.test_x0, n_hold, record=True)
    z = te.x if cfg.cost_on == "frequencies" else te.theta  # (n_hold + 1, n_test, N)
    r = order_parameter(z)
    r_T, r_hold = r[cfg.n_steps], r[-1]
    u_T = te.u[: cfg.n_steps]
    energy = cfg.dt * (u_T * u_T).sum(-1).sum(0)
    z0 = problem.test_x0 if cfg.cost_on == "frequencies" else problem.test_theta0
    fine = _fine_step_check(cfg, problem, policy)
    return {
        **fine,
        **diagnostics(cfg, policy, u_T),
        "final_loss": float(tr.cost),
        "r_final_train": float(tr.r_final.min()),
        "r_final_train_mean": float(tr.r_final.mean()),
        "r_final_test_mean": float(r_T.mean()),
        "r_final_test_min": float(r_T.min()),
        "r_hold_test_mean": float(r_hold.mean()),
        "r_hold_test_min": float(r_hold.min()),
        "r_initial_test_mean": float(order_parameter(z0).mean()),
        "control_energy": float(energy.mean()),
        "control_energy_train": float(tr.energy.mean()),
        "u_max_abs_test": float(u_T.abs().max()),
        "hold_time": cfg.horizon * cfg.hold_factor,
        "k_c": problem.k_c,
        "coupling_K": problem.coupling * cfg.n_agents,
        "n_parameters": sum(p.numel() for p in policy.parameters()),
    }


@torch.no_grad()
def diagnostics(cfg: TrainConfig, policy: nn.Module, u: Tensor) -> dict:
    """Where the control effort comes from, from the held-out gains ``u`` ``(n_steps, S, N)``.

    ``u_sign_flip_rate``: the fraction of steps at which a node's gain changes sign (about 1 for a
    period-2 oscillation). For the pH controller, ``euler_stiffness = dt alpha max_i c_i |K_i|_2^2``
    (``c_i`` the Hamiltonian's amplitude, 1 without one; forward Euler on the damped part is stable
    only below about 2) and ``bias_max_abs = max |b|``.
    """
    flips = (u[1:] * u[:-1] < 0).double().mean() if u.shape[0] > 1 else torch.tensor(math.nan)
    out = {"u_sign_flip_rate": float(flips), "euler_stiffness": math.nan, "bias_max_abs": math.nan}
    if hasattr(policy, "alpha") and hasattr(getattr(policy, "H", None), "K"):
        k2 = torch.linalg.matrix_norm(policy.H.K, ord=2) ** 2
        if policy.H.log_amplitude is not None:
            k2 = torch.exp(policy.H.log_amplitude) * k2
        out["euler_stiffness"] = float(cfg.dt * policy.alpha() * k2.max())
        b = getattr(policy.H, "b", None)
        out["bias_max_abs"] = 0.0 if b is None else float(b.abs().max())
    return out


def add_diagnostics(out: str | os.PathLike) -> dict:
    """Add :func:`diagnostics` to a finished run's ``metrics.json`` (one held-out rollout)."""
    cfg, problem, policy, metrics = load_run(out)
    with torch.no_grad():
        te = rollout(cfg, problem, policy, problem.test_theta0, problem.test_x0, record=True)
    metrics = {**(metrics or {}), **diagnostics(cfg, policy, te.u)}
    write_json(Path(out) / METRICS_FILE, metrics)
    return metrics


FINE_FACTOR = 10
"""How much finer the step of the discretisation check is (see :func:`_fine_step_check`)."""
FINE_ICS = 32
"""How many held-out initial conditions the discretisation check uses (it is 10x longer)."""


def _fine_step_check(cfg: TrainConfig, problem: Problem, policy: nn.Module) -> dict:
    """Held-out ``r(T)`` and ``r(hold_factor T)`` when the trained loop runs with a 10x finer step.

    The controller was trained in a sampled-data loop with step ``dt``; a controller that works
    only because of its discretisation (e.g. a period-2 oscillation of the forward-Euler step that
    the Euler plant turns into a contraction) loses its performance when the same parameters run
    at ``dt / 10`` (forward Euler for the plant and the controller, the first ``FINE_ICS``
    held-out conditions). The GRU is discrete-time: it is not checked (NaN).
    """
    from .rollout import is_discrete_time

    if is_discrete_time(policy) or not cfg.fine_check:
        return {"r_final_test_mean_fine": math.nan, "r_hold_test_mean_fine": math.nan}
    fine = dataclasses.replace(cfg, dt=cfg.dt / FINE_FACTOR, integrator="euler")
    fine.controller_step = "euler" if cfg.controller_step == "rk4" else cfg.controller_step
    n = cfg.n_steps * FINE_FACTOR
    theta0, x0 = problem.test_theta0[:FINE_ICS], problem.test_x0[:FINE_ICS]
    ro = rollout(fine, problem, policy, theta0, x0, n_steps=n * cfg.hold_factor, record=True)
    z = ro.x if cfg.cost_on == "frequencies" else ro.theta
    return {
        "r_final_test_mean_fine": float(order_parameter(z[n]).mean()),
        "r_hold_test_mean_fine": float(order_parameter(z[-1]).mean()),
        "fine_step_dt": fine.dt,
    }


def reevaluate(out: str | os.PathLike) -> dict:
    """Recompute the evaluation of a finished run (keeping its training record) and rewrite it."""
    cfg, problem, policy, metrics = load_run(out)
    keep = {
        k: metrics[k]
        for k in ("train_seconds", "epochs", "initial_loss", "last_epoch_loss", "losses")
        if metrics and k in metrics
    }
    new = {**(metrics or {}), **evaluate(cfg, problem, policy), **keep}
    write_json(Path(out) / METRICS_FILE, new)
    return new


def load_run(out: str | os.PathLike) -> tuple[TrainConfig, Problem, nn.Module, dict | None]:
    """Load a finished (or checkpointed) run: its config, problem, policy and metrics."""
    out = Path(out)
    cfg = config_from_dict(json.loads((out / CONFIG_FILE).read_text()))
    problem = build_problem(cfg)
    policy = make_policy(cfg, problem.graph)
    ckpt = torch.load(out / CHECKPOINT_FILE, map_location=cfg.device, weights_only=False)
    policy.load_state_dict(ckpt["model"])
    metrics_path = out / METRICS_FILE
    metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else None
    return cfg, problem, policy, metrics

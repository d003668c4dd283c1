r"""Multi-agent PPO (MAPPO and IPPO) through TorchRL, on the same problem as the direct trainer.

Reads top to bottom: :class:`~train.config.RLConfig` (typed settings; ``cfg.env`` is the problem)
-> :func:`make_env` (the plain :class:`~kuramoto_env.torchrl.KuramotoTorchEnv` of
:func:`train.config.run_env_config`, with an :class:`~torchrl.envs.InitTracker` and the policy's
state primer) -> :func:`make_actor` / :func:`make_critic` -> :class:`PPO` (TorchRL's stock
:class:`~torchrl.objectives.ClipPPOLoss` with GAE over minibatches of whole trajectories) ->
:func:`train_rl` (the :class:`~torchrl.collectors.Collector` loop, checkpoints, resume) ->
:func:`train.direct.evaluate` (the direct trainer's held-out evaluation, deterministic policy).

**The problem.** The env is the one every front-end builds from ``cfg.env`` with ``omega_seed``
fixed to the run's seed: the same graph, ``omega`` and ``K`` as a direct run of the same preset and
seed, fresh initial conditions from the same law at every reset. Both trainers are evaluated on the
same held-out set.

**Reward.** The env's per-agent rewards (``env.reward_mode``): ``"local"`` (the default) gives agent
``i`` minus its share of the stage cost of eq. (opt_prob), ``-(sum_j P_ij sin^2(z_j - z_i) + beta
u_i^2)``; ``"global"`` gives every agent ``-l``. Rewards are scaled by ``reward_scale`` (default
``1 / max_steps``, so a return is a time average like the cost ``J``). Done flags are at the env's
root with shape ``(B, 1)``; they are expanded to the agents' ``(B, N, 1)`` for GAE.

**Algorithms.** Both share one actor and a critic built on :class:`torchrl.modules.MultiAgentMLP`
on the agents' observations: ``mappo``, a centralised critic (:class:`CentralisedValue`); ``ippo``,
per-agent critics on each agent's own observation (weights shared unless ``share_critic=False``).

**Actors.** Every policy of :func:`train.direct.make_policy` is wrapped in
:class:`ph_policy.torchrl.PHPolicy` and :func:`ph_policy.torchrl.make_probabilistic_actor`, the
public path a user takes: a Normal whose mean is the policy's plant gain ``-u`` and whose scale is a
learned per-agent ``exp(log_std)``. The controller state (the GRU's hidden state) is carried by the
env and reset by its resets. In the loss, :class:`~ph_policy.torchrl.PHPolicy` runs in TorchRL's
recurrent mode: it recomputes the states over each trajectory with the current parameters, so the
gradient reaches the parameters that act only through the state (the pH controller's ``J`` and
``Lambda``), as backpropagation through time does in the direct trainer.

**Frames.** A frame is one step of one network (all its ``N`` agents), TorchRL's count. Each
collected batch is ``num_envs`` whole episodes (``num_envs * max_steps`` frames).

**Randomness.** Nothing reads the caller's global RNG: the trainer runs inside
:func:`torch.random.fork_rng`. Batch ``k`` seeds the env's generator (its initial conditions),
the minibatch sampler and the exploration noise from ``(seed, k)``, so a resumed run ends with the
same parameters as an uninterrupted one.

Output folder (:mod:`train.runio`): ``config.json``, ``env.json``, ``policy.pt``, ``checkpoint.pt``
(written atomically every ``checkpoint_every`` batches and at the end) and ``metrics.json``
(:func:`train.direct.evaluate`'s fields, ``train_seconds``, ``epochs`` = PPO iterations, ``frames``,
the learning curve and the losses).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import Tensor, nn

import ph_policy
from kuramoto_env.torchrl import KuramotoTorchEnv

from . import runio
from .config import RLConfig, run_env_config
from .direct import (
    _solver_record,
    _warn_failed_solves,
    build_problem,
    evaluate,
    make_policy,
    rollout,
)
from .logs import make_logger
from .runio import (
    METRICS_FILE,
    POLICY_FILE,
    Interrupted,
    deferred_interrupt,
    finished_run,
    save_checkpoint,
    start_run,
    write_json,
)

__all__ = [
    "RESUMABLE_FIELDS",
    "make_env",
    "make_actor",
    "make_critic",
    "CentralisedValue",
    "PPO",
    "train_rl",
    "build",
    "load_config",
]

RESUMABLE_FIELDS = ("frames", "threads", "log_every", "checkpoint_every", "logger")
"""Settings that ``--resume`` may change: batch ``k`` does not depend on them (``frames`` extends
or shortens the run)."""


def _batch_seed(seed: int, batch: int, stream: int) -> int:
    """A 63-bit seed for random stream ``stream`` of batch ``batch`` of a run seeded ``seed``."""
    state = np.random.SeedSequence([seed, batch, stream]).generate_state(2, dtype=np.uint32)
    return int(state[0]) << 31 ^ int(state[1])


# --------------------------------------------------------------------------- env
def make_env(cfg: RLConfig, module=None, num_envs: int | None = None):
    """The training env: ``KuramotoTorchEnv(run_env_config(cfg))`` + ``InitTracker`` (+ primer)."""
    from torchrl.envs import InitTracker, TransformedEnv

    base = KuramotoTorchEnv(cfg.num_envs if num_envs is None else num_envs, run_env_config(cfg))
    env = TransformedEnv(base, InitTracker())
    if module is not None:
        env.append_transform(module.make_tensordict_primer(base))
    return env


# --------------------------------------------------------------------------- models
def make_actor(policy: nn.Module, dt: float, init_log_std: float = 0.0, method: str = "euler"):
    """``(module, actor)``: the :class:`~ph_policy.torchrl.PHPolicy` of ``policy`` and its actor.

    The actor's Normal mean is the deterministic plant gain ``-u`` of ``policy``; its scale is
    learned (:func:`ph_policy.torchrl.make_probabilistic_actor`).
    """
    from ph_policy.torchrl import PHPolicy, make_probabilistic_actor

    module = PHPolicy(policy, dt=dt, method=method)
    return module, make_probabilistic_actor(module, init_log_std=init_log_std)


class CentralisedValue(nn.Module):
    """MAPPO's critic: one centralised :class:`~torchrl.modules.MultiAgentMLP` with a head per agent.

    ``MultiAgentMLP(centralized=True, share_params=True)`` maps all ``N`` observations to one
    output vector, the same for every agent; with ``N`` outputs, agent ``i`` takes the ``i``-th
    (the diagonal), so each agent gets its own value of the whole network's observation (what its
    local reward needs) at the cost of one network evaluation per env step.
    ``(*B, N, obs_dim) -> (*B, N, 1)``.
    """

    def __init__(self, net: nn.Module, n_agents: int):
        super().__init__()
        self.net, self.n_agents = net, n_agents

    def forward(self, obs: Tensor) -> Tensor:
        """Values ``(*B, N, 1)``."""
        out = self.net(obs)  # (*B, N, N): row i = the shared output, seen by agent i
        return out.diagonal(dim1=-2, dim2=-1).unsqueeze(-1)


def make_critic(
    obs_dim: int,
    n_agents: int,
    centralised: bool,
    hidden: int = 64,
    depth: int = 2,
    share: bool = True,
    group: str = "agents",
    seed: int = 0,
    device=None,
    dtype=torch.float32,
) -> TensorDictModule:
    """The value network: a :class:`torchrl.modules.MultiAgentMLP` on the agents' observations.

    ``centralised=True`` (MAPPO): agent ``i``'s value is a function of all ``N`` observations
    (:class:`CentralisedValue`); ``False`` (IPPO): of its own observation (one network shared by
    all agents, or one each with ``share=False``). Parameters are drawn from a generator seeded
    ``seed`` (not the global RNG).
    """
    from torchrl.modules import MultiAgentMLP

    from ph_policy.baselines import seeded_reinit

    net = MultiAgentMLP(
        n_agent_inputs=obs_dim,
        n_agent_outputs=n_agents if centralised else 1,
        n_agents=n_agents,
        centralized=centralised,
        share_params=True if centralised else share,
        depth=depth,
        num_cells=hidden,
        activation_class=nn.Tanh,
        device=device,
    ).to(dtype=dtype)
    seeded_reinit(net, torch.Generator().manual_seed(int(seed)))
    module = CentralisedValue(net, n_agents) if centralised else net
    return TensorDictModule(
        module, in_keys=[(group, "observation")], out_keys=[(group, "state_value")]
    )


# --------------------------------------------------------------------------- PPO
class PPO:
    """Stock clipped PPO with GAE over multi-agent TorchRL batches (shared by MAPPO and IPPO).

    Args:
        actor: the ProbabilisticActor of :func:`make_actor`.
        critic: the value module (``("agents", "state_value")``).
        cfg: the PPO settings of an :class:`RLConfig`.
        reward_scale: rewards are multiplied by this before GAE.
    """

    def __init__(self, actor, critic, cfg: RLConfig, reward_scale: float = 1.0):
        from torchrl.objectives import ClipPPOLoss, ValueEstimators

        self.cfg = cfg
        self.reward_scale = float(reward_scale)
        self.loss = ClipPPOLoss(
            actor_network=actor,
            critic_network=critic,
            clip_epsilon=cfg.clip_epsilon,
            entropy_coeff=cfg.entropy_coef,
            critic_coeff=cfg.critic_coef,
            loss_critic_type="smooth_l1",
            normalize_advantage=True,
        )
        self.loss.set_keys(
            reward=("agents", "reward"),
            action=("agents", "action"),
            sample_log_prob=("agents", "action_log_prob"),
            value=("agents", "state_value"),
            done=("agents", "done"),
            terminated=("agents", "terminated"),
        )
        self.loss.make_value_estimator(ValueEstimators.GAE, gamma=cfg.gamma, lmbda=cfg.lmbda)
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=cfg.lr)

    def prepare(self, data: TensorDictBase) -> TensorDictBase:
        """Shape a collected batch ``[B, T]`` for the loss: scaled rewards, agents' done flags, GAE."""
        if data.batch_dims == 1:
            data = data.unsqueeze(0)
        reward = data.get(("next", "agents", "reward"))
        if self.reward_scale != 1.0:
            data.set(("next", "agents", "reward"), reward * self.reward_scale)
        for key in ("done", "terminated"):
            flag = data.get(("next", key))
            data.set(("next", "agents", key), flag.unsqueeze(-1).expand(reward.shape))
        with torch.no_grad():
            self.loss.value_estimator(
                data,
                params=self.loss.critic_network_params,
                target_params=self.loss.target_critic_network_params,
            )
        return data

    def update(self, data: TensorDictBase, generator: torch.Generator) -> dict:
        """``ppo_epochs`` passes over ``data`` (prepared) in minibatches of whole trajectories.

        The loss runs in TorchRL's recurrent mode, in which a stateful policy recomputes its states
        over each trajectory. Returns the mean losses of the last pass.
        """
        from torchrl.data import LazyTensorStorage, ReplayBuffer
        from torchrl.data.replay_buffers import SamplerWithoutReplacement
        from torchrl.modules import set_recurrent_mode

        n_traj = data.batch_size[0]
        mb = min(self.cfg.minibatch_envs, n_traj)
        buffer = ReplayBuffer(
            storage=LazyTensorStorage(n_traj, device=data.device or "cpu"),
            sampler=SamplerWithoutReplacement(),
            batch_size=mb,
            generator=generator,
        )
        with _quiet_torchrl():  # the storage logs its initialisation at INFO level, every batch
            buffer.extend(data)
        params = [p for group in self.optimizer.param_groups for p in group["params"]]
        sums: dict[str, float] = {}
        for _ in range(self.cfg.ppo_epochs):
            sums = {}
            for _ in range(n_traj // mb):
                sub = buffer.sample()
                with warnings.catch_warnings(), set_recurrent_mode(True):
                    # advantages are normalised over all agents on purpose (one team, one reward)
                    warnings.filterwarnings("ignore", message="You requested advantage normal")
                    out = self.loss(sub)
                loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(params, self.cfg.max_grad_norm)
                self.optimizer.step()
                for k in ("loss_objective", "loss_critic", "loss_entropy"):
                    sums[k] = sums.get(k, 0.0) + float(out[k].detach())
                sums["loss"] = sums.get("loss", 0.0) + float(loss.detach())
        n = max(1, n_traj // mb)
        return {k: v / n for k, v in sums.items()}


# --------------------------------------------------------------------------- training
def resolved_reward_scale(cfg: RLConfig) -> float:
    """``reward_scale``, with 0 resolved to ``1 / max_steps``."""
    return cfg.reward_scale or 1.0 / cfg.n_steps


def frames_per_batch(cfg: RLConfig) -> int:
    """Frames of one collected batch: ``num_envs`` whole episodes."""
    return cfg.num_envs * cfg.n_steps


def n_batches(cfg: RLConfig) -> int:
    """PPO iterations of the run (``frames`` rounded up to whole batches)."""
    return math.ceil(cfg.frames / frames_per_batch(cfg))


def load_config(out: str | os.PathLike) -> RLConfig:
    """The :class:`RLConfig` of the RL run in ``out`` (a clear error naming a bad file)."""
    return runio.load_config(out, RLConfig)


def train_rl(
    cfg: RLConfig,
    out: str | os.PathLike | None = None,
    resume: bool = False,
    progress: bool = True,
) -> tuple[nn.Module, dict]:
    """Train ``cfg.policy`` by ``cfg.algo``; return the trained (deterministic) policy and metrics.

    With ``out``, writes the run folder (module docstring; every check first); ``resume`` continues
    the run found in ``out`` and ends with the same parameters as an uninterrupted run.
    """
    if not isinstance(cfg, RLConfig):
        raise TypeError(f"expected an RLConfig, got {type(cfg).__name__}")
    out_path = Path(out) if out is not None else None
    ckpt = start_run(out_path, cfg, resume, RESUMABLE_FIELDS)
    done = finished_run(out_path, ckpt, n_batches(cfg), "batch", "--frames")
    if done is not None:
        return done
    if cfg.frames % frames_per_batch(cfg):
        print(
            f"--frames {cfg.frames} rounded up to whole batches: {n_batches(cfg) * frames_per_batch(cfg)} "
            f"({n_batches(cfg)} batches of {cfg.num_envs} episodes x {cfg.n_steps} steps)",
            file=sys.stderr,
        )
    old_threads = torch.get_num_threads()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    devices = [cfg.env.device] if torch.device(cfg.env.device).type == "cuda" else []
    try:
        with torch.random.fork_rng(devices=devices):
            return _train_rl(cfg, out_path, ckpt, progress)
    finally:
        torch.set_num_threads(old_threads)


def build(cfg: RLConfig):
    """``(task_data, policy, actor, env, ppo)`` of a run: everything :func:`train_rl` trains with.

    The problem and the policy are the direct trainer's (:func:`train.direct.build_problem` and
    :func:`train.direct.make_policy` of :meth:`RLConfig.direct_config`), the env the plain
    :func:`make_env` with the policy's primer, the critic :func:`make_critic` (seeded ``seed + 1``).
    """
    tcfg = cfg.direct_config()
    task_data = build_problem(tcfg)
    policy = make_policy(tcfg, task_data.comm_graph)
    module, actor = make_actor(policy, cfg.env.dt, cfg.init_log_std, method=cfg.controller_step)
    env = make_env(cfg, module)
    critic = make_critic(
        env.base_env.network.obs_dim,
        cfg.env.n_agents,
        centralised=cfg.algo == "mappo",
        hidden=cfg.critic_hidden,
        depth=cfg.critic_depth,
        share=cfg.share_critic,
        seed=cfg.seed + 1,
        device=cfg.env.device,
        dtype=cfg.env.torch_dtype,
    )
    return task_data, policy, actor, env, PPO(actor, critic, cfg, resolved_reward_scale(cfg))


def _train_rl(cfg: RLConfig, out_path: Path | None, ckpt: dict | None, progress: bool):
    from tensordict.nn import InteractionType, set_interaction_type
    from torchrl.collectors import Collector
    from tqdm.auto import tqdm

    tcfg = cfg.direct_config()
    task_data, policy, actor, env, ppo = build(cfg)
    fpb, total = frames_per_batch(cfg), n_batches(cfg)
    start, seconds = 0, 0.0
    history: dict[str, list] = {"loss": [], "loss_objective": [], "loss_critic": []}
    history.update(loss_entropy=[], train_cost=[], train_r_final=[], scale=[])
    curve: dict[str, list] = {"frames": [], "r_final_test_mean": [], "r_final_test_min": []}
    if ckpt is not None:
        ppo.loss.load_state_dict(ckpt["loss_module"])
        ppo.optimizer.load_state_dict(ckpt["optimizer"])
        start, seconds = ckpt["epoch"], ckpt["train_seconds"]
        history, curve = ckpt["history"], ckpt["curve"]
        if start > total:
            raise ValueError(
                f"--resume: the checkpoint is at {start * fpb} frames, past --frames "
                f"{cfg.frames} ({total} batches); a run cannot be shortened"
            )

    def curve_point(batch: int) -> None:
        k = min(cfg.curve_ics, len(task_data.test))
        with torch.no_grad():
            ro = rollout(tcfg, task_data, policy, task_data.test.head(k))
        curve["frames"].append(batch * fpb)
        curve["r_final_test_mean"].append(float(ro.r_final.mean()))
        curve["r_final_test_min"].append(float(ro.r_final.min()))
        if log is not None:
            log.log_scalar("curve_r_final_test_mean", curve["r_final_test_mean"][-1], step=batch)

    def checkpoint(batch: int) -> None:
        if out_path is None:
            return
        state = {
            "model": policy.state_dict(),
            "loss_module": ppo.loss.state_dict(),
            "optimizer": ppo.optimizer.state_dict(),
            "epoch": batch,
            "frames": batch * fpb,
            "history": history,
            "curve": curve,
            "train_seconds": seconds + time.perf_counter() - t0,
        }
        save_checkpoint(out_path, state)
        ph_policy.save_policy(policy, out_path / POLICY_FILE)

    log = make_logger(cfg.logger, out_path)
    if start == 0 and not curve["frames"]:
        curve_point(0)
    with warnings.catch_warnings():
        # the collector warns that the policy is a plain module of several outputs; it is meant
        warnings.simplefilter("ignore", UserWarning)
        collector = Collector(
            env,
            actor,
            frames_per_batch=fpb,
            total_frames=-1,
            reset_at_each_iter=True,
            device=cfg.env.device,
        )
    stream = iter(collector)
    stack = contextlib.ExitStack()
    bar = tqdm(
        range(start, total),
        initial=start,
        total=total,
        disable=not progress,
        desc=f"{cfg.algo} {cfg.policy} {cfg.env.topology}",
        dynamic_ncols=True,
    )
    t0 = time.perf_counter()
    try:
        interrupt = stack.enter_context(deferred_interrupt())
        for batch in bar:
            # everything random in batch k comes from (seed, k): exact resumption at any batch
            env.base_env.set_seed(_batch_seed(cfg.seed, batch, 0))
            torch.manual_seed(_batch_seed(cfg.seed, batch, 1))
            minibatch_gen = torch.Generator().manual_seed(_batch_seed(cfg.seed, batch, 2))
            with set_interaction_type(InteractionType.RANDOM):
                data = next(stream)
            # the direct trainer's cost J of the stochastic policy: team reward averaged over time
            reward = data.get(("next", "agents", "reward"))
            history["train_cost"].append(float(-reward.sum(-2).mean() / cfg.env.n_agents))
            data = ppo.prepare(data)
            losses = ppo.update(data, minibatch_gen)
            collector.update_policy_weights_()
            for k, v in losses.items():
                history[k].append(v)
            history["train_r_final"].append(float(_r_final(env, data).mean()))
            history["scale"].append(float(_log_std(actor).exp().mean()))
            if log is not None:
                for k in history:
                    log.log_scalar(k, history[k][-1], step=batch + 1)
            if (batch + 1) % cfg.eval_every == 0 or batch + 1 == total:
                curve_point(batch + 1)
            if progress and (batch % cfg.log_every == 0 or batch + 1 == total):
                bar.set_postfix(
                    r_test=f"{curve['r_final_test_mean'][-1]:.4f}",
                    r_train=f"{history['train_r_final'][-1]:.4f}",
                    cost=f"{history['train_cost'][-1]:.3g}",
                )
            if interrupt["stop"] and batch + 1 < total:
                checkpoint(batch + 1)
                where = f"; checkpoint in {out_path}" if out_path is not None else ""
                raise Interrupted(f"interrupted after batch {batch + 1} of {total}{where}")
            if (batch + 1) % cfg.checkpoint_every == 0 and batch + 1 < total:
                checkpoint(batch + 1)
    finally:
        stack.close()
        bar.close()
        collector.shutdown()
    if start < total or ckpt is None:
        checkpoint(total)
    seconds += time.perf_counter() - t0
    solves = _solver_record(policy)  # collection's and learning-curve evaluations' solves
    metrics = evaluate(tcfg, task_data, policy, progress=progress)
    for key in _DIRECT_TRAINING_ONLY:  # RL has no fixed training set
        metrics.pop(key, None)
    metrics.update({f"training_{k}": v for k, v in solves.items()})
    _warn_failed_solves(solves)
    metrics.update(
        train_seconds=seconds,
        epochs=total,
        frames=total * fpb,
        frames_per_batch=fpb,
        algo=cfg.algo,
        policy=cfg.policy,
        curve=curve,
        history=history,
        final_losses={k: history[k][-1] if history[k] else math.nan for k in _LOSS_KEYS},
    )
    if out_path is not None:
        write_json(out_path / METRICS_FILE, metrics)
    return policy, metrics


_LOSS_KEYS = ("loss", "loss_objective", "loss_critic", "loss_entropy")
_DIRECT_TRAINING_ONLY = (
    "final_loss",
    "r_final_train",
    "r_final_train_mean",
    "control_energy_train",
)
"""Metrics of :func:`train.direct.evaluate` on the direct trainer's fixed training set."""


@contextlib.contextmanager
def _quiet_torchrl():
    """Raise torchrl's logger to WARNING for the duration (restored after)."""
    log = logging.getLogger("torchrl")
    level = log.level
    log.setLevel(logging.WARNING)
    try:
        yield
    finally:
        log.setLevel(level)


def _r_final(env, data: TensorDictBase) -> Tensor:
    """``r`` at the last step of each collected trajectory (stochastic policy), ``(B,)``."""
    state = data.get(("next", "state"))[:, -1]
    n = env.base_env.n_agents
    on = env.base_env.config.cost_on
    return env.base_env.network.order_parameter(
        state[..., n:] if on == "frequency" else state[..., :n]
    )


def _log_std(actor) -> Tensor:
    return next(m for m in actor.modules() if hasattr(m, "log_std")).log_std.detach()

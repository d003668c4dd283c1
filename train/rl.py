r"""Multi-agent PPO (MAPPO and IPPO) through TorchRL, on the same problem as the direct trainer.

Reads top to bottom: :class:`RLConfig` (typed settings) -> :func:`make_env` (the batched
:class:`~kuramoto_env.torchrl.KuramotoTorchEnv` with the direct trainer's graph, ``omega``, ``K``
and initial-condition law) -> :func:`make_actor` / :func:`make_critic` -> :class:`PPO` (TorchRL's
:class:`~torchrl.objectives.ClipPPOLoss` with GAE, a replay buffer over each collected batch) ->
:func:`train_rl` (the :class:`~torchrl.collectors.Collector` loop, checkpoints, ``--resume``) ->
:func:`train.direct.evaluate` (the direct trainer's held-out evaluation, deterministic policy).

**The problem.** ``preset`` names a :class:`~train.config.TrainConfig` preset of the direct trainer
(``benchmark`` by default); :func:`train_config` turns the RL settings into that config and
:func:`train.direct.build_problem` gives the graph, ``omega``, ``K = coupling_ratio K_c`` and the
held-out set. The env is configured from the same problem: same coupling graph (= communication
graph), same ``omega`` and ``K / N`` in every one of its ``num_envs`` networks, same plant, step and
episode length ``T``, and initial conditions drawn at every reset from the direct trainer's law
(:func:`train.direct.sample_initial_conditions`; e.g. ``theta(0) ~ U(-pi/4, pi/4)``, ``x(0) ~
N(0, 0.5^2)`` in ``benchmark``). RL sees fresh initial conditions in every episode, the direct
trainer a fixed set of ``n_train``; both are evaluated on the same held-out set.

**Reward.** The env's per-agent rewards (``KuramotoConfig.reward_mode``): ``"local"`` (the
default) gives agent ``i`` minus its share of the stage cost of eq. (opt_prob),
``-(sum_j P_ij sin^2(z_j - z_i) + beta u_i^2)``; ``"global"`` gives every agent ``-l`` with
``l = (1/N) [sum_ij P_ij sin^2(z_j - z_i) + beta |u|^2]``. Summed over the agents both are
``-N l``, ``N`` times the direct trainer's stage cost; local rewards are the default because with
the global one the effect of one agent's exploration on the team's return is lost among the other
agents' (``docs/rl.md``). Rewards are scaled by
``reward_scale`` (default ``dt / T``, so a return is a time average like the cost ``J``). Done flags
are at the env's root with shape ``(B, 1)`` (one network, one episode); they are expanded to the
agents' ``(B, N, 1)`` for GAE.

**Algorithms.** Both share one actor and a critic built on :class:`torchrl.modules.MultiAgentMLP`
on the agents' observations: ``mappo``, a centralised critic (``centralized=True``: every agent's
value is a function of the whole network's observation, :class:`CentralisedValue`); ``ippo``,
per-agent critics on each agent's own observation (``centralized=False``; weights shared unless
``share_critic=False``).

**Actors.** Every policy of :func:`train.direct.make_policy` (``ph`` = eq. Controller, ``mlp`` =
the centralised MLP, ``distributed_mlp``, ``gru``) is wrapped in :class:`ph_policy.torchrl.PHPolicy`
and :func:`ph_policy.torchrl.make_probabilistic_actor`: a Normal whose mean is exactly the policy's
plant gain ``-u`` (the negative feedback of :func:`ph_policy.plant_gain`) and whose scale is a
learned per-agent ``exp(log_std)``. The controller state ``xi`` (the GRU's hidden state) is carried
by the env (``("agents", "ph_state")``) and reset to zero by its resets (an
:class:`~torchrl.envs.InitTracker` and the policy's primer). PPO minibatches are whole trajectories;
for a stateful policy the states are recomputed with the current parameters from the recorded
observations before the loss (the controller's dynamics do not depend on the exploration noise), so
the gradient reaches the parameters that act only through the state (the pH controller's ``J`` and
``Lambda``), as backpropagation through time does in the direct trainer.

**Frames.** A frame is one step of one network (all its ``N`` agents), TorchRL's count. Each
collected batch is ``num_envs`` whole episodes (``num_envs * T / dt`` frames).

**Randomness.** Nothing reads the caller's global RNG: the trainer runs inside
:func:`torch.random.fork_rng`. Batch ``k`` seeds its own initial-condition generator, minibatch
generator and exploration noise from ``(seed, k)``, so a resumed run ends with the same parameters
as an uninterrupted one (the checkpoint holds the models, the optimizer and ``k``).

Output folder (shared code of :mod:`train.runio`): ``config.json`` (the :class:`RLConfig`),
``problem.json`` (the direct config of the problem and policy, :func:`train_config`),
``checkpoint.pt`` (written atomically every ``checkpoint_every`` batches and at the end; its
``"model"`` entry is the policy's ``state_dict``, as in the direct trainer) and ``metrics.json``
(:func:`train.direct.evaluate`'s fields, ``train_seconds``, ``epochs`` = PPO iterations, ``frames``,
the learning curve and the losses).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import Tensor, nn

from kuramoto_env.config import KuramotoConfig
from kuramoto_env.torchrl import KuramotoTorchEnv

from .config import TrainConfig
from .direct import (
    Problem,
    build_problem,
    evaluate,
    make_policy,
    rollout,
    sample_initial_conditions,
)
from .rl_config import (
    ALGOS,
    RESUMABLE_FIELDS,
    RL_POLICIES,
    RLConfig,
    add_rl_arguments,
    rl_config_from_args,
    rl_config_from_dict,
    train_config,
    validate_rl,
)
from .runio import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    METRICS_FILE,
    prepare_out,
    save_checkpoint,
    write_json,
)

__all__ = [
    "ALGOS",
    "RL_POLICIES",
    "RLConfig",
    "validate_rl",
    "rl_config_from_dict",
    "train_config",
    "PresetKuramotoEnv",
    "make_env",
    "make_actor",
    "make_critic",
    "CentralisedValue",
    "PPO",
    "train_rl",
    "load_rl_run",
    "PROBLEM_FILE",
    "add_rl_arguments",
    "rl_config_from_args",
]


PROBLEM_FILE = "problem.json"
"""A run's direct-trainer config (:func:`train_config`): the problem and policy it was made on."""


# --------------------------------------------------------------------------- env
def _batch_seed(seed: int, batch: int, stream: int) -> int:
    """A 63-bit seed for random stream ``stream`` of batch ``batch`` of a run seeded ``seed``."""
    state = np.random.SeedSequence([seed, batch, stream]).generate_state(2, dtype=np.uint32)
    return int(state[0]) << 31 ^ int(state[1])


class PresetKuramotoEnv(KuramotoTorchEnv):
    """:class:`KuramotoTorchEnv` on a direct-trainer :class:`~train.direct.Problem`.

    Every one of the ``num_envs`` networks has the problem's graph, ``omega`` and ``K / N``; resets
    (full or partial) draw initial conditions with :func:`train.direct.sample_initial_conditions`
    (the direct trainer's law, which ``KuramotoConfig`` cannot express: e.g. uniform phases) from
    :attr:`ic_generator`. Everything else (physics, reward, observation, episode end) is the base
    class's.

    Args:
        tcfg: the direct trainer's config of the problem.
        problem: :func:`train.direct.build_problem` of ``tcfg``.
        num_envs: ``B``.
        reward_mode: ``"global"`` or ``"local"`` (see :class:`~kuramoto_env.KuramotoConfig`).
        action_bound: gains are clipped to ``[-action_bound, action_bound]``.
        seed: seed of the base env's own generator (unused draws) and of :attr:`ic_generator`.
    """

    def __init__(
        self,
        tcfg: TrainConfig,
        problem: Problem,
        num_envs: int,
        reward_mode: str = "global",
        action_bound: float = 1000.0,
        seed: int = 0,
    ):
        self._tcfg, self._problem = tcfg, problem
        config = KuramotoConfig(
            n_agents=tcfg.n_agents,
            topology=tcfg.topology,
            graph_seed=tcfg.graph_seed,
            plant=tcfg.plant,
            integrator=tcfg.integrator,
            dt=tcfg.dt,
            max_steps=tcfg.n_steps,
            coupling=problem.coupling * tcfg.n_agents,
            omega_std=tcfg.omega_std,
            x_std=tcfg.x0_std,
            cost_on="frequency" if tcfg.cost_on == "frequencies" else "phase",
            beta=tcfg.beta,
            reward_mode=reward_mode,
            action_low=-action_bound,
            action_high=action_bound,
            seed=seed,
            dtype=tcfg.dtype,
            device=tcfg.device,
        )
        self.ic_generator = torch.Generator().manual_seed(seed)
        super().__init__(num_envs, config)

    def _set_seed(self, seed: int | None) -> None:
        super()._set_seed(seed)
        # the problem's constants, whatever the seed (the base class draws its own omega)
        b = self.num_envs
        self.omega = self._problem.omega.to(self.device).expand(b, -1).clone()
        self.coupling = torch.full(
            (b, 1), self._problem.coupling, dtype=self.network.dtype, device=self.device
        )

    def _reset(self, tensordict: TensorDictBase | None, **kwargs: Any) -> TensorDictBase:
        out = super()._reset(tensordict, **kwargs)
        if kwargs.get("set_state"):
            return out
        n = self.n_agents
        theta, x = sample_initial_conditions(
            self._tcfg, self.num_envs, self.ic_generator, self._problem.omega
        )
        fresh = torch.cat([theta, x], dim=-1).to(self.device)
        reset = None if tensordict is None else tensordict.get("_reset", None)
        state = fresh if reset is None else torch.where(reset.reshape(-1, 1), fresh, out["state"])
        out.set("state", state)
        out.set(("agents", "observation"), self.network.observe(state[..., :n], state[..., n:]))
        return out


def make_env(cfg: RLConfig, tcfg: TrainConfig, problem: Problem, module=None, num_envs=None):
    """The training env: :class:`PresetKuramotoEnv` + ``InitTracker`` (+ ``module``'s state)."""
    from torchrl.envs import InitTracker, TransformedEnv

    base = PresetKuramotoEnv(
        tcfg,
        problem,
        cfg.num_envs if num_envs is None else num_envs,
        reward_mode=cfg.reward_mode,
        action_bound=cfg.action_bound,
        seed=cfg.seed,
    )
    env = TransformedEnv(base, InitTracker())
    if module is not None:
        env.append_transform(module.make_tensordict_primer(base))
    return env


# --------------------------------------------------------------------------- models
def make_actor(
    policy: nn.Module,
    dt: float,
    init_log_std: float = 0.0,
    group: str = "agents",
    method: str = "euler",
):
    """``(module, actor)``: the :class:`PHPolicy` of ``policy`` and its ProbabilisticActor.

    The actor's Normal mean ``(group, "loc")`` is the deterministic plant gain ``-u`` of
    ``policy`` (exactly :func:`ph_policy.plant_gain` of its output); its scale is learned.
    """
    from ph_policy.torchrl import PHPolicy, make_probabilistic_actor

    module = PHPolicy(
        policy,
        dt=dt,
        method=method,
        observation_key=(group, "observation"),
        state_key=(group, "ph_state"),
        action_key=(group, "action"),
        output_key=(group, "ph_output"),
    )
    actor = make_probabilistic_actor(
        module, init_log_std=init_log_std, log_prob_key=(group, "action_log_prob")
    )
    return module, actor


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

    from ph_policy.baselines import _seeded_reinit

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
    _seeded_reinit(net, torch.Generator().manual_seed(int(seed)))
    module = CentralisedValue(net, n_agents) if centralised else net
    return TensorDictModule(
        module, in_keys=[(group, "observation")], out_keys=[(group, "state_value")]
    )


# --------------------------------------------------------------------------- PPO
class PPO:
    """Clipped PPO with GAE over multi-agent TorchRL batches (shared by MAPPO and IPPO).

    Args:
        module: the :class:`~ph_policy.torchrl.PHPolicy` inside ``actor`` (its state is recomputed
            for the loss when the policy has one).
        actor: its ProbabilisticActor.
        critic: the value module (``(group, "state_value")``).
        cfg: the PPO settings of an :class:`RLConfig`.
        group: the agents' group in the env's tensordicts.
    """

    def __init__(
        self,
        module,
        actor,
        critic,
        cfg: RLConfig,
        group: str = "agents",
        reward_scale: float = 1.0,
    ):
        from torchrl.objectives import ClipPPOLoss, ValueEstimators

        self.module, self.group, self.cfg = module, group, cfg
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
            reward=(group, "reward"),
            action=(group, "action"),
            sample_log_prob=(group, "action_log_prob"),
            value=(group, "state_value"),
            done=(group, "done"),
            terminated=(group, "terminated"),
        )
        self.loss.make_value_estimator(ValueEstimators.GAE, gamma=cfg.gamma, lmbda=cfg.lmbda)
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=cfg.lr)
        self.stateful = getattr(module.policy, "state_dim", 0) > 0

    def prepare(self, data: TensorDictBase) -> TensorDictBase:
        """Shape a collected batch ``[B, T]`` (``[T]`` for an unbatched env) for the loss.

        The rewards are multiplied by ``reward_scale``, the root done flags ``(B, T, 1)`` are
        expanded to the agents' ``(B, T, N, 1)`` (the reward's shape) and GAE writes the advantages
        and value targets.
        """
        if data.batch_dims == 1:
            data = data.unsqueeze(0)
        g = self.group
        reward = data.get(("next", g, "reward"))
        if self.reward_scale != 1.0:
            data.set(("next", g, "reward"), reward * self.reward_scale)
        shape = reward.shape
        for key in ("done", "terminated"):
            flag = data.get(("next", key))
            data.set(("next", g, key), flag.unsqueeze(-1).expand(shape))
        with torch.no_grad():
            self.loss.value_estimator(
                data,
                params=self.loss.critic_network_params,
                target_params=self.loss.target_critic_network_params,
            )
        return data

    def recompute_states(self, sub: TensorDictBase) -> None:
        """Re-run a stateful policy over each trajectory of ``sub`` ``[b, T]``, current parameters.

        From the recorded state at ``t = 0``, reset to the initial state where ``is_init``; the
        recomputed states carry the gradient to the parameters of the state's dynamics.
        """
        mod, g = self.module, self.group
        key = mod.state_key
        obs = sub.get((g, "observation"))
        is_init = sub.get("is_init", None)
        state = sub.get(key)[:, 0]
        batch = state.shape[:-2]
        init = mod.policy.initial_state(batch, device=state.device, dtype=state.dtype)
        states = []
        for t in range(obs.shape[1]):
            if is_init is not None:
                flag = is_init[:, t].reshape(*batch, 1, 1)
                state = torch.where(flag, init, state)
            states.append(state)
            state, _ = mod.policy.step(
                state, mod.observation_to_y(obs[:, t]), mod.dt, method=mod.method
            )
        sub.set(key, torch.stack(states, dim=1))

    def update(self, data: TensorDictBase, generator: torch.Generator) -> dict:
        """``ppo_epochs`` passes over ``data`` (prepared) in minibatches of whole trajectories.

        A :class:`torchrl.data.ReplayBuffer` holds the batch's trajectories; its sampler (without
        replacement) draws from ``generator``. Returns the mean losses of the last pass.
        """
        from torchrl.data import LazyTensorStorage, ReplayBuffer
        from torchrl.data.replay_buffers import SamplerWithoutReplacement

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
                if self.stateful:
                    self.recompute_states(sub)
                with warnings.catch_warnings():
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
def _build(cfg: RLConfig, tcfg: TrainConfig, problem: Problem):
    policy = make_policy(tcfg, problem.graph)
    module, actor = make_actor(policy, tcfg.dt, cfg.init_log_std, method=tcfg.controller_step)
    env = make_env(cfg, tcfg, problem, module)
    obs_dim = env.base_env.network.obs_dim
    critic = make_critic(
        obs_dim,
        tcfg.n_agents,
        centralised=cfg.algo == "mappo",
        hidden=cfg.critic_hidden,
        depth=cfg.critic_depth,
        share=cfg.share_critic,
        seed=cfg.seed + 1,
        device=tcfg.device,
        dtype=getattr(torch, tcfg.dtype),
    )
    return policy, module, actor, critic, env


def resolved_reward_scale(cfg: RLConfig) -> float:
    """``reward_scale``, with 0 resolved to ``1 / (T / dt)``."""
    return cfg.reward_scale or 1.0 / train_config(cfg).n_steps


def frames_per_batch(cfg: RLConfig) -> int:
    """Frames of one collected batch: ``num_envs`` whole episodes."""
    return cfg.num_envs * train_config(cfg).n_steps


def n_batches(cfg: RLConfig) -> int:
    """PPO iterations of the run (``frames`` rounded up to whole batches)."""
    return math.ceil(cfg.frames / frames_per_batch(cfg))


def train_rl(
    cfg: RLConfig,
    out: str | os.PathLike | None = None,
    resume: bool = False,
    progress: bool = True,
) -> tuple[nn.Module, dict]:
    """Train ``cfg.policy`` by ``cfg.algo``; return the trained (deterministic) policy and metrics.

    With ``out``, writes ``config.json``, checkpoints and ``metrics.json`` there (module docstring);
    ``resume`` continues the run found in ``out`` and ends with the same parameters as an
    uninterrupted run.
    """
    validate_rl(cfg)
    out_path = Path(out) if out is not None else None
    ckpt = None
    if out_path is not None:
        ckpt = prepare_out(
            out_path,
            cfg.to_dict(),
            resume,
            normalise=lambda d: rl_config_from_dict(d).to_dict(),
            resumable=RESUMABLE_FIELDS,
            map_location=cfg.device,
        )
        write_json(out_path / CONFIG_FILE, cfg.to_dict())
        write_json(out_path / PROBLEM_FILE, train_config(cfg).to_dict())
    old_threads = torch.get_num_threads()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    devices = [cfg.device] if torch.device(cfg.device).type == "cuda" else []
    try:
        with torch.random.fork_rng(devices=devices):
            return _train_rl(cfg, out_path, ckpt, progress)
    finally:
        torch.set_num_threads(old_threads)


def _train_rl(cfg: RLConfig, out_path: Path | None, ckpt: dict | None, progress: bool):
    from tensordict.nn import InteractionType, set_interaction_type
    from torchrl.collectors import Collector
    from tqdm.auto import tqdm

    tcfg = train_config(cfg)
    problem = build_problem(tcfg)
    policy, module, actor, critic, env = _build(cfg, tcfg, problem)
    ppo = PPO(module, actor, critic, cfg, reward_scale=resolved_reward_scale(cfg))
    fpb, total = frames_per_batch(cfg), n_batches(cfg)
    start, seconds = 0, 0.0
    history: dict[str, list] = {"loss": [], "loss_objective": [], "loss_critic": []}
    history.update(loss_entropy=[], train_cost=[], train_r_final=[], scale=[])
    curve: dict[str, list] = {"frames": [], "r_final_test_mean": [], "r_final_test_min": []}
    if ckpt is not None:
        ppo.loss.load_state_dict(ckpt["loss_module"])
        ppo.optimizer.load_state_dict(ckpt["optimizer"])
        start, seconds = ckpt["batch"], ckpt["train_seconds"]
        history, curve = ckpt["history"], ckpt["curve"]
        if start > total:
            raise ValueError(
                f"--resume: the checkpoint is at {start * fpb} frames, past --frames "
                f"{cfg.frames} ({total} batches); a run cannot be shortened"
            )

    def curve_point(batch: int) -> None:
        k = min(cfg.curve_ics, problem.test_theta0.shape[0])
        with torch.no_grad():
            ro = rollout(tcfg, problem, policy, problem.test_theta0[:k], problem.test_x0[:k])
        curve["frames"].append(batch * fpb)
        curve["r_final_test_mean"].append(float(ro.r_final.mean()))
        curve["r_final_test_min"].append(float(ro.r_final.min()))

    def checkpoint(batch: int) -> None:
        if out_path is None:
            return
        save_checkpoint(
            out_path / CHECKPOINT_FILE,
            {
                "model": policy.state_dict(),
                "loss_module": ppo.loss.state_dict(),
                "optimizer": ppo.optimizer.state_dict(),
                "batch": batch,
                "frames": batch * fpb,
                "history": history,
                "curve": curve,
                "train_seconds": seconds + time.perf_counter() - t0,
                "config": cfg.to_dict(),
            },
        )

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
            device=cfg.device,
        )
    stream = iter(collector)
    bar = tqdm(
        range(start, total),
        initial=start,
        total=total,
        disable=not progress,
        desc=f"{cfg.algo} {cfg.policy} {cfg.topology}",
        dynamic_ncols=True,
    )
    t0 = time.perf_counter()
    try:
        for batch in bar:
            # everything random in batch k comes from (seed, k): exact resumption at any batch
            env.base_env.ic_generator.manual_seed(_batch_seed(cfg.seed, batch, 0))
            torch.manual_seed(_batch_seed(cfg.seed, batch, 1))
            minibatch_gen = torch.Generator().manual_seed(_batch_seed(cfg.seed, batch, 2))
            with set_interaction_type(InteractionType.RANDOM):
                data = next(stream)
            # the direct trainer's cost J of the stochastic policy: team reward averaged over time
            reward = data.get(("next", "agents", "reward"))
            history["train_cost"].append(float(-reward.sum(-2).mean() / cfg.n_agents))
            data = ppo.prepare(data)
            losses = ppo.update(data, minibatch_gen)
            collector.update_policy_weights_()
            for k, v in losses.items():
                history[k].append(v)
            history["train_r_final"].append(float(_r_final(env, data).mean()))
            history["scale"].append(float(_log_std(actor).exp().mean()))
            if (batch + 1) % cfg.eval_every == 0 or batch + 1 == total:
                curve_point(batch + 1)
            if progress and (batch % cfg.log_every == 0 or batch + 1 == total):
                bar.set_postfix(
                    r_test=f"{curve['r_final_test_mean'][-1]:.4f}",
                    r_train=f"{history['train_r_final'][-1]:.4f}",
                    cost=f"{history['train_cost'][-1]:.3g}",
                )
            if (batch + 1) % cfg.checkpoint_every == 0 and batch + 1 < total:
                checkpoint(batch + 1)
    finally:
        bar.close()
        collector.shutdown()
    if start < total or ckpt is None:
        checkpoint(total)
    seconds += time.perf_counter() - t0
    metrics = evaluate(tcfg, problem, policy)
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


def load_rl_run(out: str | os.PathLike) -> tuple[RLConfig, TrainConfig, Problem, nn.Module, dict]:
    """Load an RL run: its config, the direct trainer's config and problem, the policy, metrics."""
    out = Path(out)
    cfg = rl_config_from_dict(json.loads((out / CONFIG_FILE).read_text()))
    tcfg = train_config(cfg)
    problem = build_problem(tcfg)
    policy = make_policy(tcfg, problem.graph)
    ckpt = torch.load(out / CHECKPOINT_FILE, map_location=cfg.device, weights_only=False)
    policy.load_state_dict(ckpt["model"])
    path = out / METRICS_FILE
    metrics = json.loads(path.read_text()) if path.exists() else None
    return cfg, tcfg, problem, policy, metrics

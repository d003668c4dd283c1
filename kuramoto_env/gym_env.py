"""Gymnasium views of a Kuramoto network: one centralised agent, single or natively batched.

``gym.make("kuramoto/sync-v0")`` gives :class:`KuramotoGymEnv`; ``gym.make_vec("kuramoto/sync-v0",
num_envs=B, vectorization_mode="vector_entry_point")`` gives :class:`KuramotoVectorEnv`, which steps
``B`` networks as one batch of tensors. Both truncate episodes themselves after ``max_steps``
(default 29; ``gym.make(..., max_steps=50)`` gives 50-step episodes). Both are thin adapters over
:class:`~kuramoto_env.episode.EpisodeCore`, with the same physics, observations, rewards and random
draws as the PettingZoo and TorchRL envs.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .actions import check_actions, reset_options
from .config import KuramotoConfig
from .episode import EpisodeCore, StepOutput
from .pettingzoo_env import observation_bounds
from .problem import KuramotoProblem
from .render import RENDER_MODES, EpisodeRenderer, check_render_mode

__all__ = ["KuramotoGymEnv", "KuramotoVectorEnv", "make_vector_env"]


def _centralised_spaces(net: KuramotoProblem) -> tuple[spaces.Box, spaces.Box]:
    cfg = net.config
    low, high = observation_bounds(net)
    n = cfg.n_agents
    obs = spaces.Box(np.tile(low, (n, 1)), np.tile(high, (n, 1)), dtype=np.float32)
    act = spaces.Box(cfg.action_low, cfg.action_high, (n,), dtype=np.float32)
    return obs, act


class KuramotoGymEnv(gym.Env):
    r"""Centralised single-agent view of one Kuramoto network (``gym.make("kuramoto/<task>")``).

    Every task of :mod:`kuramoto_env.tasks` is this env with the task's configuration; on the grid
    tasks (``kuramoto/grid39-trip-v1``, ...) the plant is the swing equation of a power grid
    (``docs/grids.md``) and the action is the power injected at every generator bus.

    ==============  ===================================================================
    Action          ``Box(action_low, action_high, (N,), float32)``: all gains ``u``;
                    clipped to the bounds; NaN/inf or a wrong shape raise ``ValueError``
    Observation     ``Box((N, obs_dim), float32)``: row ``i`` is agent ``i``'s observation
                    in the PettingZoo env
    Reward          ``sum_i r_i = -stage_cost(z_k, u_k)`` (eq. (opt_prob)) at the state
                    the step starts from; per-agent rewards in ``info["agent_rewards"]``
    Info            ``"r_phase"``, ``"r_frequency"``: ``r(theta)``, ``r(x)`` after the
                    step or reset; ``"agent_rewards"`` ``(N,)``; ``"reason"`` on divergence
    Termination     divergence (``info["reason"]``); truncation after ``max_steps``
                    (default 29)
    ==============  ===================================================================

    Args:
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        config: a :class:`~kuramoto_env.KuramotoConfig`; keyword arguments override its fields.
        **kwargs: configuration fields.

    Version history: v0, first version.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(
        self, render_mode: str | None = None, config: KuramotoConfig | None = None, **kwargs: Any
    ) -> None:
        check_render_mode(render_mode)
        self.network = KuramotoProblem(config, **kwargs)
        self.config = self.network.config
        self.render_mode = render_mode
        self.observation_space, self.action_space = _centralised_spaces(self.network)
        n = self.config.n_agents
        self.state_space = spaces.Box(-np.inf, np.inf, (2 * n,), dtype=np.float32)
        self.core = EpisodeCore(self.network, track_r=render_mode is not None)
        self._renderer = EpisodeRenderer(self.core, render_mode)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode (``options``: ``theta``, ``x``, ``omega``; see the PettingZoo env)."""
        super().reset(seed=seed)
        self.core.reset(seed, options)
        return self.core.observation_array(), self.core.info()

    def step(self, action: Any):
        """Apply the gains ``action (N,)``."""
        cfg, net = self.config, self.network
        u = check_actions(action, (cfg.n_agents,), cfg.action_low, cfg.action_high)
        out = self.core.step(torch.as_tensor(u, dtype=net.dtype, device=net.device))
        rewards = out.reward.to(torch.float64).cpu().numpy()
        info = {"agent_rewards": rewards, **self.core.info(out)}
        obs = self.core.observation_array()
        return obs, float(rewards.sum()), out.any_terminated, bool(out.truncated), info

    def state(self) -> np.ndarray:
        """Global state ``[theta, theta_dot]`` as float32 ``(2N,)``."""
        return self.core.state_array()

    def render(self):
        """Draw the current state (see :class:`~kuramoto_env.render.KuramotoRenderer`)."""
        return self._renderer.frame()

    def close(self) -> None:
        """Close the render window, if any."""
        self._renderer.close()


class KuramotoVectorEnv(VectorEnv):
    r"""``B`` centralised Kuramoto networks stepped as one batch (natively vectorised).

    Spaces: ``single_observation_space`` / ``single_action_space`` are those of
    :class:`KuramotoGymEnv`; the batched spaces add a leading ``B``. Rewards ``(B,)`` are
    ``-stage_cost`` per network. Autoreset: next-step (Gymnasium's default): the step after a
    network terminated or was truncated resets it and returns its first observation, reward 0 and
    no flags.

    Infos (Gymnasium's vector layout, each key with its mask ``"_key"``): ``"r_phase"``,
    ``"r_frequency"`` ``(B,)``; ``"agent_rewards"`` ``(B, N)`` (masked out for a network reset in
    the step); on divergence ``"diverged"`` ``(B,)`` and ``"reason"`` (an object array of strings).

    Seeding: all networks draw from the env's one generator, in the order of
    :mod:`kuramoto_env.episode` (``reset(seed=s)``: ``omega (B, N)``, then ``theta(0) (B, N)``,
    then ``x(0) (B, N)``), the numbers of ``KuramotoTorchEnv(num_envs=B)`` seeded ``s``. For
    ``B = 1`` this is the single env seeded ``s``; for ``B > 1`` it is not the sync vector env
    (``gym.make_vec(..., vectorization_mode="sync")`` seeds its sub-env ``i`` with ``s + i``):
    network ``i`` here is not the single env seeded ``s + i``.

    Each network has its own ``omega`` and ``K`` and its own state; all share the graph.

    Args:
        num_envs: the batch size ``B``.
        max_episode_steps: PettingZoo's and Gymnasium's name for ``max_steps`` (what
            ``gym.make_vec`` passes); give one of the two.
        render_mode: ``None`` or ``"rgb_array"`` (:meth:`render` returns one frame per network).
        config: a :class:`~kuramoto_env.KuramotoConfig`; keyword arguments override its fields.
        **kwargs: configuration fields.
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        config: KuramotoConfig | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if max_episode_steps is not None:
            if "max_steps" in kwargs:
                raise ValueError("give max_steps or max_episode_steps, not both")
            kwargs["max_steps"] = max_episode_steps
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.network = net = KuramotoProblem(config, **kwargs)
        self.config = net.config
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.single_observation_space, self.single_action_space = _centralised_spaces(net)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.core = EpisodeCore(net, (num_envs,), autoreset=True, track_r=render_mode is not None)
        self._renderer = EpisodeRenderer(self.core, render_mode)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset all networks (or those in ``options["reset_mask"]``).

        ``seed`` reseeds the env's generator and redraws ``omega`` (the reset networks take
        theirs). ``options`` may hold ``"theta"``,
        ``"x"``, ``"omega"`` of shape ``(N,)`` or ``(B, N)`` for exact initial conditions, and
        ``"reset_mask"`` ``(B,)`` bool for a partial reset.
        """
        options = reset_options(options, extra=("reset_mask",))
        mask = options.pop("reset_mask", None)
        if mask is not None:
            mask = np.asarray(mask)
            if mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
                raise ValueError(
                    f"reset_mask must be a bool array of shape ({self.num_envs},), got "
                    f"{mask.dtype} {mask.shape}"
                )
        self.core.reset(seed, options, mask)
        present = np.ones(self.num_envs, bool) if mask is None else mask
        return self.core.observation_array(), self._infos(None, present)

    def step(self, actions: Any):
        """Step every network with ``actions (B, N)``; next-step autoreset of finished ones."""
        cfg, net = self.config, self.network
        u = check_actions(actions, (self.num_envs, cfg.n_agents), cfg.action_low, cfg.action_high)
        out = self.core.step(torch.as_tensor(u, dtype=net.dtype, device=net.device))
        agent_rewards = out.reward.to(torch.float64).cpu().numpy()
        return (
            self.core.observation_array(),
            agent_rewards.sum(-1),
            out.terminated.cpu().numpy(),
            out.truncated.cpu().numpy(),
            self._infos(out, np.ones(self.num_envs, bool), agent_rewards),
        )

    def state(self) -> np.ndarray:
        """Global states ``[theta, theta_dot]`` as float32 ``(B, 2N)``."""
        return self.core.state_array()

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One ``uint8 (H, W, 3)`` frame per network (``rgb_array``), as sync vector envs return."""
        if self.render_mode is None:
            return None
        frames = [self._renderer.frame(i) for i in range(self.num_envs)]
        return tuple(f for f in frames if f is not None)

    def close_extras(self, **kwargs: Any) -> None:
        """Drop the renderer's figure."""
        self._renderer.close()

    def _infos(
        self, out: StepOutput | None, present: np.ndarray, agent_rewards: np.ndarray | None = None
    ) -> dict[str, Any]:
        core = self.core
        r = (out.order_parameters if out is not None else core.order_parameters()).cpu().numpy()
        r = r.astype(np.float64)
        infos: dict[str, Any] = {
            "r_phase": r[0],
            "_r_phase": present.copy(),
            "r_frequency": r[1],
            "_r_frequency": present.copy(),
        }
        if out is None:
            return infos
        stepped = np.ones(self.num_envs, bool) if out.reset is None else ~out.reset.cpu().numpy()
        infos["agent_rewards"] = agent_rewards
        infos["_agent_rewards"] = stepped
        if out.any_terminated and out.reasons is not None:
            bad = np.array([reason is not None for reason in out.reasons])
            infos["diverged"], infos["_diverged"] = bad, bad.copy()
            infos["reason"] = np.array(out.reasons, dtype=object)
            infos["_reason"] = bad.copy()
        return infos


def make_vector_env(
    num_envs: int = 1, max_episode_steps: int | None = None, **kwargs: Any
) -> KuramotoVectorEnv:
    """Vector entry point of every ``kuramoto/<task>`` id (``gym.make_vec(..., "vector_entry_point")``)."""
    return KuramotoVectorEnv(num_envs=num_envs, max_episode_steps=max_episode_steps, **kwargs)

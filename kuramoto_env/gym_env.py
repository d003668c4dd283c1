"""Gymnasium views of a Kuramoto network: one centralised agent, single or natively batched.

``gym.make("KuramotoSync-v0")`` gives :class:`KuramotoGymEnv` (wrapped in a ``TimeLimit`` of 29
steps by the registry); ``gym.make_vec("KuramotoSync-v0", num_envs=B,
vectorization_mode="vector_entry_point")`` gives :class:`KuramotoVectorEnv`, which steps ``B``
networks as one batch of tensors. Both are thin adapters over :class:`~kuramoto_env.KuramotoNetwork`,
with the same physics, observations and rewards as the PettingZoo and TorchRL envs.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .config import KuramotoConfig
from .episode import RESET_OPTIONS, NetworkEpisode
from .network import KuramotoNetwork, new_generator
from .pettingzoo_env import observation_bounds
from .render import RENDER_MODES, KuramotoRenderer, check_render_mode

__all__ = ["KuramotoGymEnv", "KuramotoVectorEnv", "make_vector_env"]


def _centralised_spaces(net: KuramotoNetwork) -> tuple[spaces.Box, spaces.Box]:
    cfg = net.config
    low, high = observation_bounds(net)
    n = cfg.n_agents
    obs = spaces.Box(np.tile(low, (n, 1)), np.tile(high, (n, 1)), dtype=np.float32)
    act = spaces.Box(cfg.action_low, cfg.action_high, (n,), dtype=np.float32)
    return obs, act


def _check_action(action: Any, shape: tuple[int, ...], low: float, high: float) -> np.ndarray:
    try:
        u = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"action must be an array of numbers of shape {shape}") from None
    if u.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {u.shape}")
    finite = np.isfinite(u)
    if not finite.all():
        where = tuple(int(i) for i in np.argwhere(~finite)[0])
        raise ValueError(f"action is NaN or inf at index {where} (agent oscillator_{where[-1]})")
    return np.clip(u, low, high)


class KuramotoGymEnv(gym.Env):
    r"""Centralised single-agent view of one Kuramoto network (``KuramotoSync-v0``).

    ==============  ===================================================================
    Action          ``Box(action_low, action_high, (N,), float32)``: all gains ``u``;
                    clipped to the bounds; NaN/inf or a wrong shape raise ``ValueError``
    Observation     ``Box((N, obs_dim), float32)``: row ``i`` is agent ``i``'s observation
                    in the PettingZoo env
    Reward          ``sum_i r_i = -stage_cost(z_k, u_k)`` (eq. (opt_prob)) at the state
                    the step starts from; per-agent rewards in ``info["agent_rewards"]``
    Termination     divergence (``info["reason"]``); truncation: ``max_steps`` or the
                    registry's ``TimeLimit`` (29 steps)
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
        self.network = KuramotoNetwork(config, **kwargs)
        self.config = self.network.config
        self.render_mode = render_mode
        self.observation_space, self.action_space = _centralised_spaces(self.network)
        n = self.config.n_agents
        self.state_space = spaces.Box(-np.inf, np.inf, (2 * n,), dtype=np.float32)
        self._episode = NetworkEpisode(self.network, track_r=render_mode is not None)
        self._renderer: KuramotoRenderer | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode (``options``: ``theta``, ``x``, ``omega``; see the PettingZoo env)."""
        super().reset(seed=seed)
        obs = self._episode.reset(seed, options)
        return obs.to(torch.float32).cpu().numpy(), {}

    def step(self, action: Any):
        """Apply the gains ``action (N,)``."""
        if self._episode.theta is None:
            raise RuntimeError("call reset() before step()")
        cfg = self.config
        u = _check_action(action, (cfg.n_agents,), cfg.action_low, cfg.action_high)
        res = self._episode.step(
            torch.as_tensor(u, dtype=self.network.dtype, device=self.network.device)
        )
        rewards = res.reward.to(torch.float64).cpu().numpy()
        info: dict[str, Any] = {"agent_rewards": rewards}
        if res.reason is not None:
            info["reason"] = res.reason
        obs = res.observation.to(torch.float32).cpu().numpy()
        return obs, float(rewards.sum()), res.terminated, res.truncated, info

    def state(self) -> np.ndarray:
        """Global state ``[theta, theta_dot]`` as float32 ``(2N,)``."""
        return self._episode.state()

    def render(self):
        """Draw the current state (see :class:`~kuramoto_env.render.KuramotoRenderer`)."""
        if self.render_mode is None:
            return None
        if self._renderer is None:
            self._renderer = KuramotoRenderer(self.network.graph, self.render_mode, self.config.dt)
        ep = self._episode
        return self._renderer.draw(
            ep.theta.cpu().numpy(), ep.x.cpu().numpy(), ep.r_phase, ep.r_freq
        )

    def close(self) -> None:
        """Close the render window, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class KuramotoVectorEnv(VectorEnv):
    r"""``B`` centralised Kuramoto networks stepped as one batch (natively vectorised).

    Spaces: ``single_observation_space`` / ``single_action_space`` are those of
    :class:`KuramotoGymEnv`; the batched spaces add a leading ``B``. Rewards ``(B,)`` are
    ``-stage_cost`` per network (per-agent rewards in ``infos["agent_rewards"] (B, N)``).
    Autoreset: next-step (Gymnasium's default): the step after a network terminated or was truncated
    resets it and returns its first observation, reward 0 and no flags. Divergence sets
    ``infos["diverged"]`` (with the mask ``infos["_diverged"]``).

    Each network has its own ``omega`` and ``K`` (drawn at seeding from the env's generator) and
    its own state; all share the graph.

    Args:
        num_envs: the batch size ``B``.
        max_episode_steps: truncation limit (what ``gym.make_vec`` passes from the registry);
            overrides ``max_steps``.
        render_mode: ``None`` or ``"rgb_array"`` (renders network 0).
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
            kwargs["max_steps"] = max_episode_steps
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.network = net = KuramotoNetwork(config, **kwargs)
        self.config = cfg = net.config
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.single_observation_space, self.single_action_space = _centralised_spaces(net)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        n = cfg.n_agents
        shape = (num_envs, n)
        self.theta = torch.zeros(shape, dtype=net.dtype, device=net.device)
        self.x = torch.zeros_like(self.theta)
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._renderer: KuramotoRenderer | None = None
        self._seed(cfg.seed)

    def _seed(self, seed: int | None) -> None:
        self.generator = new_generator(seed)
        omega = self.network.sample_omega((self.num_envs,), self.generator)
        self.omega = self.network.to_physics(omega)
        self.coupling = self.network.coupling_over_n(omega)

    def _fresh(self, mask: torch.Tensor) -> None:
        """Sample new initial conditions for the networks in ``mask (B,)``."""
        net = self.network
        if net.config.resample_omega:
            omega = net.sample_omega((self.num_envs,), self.generator)
            self.omega = torch.where(mask[:, None], net.to_physics(omega), self.omega)
            self.coupling = torch.where(mask[:, None], net.coupling_over_n(omega), self.coupling)
        theta, x = net.sample_initial_state((self.num_envs,), self.generator, self.omega)
        self.theta = torch.where(mask[:, None], theta, self.theta)
        self.x = torch.where(mask[:, None], x, self.x)
        self.steps[mask.cpu().numpy()] = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset all networks (or those in ``options["reset_mask"]``).

        ``seed`` reseeds the generator (and redraws every ``omega``). ``options`` may hold
        ``"theta"``, ``"x"``, ``"omega"`` of shape ``(N,)`` or ``(B, N)`` for exact initial
        conditions, and ``"reset_mask"`` ``(B,)`` bool for a partial reset.
        """
        if seed is not None:
            self._seed(seed)
        net, b, n = self.network, self.num_envs, self.config.n_agents
        options = dict(options or {})
        reset_mask = options.pop("reset_mask", None)
        mask_np = np.ones(b, dtype=bool) if reset_mask is None else np.asarray(reset_mask, bool)
        if mask_np.shape != (b,):
            raise ValueError(f"reset_mask must have shape ({b},), got {mask_np.shape}")
        mask = torch.as_tensor(mask_np, device=net.device)
        given = {}
        for key, value in options.items():
            if key not in RESET_OPTIONS:
                import warnings

                warnings.warn(f"reset option {key!r} is ignored", stacklevel=2)
                continue
            arr = np.asarray(value, dtype=np.float64)
            if arr.shape not in ((n,), (b, n)) or not np.all(np.isfinite(arr)):
                raise ValueError(
                    f"reset option {key!r} must be finite with shape ({n},) or ({b}, {n})"
                )
            given[key] = torch.as_tensor(arr, dtype=net.dtype, device=net.device).expand(b, n)
        if "x" in given and self.config.plant == "first_order":
            raise ValueError("reset option 'x' is not allowed for the first-order plant")
        if "omega" in given:
            self.omega = torch.where(mask[:, None], given["omega"], self.omega)
            self.coupling = net.coupling_over_n(self.omega)
        self._fresh(mask)
        for key in ("theta", "x"):
            if key in given:
                setattr(self, key, torch.where(mask[:, None], given[key], getattr(self, key)))
        self._autoreset[mask_np] = False
        return self._obs(), {}

    def step(self, actions: Any):
        """Step every network with ``actions (B, N)``; next-step autoreset of finished ones."""
        cfg, net = self.config, self.network
        u = _check_action(actions, (self.num_envs, cfg.n_agents), cfg.action_low, cfg.action_high)
        u_t = torch.as_tensor(u, dtype=net.dtype, device=net.device)
        theta, x, reward = net.step_and_reward(
            self.theta, self.x, u_t, self.omega, self.coupling, self.generator
        )
        bad = net.diverged(theta, x)
        bad_np = bad.cpu().numpy()
        if bad_np.any():
            lim = cfg.divergence_threshold
            reward = net.sanitize_reward(reward)
            theta = torch.nan_to_num(theta, nan=0.0, posinf=lim, neginf=-lim)
            x = torch.nan_to_num(x, nan=0.0, posinf=lim, neginf=-lim).clamp(-lim, lim)
        self.theta, self.x = theta, x
        self.steps += 1
        terminated = bad_np.copy()
        truncated = np.zeros(self.num_envs, dtype=bool)
        if cfg.max_steps is not None:
            truncated = (self.steps >= cfg.max_steps) & ~terminated
        agent_rewards = reward.to(torch.float64).cpu().numpy()
        if self._autoreset.any():
            redo = self._autoreset.copy()
            self._fresh(torch.as_tensor(redo, device=net.device))
            agent_rewards[redo] = 0.0
            terminated[redo] = False
            truncated[redo] = False
            bad_np = bad_np & ~redo
        self._autoreset = terminated | truncated
        infos: dict[str, Any] = {"agent_rewards": agent_rewards}
        if bad_np.any():
            infos["diverged"] = bad_np
            infos["_diverged"] = bad_np.copy()
        return self._obs(), agent_rewards.sum(-1), terminated, truncated, infos

    def state(self) -> np.ndarray:
        """Global states ``[theta, theta_dot]`` as float32 ``(B, 2N)``."""
        return self.network.global_state(self.theta, self.x).to(torch.float32).cpu().numpy()

    def render(self):
        """Render network 0 (``rgb_array`` only)."""
        if self.render_mode is None:
            return None
        if self._renderer is None:
            self._renderer = KuramotoRenderer(self.network.graph, "rgb_array", self.config.dt)
        th, x = self.theta[0].cpu().numpy(), self.x[0].cpu().numpy()
        r = [float(self.network.order_parameter(self.theta[0]))]
        rx = [float(self.network.order_parameter(self.x[0]))]
        return (self._renderer.draw(th, x, r, rx),)

    def close_extras(self, **kwargs: Any) -> None:
        """Drop the renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _obs(self) -> np.ndarray:
        return self.network.observe(self.theta, self.x).to(torch.float32).cpu().numpy()


def make_vector_env(
    num_envs: int = 1, max_episode_steps: int | None = None, **kwargs: Any
) -> KuramotoVectorEnv:
    """Vector entry point of ``KuramotoSync-v0`` (``gym.make_vec(..., "vector_entry_point")``)."""
    return KuramotoVectorEnv(num_envs=num_envs, max_episode_steps=max_episode_steps, **kwargs)

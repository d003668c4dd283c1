"""PettingZoo parallel environment: every oscillator of a Kuramoto network is an agent.

Use :func:`kuramoto_env.parallel_env` (or ``pettingzoo.make("parallel", "kuramoto_sync_v0")``), which
returns a :class:`KuramotoParallelEnv`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from .config import KuramotoConfig
from .episode import NetworkEpisode
from .network import KuramotoNetwork
from .render import RENDER_MODES, KuramotoRenderer, check_render_mode

__all__ = ["KuramotoParallelEnv", "parallel_env", "observation_bounds"]


def observation_bounds(network: KuramotoNetwork) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of one agent's observation (layout of ``KuramotoNetwork.observe``).

    Outputs lie within ``+-divergence_threshold``: beyond it the episode terminates and the
    reported state is clamped.
    """
    w = network.width
    lim = network.config.divergence_threshold
    low = [np.full(w, -lim), np.zeros(w)]
    high = [np.full(w, lim), np.ones(w)]
    if network.config.relative_phases:
        low += [-np.ones(2 * w)]
        high += [np.ones(2 * w)]
    return np.concatenate(low).astype(np.float32), np.concatenate(high).astype(np.float32)


class KuramotoParallelEnv(ParallelEnv):
    r"""Synchronise a Kuramoto network; agent ``oscillator_i`` sets the gain ``u_i`` of node ``i``.

    Dynamics: paper eq. (passive_kuramoto) (second-order plant, default) or eq. (kuramoto), stepped
    by :mod:`kuramoto_env.physics` with the gain held over each period ``dt``. A positive gain is
    attractive (synchronising).

    ==================  ===========================================================================
    Agents              ``oscillator_0 .. oscillator_{N-1}``
    Action              ``Box(action_low, action_high, (1,), float32)``: the gain ``u_i``; clipped
                        to the bounds; NaN/inf, a wrong shape, a missing or unknown agent raise
                        ``ValueError`` naming the agent
    Observation         ``Box((2W,) or (4W,), float32)``, ``W = 1 + max degree`` of the
                        communication graph: ``[y_i, y_neighbours..., 0-padding | mask]``
                        (+ ``sin/cos(theta_j - theta_i)`` if ``relative_phases``); ``y = x``
    State               ``Box((2N,), float32)``: ``[theta, theta_dot]``
    Reward              ``"local"``: ``-(sum_j P_ij sin^2(z_j - z_i) + beta u_i^2)`` at the state
                        the step starts from (left-endpoint stage cost, as Gymnasium's Pendulum);
                        ``"global"``: ``-stage_cost / N``; ``z`` = phases or frequencies
    Termination         some ``|x_i| > divergence_threshold`` or a non-finite state; the reason is
                        in ``infos[agent]["reason"]``
    Truncation          after ``max_steps`` steps (default 29, i.e. ``T = 3`` at ``dt = 3/29``)
    ==================  ===========================================================================

    Args:
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        config: a :class:`~kuramoto_env.KuramotoConfig`; keyword arguments override its fields.
        **kwargs: configuration fields (see :class:`~kuramoto_env.KuramotoConfig`); unknown keys
            raise :class:`~kuramoto_env.ConfigError`.

    Version history: v0, first version.
    """

    metadata = {
        "name": "kuramoto_sync_v0",
        "render_modes": list(RENDER_MODES),
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self, render_mode: str | None = None, config: KuramotoConfig | None = None, **kwargs: Any
    ) -> None:
        check_render_mode(render_mode)
        self.network = KuramotoNetwork(config, **kwargs)
        self.config = cfg = self.network.config
        self.render_mode = render_mode
        n = cfg.n_agents
        self.possible_agents = [f"oscillator_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        low, high = observation_bounds(self.network)
        self.observation_spaces = {
            a: spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents
        }
        self.action_spaces = {
            a: spaces.Box(cfg.action_low, cfg.action_high, (1,), dtype=np.float32)
            for a in self.possible_agents
        }
        self.state_space = spaces.Box(-np.inf, np.inf, (2 * n,), dtype=np.float32)
        self._episode = NetworkEpisode(self.network, track_r=render_mode is not None)
        self._renderer: KuramotoRenderer | None = None

    # --------------------------------------------------------------------- spaces
    def observation_space(self, agent: str) -> spaces.Box:
        """The (same) observation space object of ``agent``."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        """The (same) action space object of ``agent``."""
        return self.action_spaces[agent]

    # --------------------------------------------------------------------- API
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode.

        Args:
            seed: reseeds the env's generator; ``omega`` (and ``K``) is redrawn from it.
            options: ``{"theta": ..., "x": ..., "omega": ...}``, arrays of length ``N``, each
                optional, for an exact initial condition (``"x"``: second-order plant only).
                Unknown keys are ignored with a warning.

        Returns:
            ``(observations, infos)`` keyed by agent.
        """
        if seed is not None:
            for i, a in enumerate(self.possible_agents):
                self.action_spaces[a].seed(seed + i)
        obs = self._episode.reset(seed, options)
        self.agents = self.possible_agents[:]
        obs_np = obs.to(torch.float32).cpu().numpy()
        return (
            {a: obs_np[i] for i, a in enumerate(self.agents)},
            {a: {} for a in self.agents},
        )

    def step(self, actions: dict[str, Any]):
        """Apply every live agent's gain; returns obs, rewards, terminations, truncations, infos."""
        if not self.agents:
            if actions:
                raise ValueError("the episode is over (no live agents); call reset() first")
            return {}, {}, {}, {}, {}
        u = self._actions_to_tensor(actions)
        res = self._episode.step(u)
        agents = self.agents
        obs_np = res.observation.to(torch.float32).cpu().numpy()
        rewards = res.reward.to(torch.float64).cpu().tolist()
        info = {} if res.reason is None else {"reason": res.reason}
        out = (
            dict(zip(agents, obs_np, strict=True)),
            dict(zip(agents, rewards, strict=True)),
            dict.fromkeys(agents, res.terminated),
            dict.fromkeys(agents, res.truncated),
            {a: dict(info) for a in agents},
        )
        if res.terminated or res.truncated:
            self.agents = []
        return out

    def state(self) -> np.ndarray:
        """Global state ``[theta (N), theta_dot (N)]``, float32 (``theta_dot = x``)."""
        if self._episode.theta is None:
            raise RuntimeError("call reset() before state()")
        return self._episode.state()

    def render(self):
        """Draw the current state (``rgb_array``: ``uint8 (H, W, 3)``; ``human``: a window)."""
        if self.render_mode is None:
            return None
        if self._episode.theta is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            max_steps = self.config.max_steps
            horizon = max_steps * self.config.dt if max_steps else None
            self._renderer = KuramotoRenderer(
                self.network.graph, self.render_mode, self.config.dt, horizon
            )
        ep = self._episode
        return self._renderer.draw(
            ep.theta.detach().cpu().numpy(), ep.x.detach().cpu().numpy(), ep.r_phase, ep.r_freq
        )

    def close(self) -> None:
        """Close the render window, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --------------------------------------------------------------------- helpers
    def _actions_to_tensor(self, actions: dict[str, Any]) -> torch.Tensor:
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict keyed by agent, got {type(actions).__name__}")
        agents = self.agents
        if actions.keys() != set(agents):
            unknown = sorted(set(actions) - set(agents), key=str)
            if unknown:
                raise ValueError(f"action for unknown or finished agent {unknown[0]!r}")
            missing = [a for a in agents if a not in actions]
            raise ValueError(f"missing action for agent {missing[0]!r}")
        try:
            u = np.array([actions[a] for a in agents], dtype=np.float64)
        except (TypeError, ValueError):
            u = None
        if u is None or u.shape not in ((len(agents),), (len(agents), 1)):
            vals = []
            for a in agents:
                arr = np.asarray(actions[a])
                if arr.shape not in ((), (1,)) or not np.issubdtype(arr.dtype, np.number):
                    raise ValueError(
                        f"action of agent {a!r} must be a number or shape (1,), got {actions[a]!r}"
                    )
                vals.append(float(arr.reshape(-1)[0]))
            u = np.asarray(vals)
        u = u.reshape(len(agents))
        if not np.all(np.isfinite(u)):
            bad = agents[int(np.flatnonzero(~np.isfinite(u))[0])]
            raise ValueError(f"action of agent {bad!r} is NaN or inf")
        cfg = self.config
        u = np.clip(u, cfg.action_low, cfg.action_high)
        return torch.as_tensor(u, dtype=self.network.dtype, device=self.network.device)


def parallel_env(
    render_mode: str | None = None, max_cycles: int | None = None, **kwargs: Any
) -> KuramotoParallelEnv:
    """Create a :class:`KuramotoParallelEnv` (PettingZoo's ``parallel_env`` factory).

    Args:
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        max_cycles: PettingZoo's name for ``max_steps`` (what ``pettingzoo.make`` passes).
        **kwargs: :class:`~kuramoto_env.KuramotoConfig` fields.
    """
    if max_cycles is not None:
        if "max_steps" in kwargs:
            raise ValueError("give max_steps or max_cycles, not both")
        kwargs["max_steps"] = max_cycles
    return KuramotoParallelEnv(render_mode=render_mode, **kwargs)

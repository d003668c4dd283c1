"""PettingZoo environments: every oscillator of a Kuramoto network is an agent.

:func:`kuramoto_env.parallel_env` (or ``pettingzoo.make("parallel", "kuramoto/sync-v0")``) returns a
:class:`KuramotoParallelEnv`; :func:`kuramoto_env.env` (or ``pettingzoo.make("aec",
"kuramoto/sync-v0")``) the same env in PettingZoo's AEC (agent-by-agent) API.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils import parallel_to_aec
from pettingzoo.utils.wrappers import BaseWrapper

from .actions import check_agent_action
from .config import KuramotoConfig
from .episode import EpisodeCore
from .problem import KuramotoProblem
from .render import RENDER_MODES, EpisodeRenderer, check_render_mode

__all__ = ["KuramotoParallelEnv", "parallel_env", "env", "observation_bounds"]


def observation_bounds(network: KuramotoProblem) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of one agent's observation (layout of ``KuramotoProblem.observe``).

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
    attractive (synchronising). With ``plant="swing", grid=...`` (the grid tasks,
    ``kuramoto/grid39-trip-v1``, ...) the network is a power grid reduced to its generator buses,
    one agent per bus, and the action is the power ``u_i`` injected at machine ``i`` (p.u.;
    ``docs/grids.md``).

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
    Infos               every agent's: ``"r_phase"``, ``"r_frequency"``: the order parameter ``r``
                        of the phases and of the frequencies after the step (or reset)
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
        "name": "kuramoto/sync-v0",
        "render_modes": list(RENDER_MODES),
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self, render_mode: str | None = None, config: KuramotoConfig | None = None, **kwargs: Any
    ) -> None:
        check_render_mode(render_mode)
        self.network = KuramotoProblem(config, **kwargs)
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
        self.core = EpisodeCore(self.network, track_r=render_mode is not None)
        self._renderer = EpisodeRenderer(self.core, render_mode)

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
        self.core.reset(seed, options)
        self.agents = self.possible_agents[:]
        info = self.core.info()
        obs = self.core.observation_array()
        return dict(zip(self.agents, obs, strict=True)), {a: dict(info) for a in self.agents}

    def step(self, actions: dict[str, Any]):
        """Apply every live agent's gain; returns obs, rewards, terminations, truncations, infos."""
        if not self.agents:
            if actions:
                raise ValueError("the episode is over (no live agents); call reset() first")
            return {}, {}, {}, {}, {}
        out = self.core.step(self._actions_to_tensor(actions))
        agents = self.agents
        info = self.core.info(out)
        terminated, truncated = out.any_terminated, bool(out.truncated)
        result = (
            dict(zip(agents, self.core.observation_array(), strict=True)),
            dict(zip(agents, out.reward.to(torch.float64).cpu().tolist(), strict=True)),
            dict.fromkeys(agents, terminated),
            dict.fromkeys(agents, truncated),
            {a: dict(info) for a in agents},
        )
        if terminated or truncated:
            self.agents = []
        return result

    def state(self) -> np.ndarray:
        """Global state ``[theta (N), theta_dot (N)]``, float32 (``theta_dot = x``)."""
        return self.core.state_array()

    def render(self):
        """Draw the current state (``rgb_array``: ``uint8 (H, W, 3)``; ``human``: a window)."""
        return self._renderer.frame()

    def close(self) -> None:
        """Close the render window, if any."""
        self._renderer.close()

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
        cfg = self.config
        u = np.array(
            [check_agent_action(a, actions[a], cfg.action_low, cfg.action_high) for a in agents]
        )
        return torch.as_tensor(u, dtype=self.network.dtype, device=self.network.device)


class CheckedActions(BaseWrapper):
    """The AEC env's actions checked as every front-end's (:mod:`kuramoto_env.actions`).

    ``None`` is the action of an agent whose episode is over (PettingZoo's convention).
    """

    def step(self, action: Any) -> None:
        """Check the selected agent's action, clip it, then step."""
        agent = self.agent_selection
        if action is None and (self.terminations.get(agent) or self.truncations.get(agent)):
            super().step(None)
            return
        cfg = self.unwrapped.config
        value = check_agent_action(agent, action, cfg.action_low, cfg.action_high)
        super().step(np.array([value], dtype=np.float32))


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


def env(render_mode: str | None = None, max_cycles: int | None = None, **kwargs: Any) -> AECEnv:
    """The env in PettingZoo's AEC API (PettingZoo's ``env`` factory).

    :func:`parallel_env` turned into an AEC env by ``pettingzoo.utils.parallel_to_aec`` (which
    enforces the call order), each action checked as in every front-end
    (:mod:`kuramoto_env.actions`: a non-numeric, NaN, inf or wrongly shaped action is a
    ``ValueError`` naming the agent, an action outside the bounds is clipped). Agents act in turn;
    the step of the network happens when the last live agent has acted. Actions are numbers or
    arrays of shape ``(1,)``.

    Args:
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        max_cycles: PettingZoo's name for ``max_steps``.
        **kwargs: :class:`~kuramoto_env.KuramotoConfig` fields.
    """
    par = parallel_env(render_mode=render_mode, max_cycles=max_cycles, **kwargs)
    return CheckedActions(parallel_to_aec(par))

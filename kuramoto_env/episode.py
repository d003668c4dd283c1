"""Episode bookkeeping of one network, shared by the PettingZoo env and the single Gymnasium env.

:class:`NetworkEpisode` owns the env's generator, the network's ``omega`` and ``K``, the current
state ``(theta, x)``, the step counter and the ``r(t)`` history for rendering. It turns a validated
gain vector ``u (N,)`` into the next observation, rewards and episode flags; the front-ends only
translate dicts / arrays. Seeding: ``seed(s)`` makes a new generator, draws ``omega`` from it and
computes ``K``; ``reset`` draws the initial condition from the same generator (``theta`` then ``x``).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .network import KuramotoNetwork, new_generator

__all__ = ["NetworkEpisode", "StepResult", "RESET_OPTIONS"]

RESET_OPTIONS = ("theta", "x", "omega")


@dataclass
class StepResult:
    """One step of one network (tensors on the network's device)."""

    observation: Tensor
    """``(N, obs_dim)``."""
    reward: Tensor
    """``(N,)`` per-agent rewards."""
    terminated: bool
    truncated: bool
    reason: str | None
    """Why the episode terminated (divergence), else ``None``."""


class NetworkEpisode:
    """State and episode logic of one network (batch shape ``()``).

    Args:
        network: the network's constants and physics.
        track_r: keep ``r(theta)`` and ``r(x)`` after every step (for rendering).
    """

    def __init__(self, network: KuramotoNetwork, track_r: bool = False) -> None:
        self.net = network
        self.track_r = track_r
        self.r_phase: list[float] = []
        self.r_freq: list[float] = []
        self.theta: Tensor | None = None
        self.x: Tensor | None = None
        self.t = 0
        self.seed(network.config.seed)

    def seed(self, seed: int | None) -> None:
        """New generator from ``seed``; ``omega`` drawn from it, ``K`` recomputed."""
        self.generator = new_generator(seed)
        self.set_omega(self.net.sample_omega((), self.generator))

    def set_omega(self, omega: Tensor) -> None:
        """Use ``omega (N,)`` as the network's natural frequencies (and recompute ``K``)."""
        self.omega = self.net.to_physics(omega)
        self.coupling = self.net.coupling_over_n(omega)

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Tensor:
        """Start an episode; returns the observation ``(N, obs_dim)``.

        ``options`` may hold ``"theta"``, ``"x"``, ``"omega"`` (arrays of length ``N``) for an exact
        initial condition; missing ones are sampled. Unknown keys are ignored with a warning; a
        known key with a bad value raises ``ValueError``.
        """
        net, cfg = self.net, self.net.config
        if seed is not None:
            self.seed(seed)
        elif cfg.resample_omega:
            self.set_omega(net.sample_omega((), self.generator))
        given = {}
        for key, value in (options or {}).items():
            if key not in RESET_OPTIONS:
                warnings.warn(
                    f"reset option {key!r} is ignored; known options are {RESET_OPTIONS}",
                    stacklevel=3,
                )
                continue
            if value is not None:
                given[key] = self._vector(key, value)
        if "x" in given and cfg.plant == "first_order":
            raise ValueError(
                "reset option 'x' is not allowed for the first-order plant: its x(0) is omega"
            )
        if "omega" in given:
            self.set_omega(given["omega"])
        theta, x = net.sample_initial_state((), self.generator, self.omega)
        self.theta = net.to_physics(given["theta"]) if "theta" in given else theta
        self.x = net.to_physics(given["x"]) if "x" in given else x
        self.t = 0
        self.r_phase, self.r_freq = [], []
        self._track()
        return net.observe(self.theta, self.x)

    def step(self, u: Tensor) -> StepResult:
        """Advance by one ``dt`` under the gains ``u (N,)`` (already validated and clipped)."""
        net = self.net
        theta, x, reward = net.step_and_reward(
            self.theta, self.x, u, self.omega, self.coupling, self.generator
        )
        self.t += 1
        reason = None
        # one network: two reductions and a Python test (cheaper than the batched diverged())
        x_max, theta_sum = float(x.abs().max()), float(theta.sum())
        if not (x_max <= net.config.divergence_threshold and math.isfinite(theta_sum)):
            reason = net.divergence_reason(theta, x)
            reward = net.sanitize_reward(reward)
            lim = net.config.divergence_threshold
            theta = torch.nan_to_num(theta, nan=0.0, posinf=lim, neginf=-lim)
            x = torch.nan_to_num(x, nan=0.0, posinf=lim, neginf=-lim).clamp(-lim, lim)
        self.theta, self.x = theta, x
        self._track()
        max_steps = net.config.max_steps
        truncated = reason is None and max_steps is not None and self.t >= max_steps
        return StepResult(net.observe(theta, x), reward, reason is not None, truncated, reason)

    def state(self) -> np.ndarray:
        """Global state ``[theta, theta_dot]`` as float32, shape ``(2N,)``."""
        return self.net.global_state(self.theta, self.x).to(torch.float32).cpu().numpy()

    def _track(self) -> None:
        if self.track_r:
            self.r_phase.append(float(self.net.order_parameter(self.theta)))
            self.r_freq.append(float(self.net.order_parameter(self.x)))

    def _vector(self, key: str, value: Any) -> Tensor:
        n = self.net.n_agents
        try:
            arr = np.asarray(
                value.detach().cpu() if isinstance(value, Tensor) else value, dtype=np.float64
            )
        except (TypeError, ValueError):
            raise ValueError(f"reset option {key!r} must be an array of {n} numbers") from None
        if arr.shape != (n,):
            raise ValueError(f"reset option {key!r} must have shape ({n},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"reset option {key!r} contains NaN or inf")
        return torch.as_tensor(arr, dtype=torch.float64)

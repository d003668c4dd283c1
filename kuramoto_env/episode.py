"""The episode core of every front-end: seeding, resets, steps, episode ends and autoreset.

:class:`EpisodeCore` holds what a batch of networks on one graph keeps between steps: one generator
per network, the natural frequencies ``omega (*B, N)`` and couplings ``K / N (*B, 1)``, and (for the
stateful front-ends) the state ``(theta, x)`` and the step counters. Every front-end calls it:

- the PettingZoo env and the single Gymnasium env with batch shape ``()``
  (:meth:`EpisodeCore.reset`, :meth:`EpisodeCore.step`);
- the native Gymnasium vector env with ``(B,)`` and next-step autoreset (the same two methods);
- the TorchRL env with ``(B,)``, stateless (its state travels in the tensordict): it calls the
  pure parts, :meth:`EpisodeCore.reset_state` and :meth:`EpisodeCore.advance`, on the state it is
  given.

Random draws. Everything is drawn on the CPU in float64 from the core's one generator (never the
global RNG) and then cast and moved, in this order:

1. ``seed(s)``: a new generator ``new_generator(s)``, then ``omega (*B, N)`` for every network
   (nothing with ``omega_seed``: the fixed ``omega``);
2. a reset of ``k`` networks (all ``B`` by default; batch order): a new ``omega (k, N)`` if
   ``resample_omega``, then :meth:`~kuramoto_env.KuramotoProblem.draw_conditions`: a grid's
   ``grid_event`` (held for the episode as a disturbance of the power balance,
   :mod:`kuramoto_env.events`), ``theta(0) (k, N)``, ``x(0) (k, N)`` (also for the first-order
   plant, whose ``x(0)`` is then ``omega``) and a fluctuation's frequency and phase (shapes
   ``(N,)`` for batch shape ``()``); reset options replace drawn values, they never change what
   is drawn;
3. a step in which at least one network moves, if ``noise_std > 0``: the disturbance
   ``w (*B, N)``.

So a full reset of ``B`` networks seeded ``s`` draws exactly
``network.sample_initial_state((B,), new_generator(s), omega)`` after ``omega``, and for ``B = 1``
every front-end gives the numbers of the single env seeded ``s``. (A sync vector env of Gymnasium
seeds its sub-env ``i`` with ``s + i`` instead: for ``B > 1`` the two differ.)
"""

from __future__ import annotations

import math
import numbers
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .actions import RESET_OPTIONS, reset_options
from .events import fluctuation
from .problem import KuramotoProblem, new_generator

__all__ = ["EpisodeCore", "StepOutput", "RESET_OPTIONS"]


def _one_thread_after_fork() -> None:
    torch.set_num_threads(1)


# A process forked after torch's intra-op thread pool has started (Gymnasium's ``async`` vector
# env forks its workers on Linux) inherits a pool whose threads do not exist in the child: its
# first parallel operation waits for them forever. The forked child runs torch on one thread
# instead, which never enters the pool (workers of a vector env are one process per core anyway).
os.register_at_fork(after_in_child=_one_thread_after_fork)


Mask = Tensor | np.ndarray | Sequence[bool] | None


@dataclass
class StepOutput:
    """What one step of a batch of networks returns (tensors on the network's device).

    Shapes: ``(*B, N)`` for the state and rewards, ``(*B,)`` for the flags and counters.
    """

    theta: Tensor
    """Phases after the step (clamped where the network diverged)."""
    x: Tensor
    """Frequencies after the step (clamped to ``+-divergence_threshold`` where it diverged)."""
    reward: Tensor
    """Per-agent rewards; the worst finite value where a reward was not finite."""
    terminated: Tensor
    """Bool: the network diverged in this step."""
    truncated: Tensor
    """Bool: the network reached ``max_steps`` (and did not diverge)."""
    steps: Tensor
    """int64: steps since the network's last reset."""
    reasons: list[str | None] | None = None
    """Why each network (batch flattened) terminated, ``None`` for the others; ``None`` if none
    did."""
    reset: Tensor | None = None
    """Bool: the network was reset in this step (next-step autoreset) instead of stepped."""

    @property
    def any_terminated(self) -> bool:
        """Whether some network terminated in this step (known without a host sync)."""
        return self.reasons is not None and any(r is not None for r in self.reasons)

    @cached_property
    def order_parameters(self) -> Tensor:
        """``r`` on the phases and on the frequencies, stacked: ``(2, *B)``."""
        return order_parameters(self.theta, self.x)


def order_parameters(theta: Tensor, x: Tensor) -> Tensor:
    """``[r(theta), r(x)]`` of every network, ``(2, *B)``, in one pass (:func:`order_parameter`).

    ``r(z) = |mean_j exp(i z_j)|``, the paper's ``N^-1 sqrt(sum_ij cos(z_j - z_i))``.
    """
    z = torch.stack([theta, x])
    return torch.hypot(torch.cos(z).mean(-1), torch.sin(z).mean(-1))


class EpisodeCore:
    """Seeding, resets, steps and episode ends of ``B`` networks (batch shape ``()`` or ``(B,)``).

    Args:
        network: the networks' constants and physics.
        batch_shape: ``()`` for one network, ``(B,)`` for ``B``.
        autoreset: Gymnasium's next-step autoreset in :meth:`step`: the step after a network
            terminated or was truncated resets it (reward 0, no flags) instead of stepping it.
        track_r: keep every network's ``r(theta)`` and ``r(x)`` since its reset (for rendering).

    Attributes:
        generator: the CPU generator of every draw.
        omega: natural frequencies ``(*B, N)`` in the network's dtype.
        coupling: ``K / N`` of each network, ``(*B, 1)``, from the float64 ``omega``.
        theta, x: the state ``(*B, N)`` of the stateful front-ends (``None`` before a reset).
        event_w: a grid event's disturbance ``(*B, N)`` (the amplitude of a fluctuation), or
            ``None``; ``event_freq``, ``event_phase``: ``(*B,)`` of a fluctuation, or ``None``.
        steps: ``(*B,)`` int64, steps since each network's reset.
    """

    def __init__(
        self,
        network: KuramotoProblem,
        batch_shape: tuple[int, ...] = (),
        autoreset: bool = False,
        track_r: bool = False,
    ) -> None:
        batch_shape = tuple(int(b) for b in batch_shape)
        if len(batch_shape) > 1 or any(b < 1 for b in batch_shape):
            raise ValueError(f"batch_shape must be () or (B,) with B >= 1, got {batch_shape}")
        self.net = network
        self.batch_shape = batch_shape
        self.size = math.prod(batch_shape)
        self.autoreset = autoreset
        self.track_r = track_r
        n, dev, dtype = network.n_agents, network.device, network.dtype
        self.omega = torch.zeros((*batch_shape, n), dtype=dtype, device=dev)
        self.coupling = torch.zeros((*batch_shape, 1), dtype=dtype, device=dev)
        self.theta: Tensor | None = None
        self.x: Tensor | None = None
        self.event_w: Tensor | None = None
        self.event_freq: Tensor | None = None
        self.event_phase: Tensor | None = None
        self.steps = torch.zeros(batch_shape, dtype=torch.int64, device=dev)
        self._pending = torch.zeros(batch_shape, dtype=torch.bool, device=dev)
        self._r_history: list[tuple[list[float], list[float]]] = [
            ([], []) for _ in range(self.size)
        ]
        self.seed(network.config.seed)

    # ------------------------------------------------------------------ seeding
    def seed(self, seed: int | None, mask: Mask = None) -> None:
        """A new generator from ``seed`` (``None``: OS entropy); ``omega`` redrawn from it.

        ``omega (*B, N)`` is drawn for the whole batch; only the networks in ``mask`` (all by
        default) take their rows (and their ``K``), so what is drawn does not depend on ``mask``.
        """
        if not (seed is None or _is_int(seed)):
            raise ValueError(f"seed must be an integer or None, got {seed!r}")
        self.generator = new_generator(seed)
        index = self._index(mask)
        omega64 = self.net.sample_omega(self.batch_shape, self.generator)
        self._set_omega(index, self._rows(omega64, index))

    # ------------------------------------------------------------------ pure parts
    def reset_state(
        self,
        theta: Tensor | None,
        x: Tensor | None,
        mask: Mask = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Initial states of the networks in ``mask``; the others keep ``(theta, x)``.

        Draws, for each network reset (see the module's draw order), a new ``omega`` if
        ``resample_omega``, then ``theta(0)`` and ``x(0)``; ``options`` then replace drawn values.
        ``omega`` and ``K`` of the reset networks change (:attr:`omega`, :attr:`coupling`) when
        ``omega`` is resampled or given.

        Args:
            theta: the current phases ``(*B, N)`` (``None``: zeros for the networks not reset).
            x: the current frequencies ``(*B, N)`` (likewise).
            mask: ``(*B,)`` bool, the networks to reset (all by default).
            options: ``"theta"``, ``"x"``, ``"omega"``: arrays or tensors of shape ``(N,)`` (every
                reset network) or ``(*B, N)`` (row ``i`` for network ``i``), finite; ``"x"`` only
                for the second-order plant. Unknown keys are ignored with a warning; ``None``
                values are ignored.

        Returns:
            ``(theta, x)``, each ``(*B, N)``, in the network's device and dtype.
        """
        net, cfg = self.net, self.net.config
        index = self._index(mask)
        given = self._options(options)
        if not index:
            zeros = self.omega.new_zeros(self.omega.shape)
            return (zeros if theta is None else theta), (zeros if x is None else x)
        shape = (len(index),) if self.batch_shape else ()
        omega64 = net.sample_omega(shape, self.generator) if cfg.resample_omega else None
        if "omega" in given:
            omega_rows = self._rows(given["omega"], index)
            self._set_omega(index, omega_rows.detach().to(device="cpu", dtype=torch.float64))
            omega_rows = net.to_physics(omega_rows)
        else:
            if omega64 is not None:
                self._set_omega(index, omega64.reshape(len(index), -1))
            omega_rows = self._rows(self.omega, index)
        # the event (a grid's), then theta(0) and x(0) (x(0) = omega for the first-order plant)
        cond = net.draw_conditions(shape, self.generator, omega_rows.reshape(*shape, -1))
        if cond.w is not None:
            self._set_event(index, cond)
        if "theta" in given:
            theta_rows = net.to_physics(self._rows(given["theta"], index))
        else:
            theta_rows = net.to_physics(cond.theta0.reshape(len(index), -1))
        if "x" in given:
            x_rows = net.to_physics(self._rows(given["x"], index))
        else:
            x_rows = net.to_physics(cond.x0.reshape(len(index), -1))
        return self._put(theta, index, theta_rows), self._put(x, index, x_rows)

    def disturbance(self, steps: Tensor) -> Tensor | None:
        """The event's disturbance of the step from ``steps`` (``(*B,)`` steps since each reset).

        ``None`` without an event; the held ``w (*B, N)`` of a trip or load step; a fluctuation
        sampled at ``t = steps dt`` (:func:`~kuramoto_env.events.fluctuation`).
        """
        if self.event_w is None:
            return None
        if self.event_freq is None or self.event_phase is None:
            return self.event_w
        t = self.net.config.dt * steps.to(self.event_w.dtype)
        return fluctuation(self.event_w, self.event_freq, self.event_phase, t)

    def noise(self) -> Tensor | None:
        """The disturbance of one step, ``w (*B, N)`` (``None`` without noise)."""
        if self.net.config.noise_std <= 0:
            return None
        return self.net.to_physics(self.net.draw_disturbance(self.batch_shape, self.generator))

    def advance(
        self, theta: Tensor, x: Tensor, u: Tensor, steps: Tensor, draw_noise: bool = True
    ) -> StepOutput:
        """One step of every network under the gains ``u (*B, N)`` (validated and clipped).

        The physics and reward of :meth:`KuramotoProblem.step_and_reward` (with this core's
        ``omega``, ``K`` and disturbance), then the episode end: a network whose state diverged
        (:meth:`KuramotoProblem.diverged`) terminates, its state is clamped to
        ``+-divergence_threshold`` (NaN to 0) and its non-finite rewards become the worst finite
        one, with a reason; a network that reaches ``max_steps`` is truncated.

        Args:
            theta: the phases ``(*B, N)``.
            x: the frequencies ``(*B, N)``.
            u: the gains ``(*B, N)``.
            steps: ``(*B,)`` int64, steps since each network's reset.
            draw_noise: draw the disturbance (``False``: none, and no draw, when no network
                moves in this step).
        """
        net = self.net
        w = self.noise() if draw_noise else None
        if w is None and net.config.noise_std > 0:
            w = torch.zeros_like(theta)  # no draw: nothing moves in this step
        event = self.disturbance(steps)
        if event is not None:
            w = event if w is None else event + w
        theta, x, reward = net.step_and_reward(theta, x, u, self.omega, self.coupling, w=w)
        bad = net.diverged(theta, x)
        steps = steps + 1
        max_steps = net.config.max_steps
        truncated = torch.zeros_like(bad) if max_steps is None else steps >= max_steps
        reasons = None
        if bool(bad.any() if self.batch_shape else bad):  # the one host sync of a step
            reasons = self._reasons(theta, x, bad)
            lim = net.config.divergence_threshold
            reward = net.sanitize_reward(reward)
            theta = torch.nan_to_num(theta, nan=0.0, posinf=lim, neginf=-lim)
            x = torch.nan_to_num(x, nan=0.0, posinf=lim, neginf=-lim).clamp(-lim, lim)
            truncated = truncated & ~bad
        return StepOutput(theta, x, reward, bad, truncated, steps, reasons)

    # ------------------------------------------------------------------ stateful front-ends
    def reset(
        self,
        seed: int | None = None,
        options: dict[str, Any] | None = None,
        mask: Mask = None,
    ) -> None:
        """Reset the networks in ``mask`` (all by default), reseeding them first if ``seed``.

        See :meth:`seed` and :meth:`reset_state`.
        """
        if seed is not None:
            self.seed(seed, mask)
        self.theta, self.x = self.reset_state(self.theta, self.x, mask, options)
        keep = None if mask is None else ~self._mask(mask)
        if keep is None:
            self.steps = torch.zeros_like(self.steps)
            self._pending = torch.zeros_like(self._pending)
        else:
            self.steps = torch.where(keep, self.steps, 0)
            self._pending = self._pending & keep
        if self.track_r:
            r = order_parameters(self.theta, self.x).reshape(2, -1).tolist()
            for i in self._index(mask):
                self._r_history[i] = ([r[0][i]], [r[1][i]])

    def step(self, u: Tensor) -> StepOutput:
        """Step every network under the gains ``u (*B, N)`` and keep the new state.

        With ``autoreset``, a network that terminated or was truncated in the previous step is
        reset instead (its reset draws come first, then the step's disturbance): its reward is 0,
        its flags ``False``, and ``reset`` marks it in the output.
        """
        theta, x = self._state("step")
        steps = self.steps
        pending = self._pending if self.autoreset and bool(self._pending.any()) else None
        if pending is not None:
            theta, x = self.reset_state(theta, x, pending)
            steps = torch.where(pending, 0, steps)
        moving = pending is None or not bool(pending.all())
        out = self.advance(theta, x, u, steps, draw_noise=moving)
        if pending is not None:
            keep = ~pending
            reasons = out.reasons
            if reasons is not None:
                flat = pending.reshape(-1).tolist()
                reasons = [None if p else r for p, r in zip(flat, reasons, strict=True)]
            out = StepOutput(
                torch.where(pending.unsqueeze(-1), theta, out.theta),
                torch.where(pending.unsqueeze(-1), x, out.x),
                torch.where(keep.unsqueeze(-1), out.reward, 0.0),
                out.terminated & keep,
                out.truncated & keep,
                torch.where(keep, out.steps, 0),
                reasons,
                pending,
            )
        self.theta, self.x, self.steps = out.theta, out.x, out.steps
        if self.autoreset:
            self._pending = out.terminated | out.truncated
        if self.track_r:
            r = out.order_parameters.reshape(2, -1).tolist()
            fresh = [False] * self.size if pending is None else pending.reshape(-1).tolist()
            for i, (phase, freq) in enumerate(self._r_history):
                if fresh[i]:
                    self._r_history[i] = ([r[0][i]], [r[1][i]])
                else:
                    phase.append(r[0][i])
                    freq.append(r[1][i])
        return out

    def order_parameters(self) -> Tensor:
        """``[r(theta), r(x)]`` of the current state, ``(2, *B)``."""
        return order_parameters(*self._state("order_parameters"))

    def info(self, out: StepOutput | None = None) -> dict[str, Any]:
        """The info of one network (batch shape ``()``) after ``out`` (or after the reset).

        ``"r_phase"`` and ``"r_frequency"``: ``r(theta)`` and ``r(x)`` as floats; ``"reason"``:
        why the episode terminated, if it did.
        """
        r = (self.order_parameters() if out is None else out.order_parameters).tolist()
        info: dict[str, Any] = {"r_phase": r[0], "r_frequency": r[1]}
        if out is not None and out.reasons is not None:
            info["reason"] = out.reasons[0]
        return info

    def r_history(self, index: int = 0) -> tuple[list[float], list[float]]:
        """``r(theta)`` and ``r(x)`` of network ``index`` since its reset (with ``track_r``)."""
        return self._r_history[index]

    def state_array(self) -> np.ndarray:
        """The global states ``[theta, theta_dot]``, float32 ``(*B, 2N)``."""
        return self.net.global_state(*self._state("state")).to(torch.float32).cpu().numpy()

    def observation_array(self) -> np.ndarray:
        """Observations ``(*B, N, obs_dim)`` of the current state as float32."""
        return self.net.observe(*self._state("observe")).to(torch.float32).cpu().numpy()

    # ------------------------------------------------------------------ helpers
    def _state(self, what: str) -> tuple[Tensor, Tensor]:
        """The current ``(theta, x)``; a clear error before the first reset."""
        if self.theta is None or self.x is None:
            raise RuntimeError(f"call reset() before {what}()")
        return self.theta, self.x

    def _mask(self, mask: Mask) -> Tensor:
        m = torch.as_tensor(np.asarray(mask.cpu() if isinstance(mask, Tensor) else mask))
        if m.dtype != torch.bool or tuple(m.shape) != self.batch_shape:
            raise ValueError(
                f"a reset mask must be bool of shape {self.batch_shape}, got {m.dtype} "
                f"{tuple(m.shape)}"
            )
        return m.to(self.net.device)

    def _index(self, mask: Mask) -> list[int]:
        if mask is None:
            return list(range(self.size))
        return torch.nonzero(self._mask(mask).reshape(-1).cpu()).reshape(-1).tolist()

    def _rows(self, value: Tensor, index: list[int]) -> Tensor:
        """Rows ``index`` of a ``(N,)`` or ``(*B, N)`` value, ``(len(index), N)``."""
        if value.dim() == 1:
            return value.expand(len(index), value.shape[-1])
        flat = value.reshape(self.size, value.shape[-1])
        return flat if len(index) == self.size else flat[index]

    def _put(self, base: Tensor | None, index: list[int], rows: Tensor) -> Tensor:
        """``base (*B, N)`` with rows ``index`` replaced by ``rows`` (zeros where ``base`` is None)."""
        shape = (*self.batch_shape, rows.shape[-1])
        if len(index) == self.size:
            return rows.reshape(shape)
        out = rows.new_zeros(shape) if base is None else base.clone()
        out.view(self.size, -1)[index] = rows
        return out

    def _set_event(self, index: list[int], cond) -> None:
        """The event of networks ``index`` from their drawn conditions (float64, CPU)."""
        net = self.net
        rows = len(index)

        def put(base: Tensor | None, value: Tensor) -> Tensor:
            value = net.to_physics(value.reshape(rows, -1))
            if base is None:
                base = value.new_zeros((*self.batch_shape, value.shape[-1]))
            out = self._put(base, index, value)
            return out

        self.event_w = put(self.event_w, cond.w)
        if cond.freq_hz is not None:
            self.event_freq = put(
                None if self.event_freq is None else self.event_freq[..., None], cond.freq_hz
            )[..., 0]
            self.event_phase = put(
                None if self.event_phase is None else self.event_phase[..., None], cond.phase
            )[..., 0]

    def _set_omega(self, index: list[int], omega64: Tensor) -> None:
        """``omega (len(index), N)`` (float64) for networks ``index``; their ``K`` recomputed."""
        net = self.net
        self.omega = self._put(self.omega, index, net.to_physics(omega64))
        self.coupling = self._put(self.coupling, index, net.coupling_over_n(omega64))

    def _options(self, options: dict[str, Any] | None) -> dict[str, Tensor]:
        options = reset_options(options)
        n, b = self.net.n_agents, self.batch_shape
        shapes = {(n,), (*b, n)}
        wanted = " or ".join(str(s) for s in sorted(shapes))
        given = {}
        for key, value in options.items():
            if key not in RESET_OPTIONS:
                warnings.warn(
                    f"reset option {key!r} is ignored; known options are {RESET_OPTIONS}",
                    stacklevel=5,
                )
                continue
            if value is None:
                continue
            try:  # a copy of an array (it may be read-only, e.g. a GridModel's theta_star)
                t = value if isinstance(value, Tensor) else torch.as_tensor(np.array(value, float))
            except (TypeError, ValueError):
                raise ValueError(f"reset option {key!r} must be an array of numbers") from None
            if not (t.is_floating_point() or t.dtype in (torch.int32, torch.int64)):
                raise ValueError(f"reset option {key!r} must be an array of numbers, got {t.dtype}")
            if tuple(t.shape) not in shapes:
                raise ValueError(
                    f"reset option {key!r} must have shape {wanted}, got {tuple(t.shape)}"
                )
            if not bool(torch.isfinite(t).all()):
                raise ValueError(f"reset option {key!r} contains NaN or inf")
            given[key] = t
        if "x" in given and self.net.config.plant == "first_order":
            raise ValueError(
                "reset option 'x' is not allowed for the first-order plant: its x(0) is omega"
            )
        return given

    def _reasons(self, theta: Tensor, x: Tensor, bad: Tensor) -> list[str | None]:
        n = self.net.n_agents
        theta, x = theta.detach().reshape(-1, n), x.detach().reshape(-1, n)
        return [
            self.net.divergence_reason(theta[i], x[i]) if is_bad else None
            for i, is_bad in enumerate(bad.reshape(-1).tolist())
        ]


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)

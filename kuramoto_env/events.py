r"""Initial conditions and the disturbance events that come with them, for every front-end and trainer.

A :class:`Conditions` holds ``S`` initial states and, on a power grid, the event each one carries
from ``t = 0`` (``KuramotoConfig.grid_event``), as a disturbance ``w`` added to the plant's input
(the swing equation's power balance, in p.u.)::

    trip         w_i = -P_g,i                    machine i (uniform over those with P_g > 0) loses
                                                 its mechanical power; it stays connected, with
                                                 its inertia; held
    load         w_i = -a,  a ~ U(low, high)     a load step at machine i's bus (i uniform); held
    fluctuation  w_i(t_k) = -a sin(2 pi f t_k + phi),  a ~ U(low, high), f ~ U(f_low, f_high) Hz,
                 phi ~ U(0, 2 pi)                a sustained sinusoidal load at machine i's bus,
                                                 held over each sampling period (zero mean)

Draw order (one generator, CPU, float64; :meth:`kuramoto_env.KuramotoProblem.draw_conditions`):
the event's machine, then its size (``load``, ``fluctuation``), then the initial phases, then the
initial frequencies, then (``fluctuation``) the frequencies and phases of the fluctuations, all
for the whole batch at each stage. The envs draw one :class:`Conditions` of their batch at every
reset; the trainers' splits (:mod:`kuramoto_env.tasks`) draw theirs the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import torch
from torch import Tensor

__all__ = ["Conditions", "draw_event", "fluctuation"]


def fluctuation(amplitude: Tensor, freq_hz: Tensor, phase: Tensor, t: Tensor) -> Tensor:
    """``amplitude sin(2 pi f t + phase)``: the fluctuating load's disturbance at times ``t``.

    ``amplitude`` is ``(*B, N)``, ``freq_hz`` and ``phase`` ``(*B,)``, ``t`` broadcastable to
    ``(*T, *B)`` (seconds); the result is ``(*T, *B, N)``. One formula for the envs (``t`` the
    time of each network's step) and the trainers (``t`` every sampling instant).
    """
    wave = torch.sin(2 * math.pi * freq_hz * t + phase)
    return wave[..., None] * amplitude


@dataclass
class Conditions:
    """``S`` initial conditions and their events (module docstring).

    Attributes:
        theta0: initial phases ``(S, N)`` (rad).
        x0: initial frequencies ``(S, N)`` (for the first-order plant: ``omega``).
        w: the event's disturbance ``(S, N)`` (held), or the amplitude of a fluctuation; ``None``
            without an event.
        machine: the event's machine ``(S,)`` (int64), ``None`` without an event.
        freq_hz, phase: the fluctuation's frequency (Hz) and phase (rad), ``(S,)`` each; ``None``
            for a held event.
    """

    theta0: Tensor
    x0: Tensor
    w: Tensor | None = None
    machine: Tensor | None = None
    freq_hz: Tensor | None = None
    phase: Tensor | None = None

    def __len__(self) -> int:
        return self.theta0.shape[0]

    @property
    def fluctuates(self) -> bool:
        """Whether the disturbance varies in time (a fluctuating load)."""
        return self.freq_hz is not None

    def head(self, n: int) -> Conditions:
        """The first ``n`` conditions."""
        return self[:n]

    def __getitem__(self, index) -> Conditions:
        """The conditions ``index`` (an int tensor, a slice) selects, along the first dimension."""
        values: list[Any] = [None if t is None else t[index] for t in self._values()]
        return Conditions(*values)  # theta0 and x0 are tensors, the others tensors or None

    def to(self, device=None, dtype=None) -> Conditions:
        """The conditions on ``device`` in ``dtype`` (the machines stay int64)."""

        def move(t: Tensor | None) -> Tensor | None:
            if t is None:
                return None
            return t.to(device=device) if not t.is_floating_point() else t.to(device, dtype)

        values: list[Any] = [move(t) for t in self._values()]
        return Conditions(*values)  # theta0 and x0 are tensors, the others tensors or None

    def disturbance(self, n_steps: int, dt: float) -> Tensor | None:
        """``w`` of every sampling period: ``(S, N)`` when held, ``(n_steps, S, N)`` when it varies.

        A fluctuation is sampled at ``t_k = k dt`` and held over period ``k`` (zero-order hold).
        """
        if self.w is None or self.freq_hz is None or self.phase is None:
            return self.w
        t = dt * torch.arange(n_steps, dtype=self.w.dtype, device=self.w.device)[:, None]
        return fluctuation(self.w, self.freq_hz, self.phase, t)

    def _values(self) -> list[Tensor | None]:
        return [getattr(self, f.name) for f in fields(self)]


def draw_event(
    grid,
    event: str,
    batch_shape: tuple[int, ...],
    generator: torch.Generator,
    low: float = 1.0,
    high: float = 5.0,
) -> tuple[Tensor, Tensor]:
    """The machine and disturbance of one event per network: ``(machine (*B,), w (*B, N))``, float64.

    ``"trip"``: the machine uniform over those with ``P_g > 0``, ``w_i = -P_g,i``; ``"load"`` and
    ``"fluctuation"`` (its amplitude): the machine uniform over all, then the size
    ``U(low, high)`` p.u., ``w_i = -size``. Drawn from ``generator`` (CPU) in that order.
    """
    n_agents = len(grid.power)
    if event == "trip":
        produced = torch.tensor(grid.machine_power, dtype=torch.float64)
        producers = torch.nonzero(produced > 0).squeeze(-1)
        machine = producers[torch.randint(len(producers), batch_shape, generator=generator)]
        size = produced[machine]
    elif event in ("load", "fluctuation"):
        machine = torch.randint(n_agents, batch_shape, generator=generator)
        draw = torch.rand(batch_shape, generator=generator, dtype=torch.float64)
        size = low + (high - low) * draw
    else:
        raise ValueError(f"event must be 'trip', 'load' or 'fluctuation', got {event!r}")
    w = -size[..., None] * torch.nn.functional.one_hot(machine, n_agents)
    return machine, w

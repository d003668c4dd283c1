"""One behaviour for bad input in every front-end: the checks of actions and reset options.

Every front-end (PettingZoo parallel and AEC, Gymnasium single and vector, TorchRL) hands its
actions to :func:`check_actions` (arrays) or :func:`check_action_tensor` (TorchRL's tensors) and
its reset options to :meth:`kuramoto_env.EpisodeCore.reset_state`, so the same mistake gives the
same one-line ``ValueError`` everywhere, naming the agent (``oscillator_i``), the network of a
batch and the key:

- an action that is not a number (a string, ``None``, a nested list of the wrong depth):
  ``action of agent 'oscillator_3' must be a number ...``;
- NaN or inf: ``action of agent 'oscillator_3' (network 1) is nan (NaN or inf)``;
- the wrong shape: ``actions must have shape (B, N), got ...``;
- a missing one: ``missing action for agent 'oscillator_3'``.

Finite actions outside ``[action_low, action_high]`` are clipped to the bounds, silently and in
every front-end (the spaces' documented behaviour).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "RESET_OPTIONS",
    "agent_name",
    "check_actions",
    "check_action_tensor",
    "check_agent_action",
    "reset_options",
]

RESET_OPTIONS = ("theta", "x", "omega")
"""Keys of the reset options: exact initial phases, frequencies and natural frequencies."""


def reset_options(options: Any, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    """``options`` as a new dict (``None``: empty); anything but a dict is a ``ValueError``.

    ``extra``: keys a front-end reads besides :data:`RESET_OPTIONS` (for the message).
    """
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(
            f"reset options must be a dict with keys among {RESET_OPTIONS + extra}, got "
            f"{type(options).__name__}"
        )
    return dict(options)


def agent_name(i: int) -> str:
    """The name of agent ``i`` in every front-end (PettingZoo's agent ids)."""
    return f"oscillator_{i}"


def _where(index: Sequence[int], batch_dims: int) -> str:
    agent = f"agent {agent_name(int(index[batch_dims]))!r}"
    if batch_dims == 0:
        return agent
    network = ", ".join(str(int(i)) for i in index[:batch_dims])
    return f"{agent} (network {network})"


def check_actions(action: Any, shape: tuple[int, ...], low: float, high: float) -> np.ndarray:
    """``action`` as float64 of ``shape`` (``(*B, N)``), finite, clipped to ``[low, high]``.

    Raises a one-line ``ValueError`` naming the agent for a non-numeric or non-finite entry, and
    the shapes for a wrong shape.
    """
    try:
        u = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        u = None
    if u is None or not _numeric(action):
        raise ValueError(f"actions must be numbers of shape {shape}, got {_short(action)}")
    if u.shape != shape:
        raise ValueError(f"actions must have shape {shape}, got {u.shape}")
    finite = np.isfinite(u)
    if not finite.all():
        index = np.argwhere(~finite)[0]
        value = u[tuple(index)]
        where = _where(index, len(shape) - 1)
        raise ValueError(f"action of {where} is {value} (NaN or inf)")
    return np.clip(u, low, high)


def check_agent_action(agent: str, action: Any, low: float, high: float) -> float:
    """One agent's action (a number or an array of shape ``(1,)``), finite, clipped."""
    try:
        arr = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape not in ((), (1,)) or not _numeric(action):
        raise ValueError(
            f"action of agent {agent!r} must be a number or shape (1,), got {_short(action)}"
        )
    value = float(arr.reshape(-1)[0])
    if not np.isfinite(value):
        raise ValueError(f"action of agent {agent!r} is {value} (NaN or inf)")
    return min(max(value, low), high)


def check_action_tensor(
    action: Tensor | None, shape: tuple[int, ...], low: float, high: float
) -> Tensor:
    """TorchRL's action ``(*B, N, 1)``: present, of ``shape``, real, finite; clipped, ``(*B, N)``.

    One host synchronisation (the finiteness test), as a step needs anyway.
    """
    if action is None:
        raise ValueError("missing action: the tensordict has no ('agents', 'action') entry")
    if not isinstance(action, Tensor) or not (action.is_floating_point() or _int_tensor(action)):
        raise ValueError(f"actions must be a real tensor of shape {shape}, got {_short(action)}")
    if tuple(action.shape) != shape:
        raise ValueError(f"actions must have shape {shape}, got {tuple(action.shape)}")
    if not bool(torch.isfinite(action).all()):
        bad = ~torch.isfinite(action.reshape(*shape[:-1]))
        index = bad.nonzero()[0].tolist()
        value = float(action.reshape(*shape[:-1])[tuple(index)])
        count = int(bad.sum())
        raise ValueError(
            f"action of {_where(index, len(shape) - 2)} is {value} (NaN or inf; {count} in the "
            "batch)"
        )
    return action.squeeze(-1).clamp(low, high)


def _numeric(value: Any) -> bool:
    """Numbers or arrays of numbers (not bools, strings or objects)."""
    if isinstance(value, Tensor):
        return value.is_floating_point() or _int_tensor(value)
    arr = np.asarray(value)
    return arr.dtype.kind in "fiu"


def _int_tensor(t: Tensor) -> bool:
    return not t.is_complex() and t.dtype != torch.bool and not t.is_floating_point()


def _short(value: Any) -> str:
    """A one-line description of ``value`` (arrays by type, shape and dtype)."""
    shape, dtype = getattr(value, "shape", None), getattr(value, "dtype", None)
    if shape is not None and dtype is not None:
        return f"{type(value).__name__} of shape {tuple(shape)} and dtype {dtype}"
    text = " ".join(repr(value).split())
    return text if len(text) <= 60 else text[:57] + "..."

"""One way to validate a configuration: its annotations, then its ranges, with a one-line error.

Every configuration of the package and of the trainers (``KuramotoConfig``, ``Task``,
``TrainConfig``, ``RLConfig``) is a frozen dataclass checked in ``__post_init__`` by these
functions; a bad value raises :class:`ConfigError` naming the field, the rule and the value, the
same message in every front-end and on the command line.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from typing import Any, Literal, get_args

__all__ = [
    "ConfigError",
    "is_int",
    "is_real",
    "check_fields",
    "require_positive",
    "require_non_negative",
    "require_finite",
    "require_count",
]


class ConfigError(TypeError, ValueError):
    """Bad configuration: an unknown key (a ``TypeError``) or a bad value (a ``ValueError``)."""


def is_int(value: Any) -> bool:
    """An integer, not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_real(value: Any) -> bool:
    """A real number, not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _matches(value: Any, kind: Any) -> bool:
    origin = typing.get_origin(kind)
    if origin is Literal:
        return value in get_args(kind)
    if origin in (typing.Union, types.UnionType):
        return any(_matches(value, k) for k in get_args(kind))
    if origin is not None:  # a parametrised container, e.g. dict[str, Any]
        return isinstance(value, origin)
    if kind is type(None):
        return value is None
    if kind is bool:
        return isinstance(value, bool)
    if kind is int:
        return is_int(value)
    if kind is float:
        return is_real(value)
    if kind is Any:
        return True
    return isinstance(value, kind)


def _describe(kind: Any) -> str:
    origin = typing.get_origin(kind)
    if origin is Literal:
        return f"one of {get_args(kind)}"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(k) for k in get_args(kind))
    if origin is not None:
        return f"a {origin.__name__}"
    if kind is int:
        return "an integer"
    if kind is float:
        return "a number"
    return "None" if kind is type(None) else f"a {kind.__name__}"


def check_fields(cfg: Any, skip: tuple[str, ...] = ()) -> None:
    """Check every field of the dataclass ``cfg`` against its annotation (``skip`` aside).

    Literals, unions, ``int``, ``float`` (finite; an integer value becomes a ``float``), ``bool``,
    containers and nested dataclasses; a mismatch raises :class:`ConfigError`.
    """
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        if f.name in skip:
            continue
        value, kind = getattr(cfg, f.name), hints[f.name]
        if dataclasses.is_dataclass(kind) and isinstance(kind, type):
            if not isinstance(value, kind):
                raise ConfigError(f"{f.name} must be a {kind.__name__}, got {type(value).__name__}")
            continue
        if not _matches(value, kind):
            raise ConfigError(f"{f.name} must be {_describe(kind)}, got {value!r}")
        if (kind is float or float in get_args(kind)) and value is not None and is_real(value):
            if not math.isfinite(value):
                raise ConfigError(f"{f.name} must be finite, got {value!r}")
            object.__setattr__(cfg, f.name, float(value))


def require_positive(cfg: Any, *names: str) -> None:
    """Each named field ``> 0``."""
    for name in names:
        if not getattr(cfg, name) > 0:
            raise ConfigError(f"{name} must be > 0, got {getattr(cfg, name)!r}")


def require_non_negative(cfg: Any, *names: str) -> None:
    """Each named field ``>= 0``."""
    for name in names:
        if not getattr(cfg, name) >= 0:
            raise ConfigError(f"{name} must be >= 0, got {getattr(cfg, name)!r}")


def require_finite(name: str, value: Any, low: float | None = None, strict: bool = False) -> None:
    """``value`` a finite number (``> low`` with ``strict``, ``>= low`` without; any if ``None``)."""
    ok = is_real(value) and math.isfinite(value)
    if ok and low is not None:
        ok = value > low if strict else value >= low
    if not ok:
        bound = "" if low is None else f" {'>' if strict else '>='} {low:g}"
        raise ConfigError(f"{name} must be a finite number{bound}, got {value!r}")


def require_count(name: str, value: Any, minimum: int) -> None:
    """``value`` an integer ``>= minimum``."""
    if not (is_int(value) and value >= minimum):
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")

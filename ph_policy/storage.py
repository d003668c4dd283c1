r"""Save and load any policy of :mod:`ph_policy` in one call.

:func:`save_policy` writes one ``torch.save`` file holding plain data only::

    {"format": "ph_policy.policy", "version": 1, "class": "PortHamiltonianController",
     "kwargs": {...}, "state_dict": {...}}

``kwargs`` is the policy's :meth:`constructor_args` (the communication graph as ``{"n", "edges"}``,
the dtype and activation as names; everything needed to rebuild the same architecture) and
``state_dict`` its tensors, moved to the CPU. :func:`load_policy` reads it with
``torch.load(..., weights_only=True)`` (no arbitrary object is ever unpickled), rebuilds the class
from ``kwargs`` and loads the ``state_dict`` strictly, so the loaded policy gives the same outputs.
A pH controller's ``kwargs`` hold its own step (``step_method``), so it loads with the step it was
built and trained with; a file written before the step was stored loads with ``"euler"``, the step
such files were run with.

Writes are atomic: a temporary file in the target's folder, flushed and fsynced, then renamed over
the target (``os.replace``), so an interrupted save leaves the old file or the new one, never a
partial one. Every problem with a file raises :class:`PolicyFileError` (a ``ValueError``) with a
one-line message that names the file.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from .baselines import (
    CentralisedMLP,
    ConstantGain,
    DecayingGain,
    DistributedGRU,
    DistributedMLP,
    Droop,
    ZeroGain,
)
from .controller import PortHamiltonianController, graph_from_record
from .shared import SharedPortHamiltonianController

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "POLICY_CLASSES",
    "PolicyFileError",
    "load_policy",
    "save_policy",
]

FORMAT = "ph_policy.policy"
"""The format tag of a policy file."""

FORMAT_VERSION = 1
"""The version of the policy file format that this code writes and reads."""

POLICY_CLASSES: dict[str, type[nn.Module]] = {
    cls.__name__: cls
    for cls in (
        PortHamiltonianController,
        SharedPortHamiltonianController,
        CentralisedMLP,
        DistributedMLP,
        DistributedGRU,
        ConstantGain,
        DecayingGain,
        ZeroGain,
        Droop,
    )
}
"""The classes :func:`save_policy` and :func:`load_policy` handle, by name."""


class PolicyFileError(ValueError):
    """A file that is missing, unreadable, or not a policy file of this format version."""


def save_policy(policy: nn.Module, path: str | os.PathLike) -> Path:
    """Write ``policy`` (class, constructor arguments, ``state_dict``) to ``path``, atomically.

    Args:
        policy: an instance of one of :data:`POLICY_CLASSES` (not of a subclass).
        path: the file to write (replaced if it exists); its folder must exist.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        TypeError: ``policy`` is not of a class in :data:`POLICY_CLASSES`.
        ValueError: a constructor argument that cannot be stored as plain data (e.g. an
            activation that is not a class of ``torch.nn``).
        FileNotFoundError: the folder of ``path`` does not exist.
    """
    name = type(policy).__name__
    if POLICY_CLASSES.get(name) is not type(policy):
        raise TypeError(f"save_policy cannot store a {name}; it stores {', '.join(POLICY_CLASSES)}")
    stored: Any = policy  # of a class of POLICY_CLASSES: each has constructor_args()
    kwargs = stored.constructor_args()
    _check_plain(kwargs, f"{name} argument")
    payload = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "class": name,
        "kwargs": kwargs,
        "state_dict": {k: v.detach().cpu() for k, v in policy.state_dict().items()},
    }
    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        raise FileNotFoundError(f"{path}: the folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        mask = os.umask(0)  # the mode a new file gets from the umask (the temp file is 0600)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_folder(folder)
    return path


def load_policy(path: str | os.PathLike, map_location=None) -> nn.Module:
    """Rebuild the policy saved by :func:`save_policy` in ``path``.

    Args:
        path: a file written by :func:`save_policy`.
        map_location: as for :func:`torch.load`; a device (``"cpu"``, ``"cuda:0"``,
            ``torch.device``) also moves the rebuilt policy there (default: the CPU).

    Returns:
        The policy, of the saved class, with the saved parameters and buffers.

    Raises:
        PolicyFileError: the file is missing, corrupt or truncated, holds objects other than
            plain data and tensors, is a torch file that is not a policy file (e.g. a plain
            ``state_dict`` or a training checkpoint), has another format version, names an unknown
            class, or its arguments or ``state_dict`` do not rebuild the class.
    """
    path = Path(path)
    if not path.is_file():
        raise PolicyFileError(f"{path}: no such policy file")
    if not zipfile.is_zipfile(path):
        raise PolicyFileError(
            f"{path}: not a torch file (truncated, damaged or another kind of file)"
        )
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        if "weights only load failed" in str(err).lower():
            raise PolicyFileError(
                f"{path}: refused, the file holds objects other than plain data and tensors "
                "(read with weights_only=True); it is not a policy file"
            ) from None
        raise PolicyFileError(f"{path}: not a readable torch file (corrupt or truncated)") from None
    except Exception:  # zip, pickle and storage errors of a damaged file
        raise PolicyFileError(f"{path}: not a readable torch file (corrupt or truncated)") from None
    if not isinstance(payload, dict):
        raise PolicyFileError(
            f"{path}: a torch file but not a policy file (it holds a {type(payload).__name__})"
        )
    if payload.get("format") != FORMAT:
        raise PolicyFileError(
            f"{path}: a torch file but not a policy file (a dict without the format tag "
            f"{FORMAT!r}, e.g. a plain state_dict or a training checkpoint)"
        )
    version = payload.get("version")
    if version != FORMAT_VERSION:
        raise PolicyFileError(
            f"{path}: policy file format version {version!r}; this ph_policy reads version "
            f"{FORMAT_VERSION}"
        )
    name = payload.get("class")
    cls = POLICY_CLASSES.get(name) if isinstance(name, str) else None
    if cls is None:
        raise PolicyFileError(
            f"{path}: unknown policy class {name!r}; known: {', '.join(POLICY_CLASSES)}"
        )
    kwargs, state = payload.get("kwargs"), payload.get("state_dict")
    if not isinstance(kwargs, dict) or not isinstance(state, dict):
        raise PolicyFileError(f"{path}: malformed policy file (kwargs or state_dict missing)")
    if issubclass(cls, PortHamiltonianController) and "step_method" not in kwargs:
        # files written before the controller carried its step ran with the Euler step
        kwargs = {**kwargs, "step_method": "euler"}
    try:
        policy = cls(**_rebuild_args(kwargs))
    except (TypeError, ValueError, KeyError) as err:
        raise PolicyFileError(f"{path}: cannot rebuild {name} from its arguments: {err}") from None
    try:
        policy.load_state_dict(state)
    except (RuntimeError, KeyError, TypeError) as err:
        detail = " ".join(str(err).split())
        raise PolicyFileError(f"{path}: the state_dict does not fit {name}: {detail}") from None
    if isinstance(map_location, (str, torch.device)):
        policy.to(map_location)
    return policy


def _rebuild_args(kwargs: dict) -> dict:
    """Constructor arguments from their plain form: graph, dtype and activation as objects."""
    out = dict(kwargs)
    if "adjacency" in out:
        out["adjacency"] = graph_from_record(out["adjacency"])
    if "dtype" in out:
        dtype = getattr(torch, str(out["dtype"]), None)
        if not isinstance(dtype, torch.dtype):
            raise ValueError(f"unknown dtype {out['dtype']!r}")
        out["dtype"] = dtype
    if "activation" in out:
        act = getattr(nn, str(out["activation"]), None)
        if not (isinstance(act, type) and issubclass(act, nn.Module)):
            raise ValueError(f"unknown activation {out['activation']!r}")
        out["activation"] = act
    return out


def _check_plain(value, where: str) -> None:
    """Raise ``ValueError`` unless ``value`` is plain data ``torch.load(weights_only=True)`` reads."""
    if value is None or isinstance(value, (bool, int, float, str, Tensor)):
        return
    if isinstance(value, (list, tuple)):
        for v in value:
            _check_plain(v, where)
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise ValueError(f"{where}: cannot store the dict key {k!r} (not a string)")
            _check_plain(v, f"{where} {k!r}")
        return
    raise ValueError(f"{where}: cannot store {type(value).__name__} {value!r:.60} as plain data")


def _fsync_folder(folder: Path) -> None:
    """Make the rename durable (POSIX; a no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)

"""Run folders shared by the trainers: atomic writes, strict JSON, checkpoints, and the checks.

A run folder holds:

- ``config.json``: the full configuration (:func:`train.config.config_to_json`);
- ``env.json``: the env the run trained on (:func:`train.config.run_env_config`), which
  :meth:`kuramoto_env.KuramotoConfig.from_json` turns back into the same network in any front-end;
- ``policy.pt``: the trained policy (:func:`ph_policy.save_policy`; load it with
  :func:`ph_policy.load_policy`);
- ``checkpoint.pt``: everything the remaining work depends on, and ``checkpoint.prev.pt``, the one
  before it;
- ``metrics.json``: the evaluation at the end.

Every write goes to a temporary file in the same folder, is fsynced, then renamed over the old file,
so an interrupted write never leaves a truncated file behind; the previous checkpoint is kept, so
one bad write never loses a run. Files are read with clear one-line errors that name the file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import signal
import sys
import tempfile
import threading
import zipfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "CONFIG_FILE",
    "ENV_FILE",
    "POLICY_FILE",
    "METRICS_FILE",
    "CHECKPOINT_FILE",
    "PREVIOUS_CHECKPOINT_FILE",
    "RunFileError",
    "atomic_write_bytes",
    "file_mode",
    "write_json",
    "read_json",
    "save_checkpoint",
    "load_checkpoint",
    "check_out",
    "check_writable",
    "check_device",
    "finished_run",
    "strict_json",
    "load_config",
    "start_run",
    "deferred_interrupt",
    "Interrupted",
]

CONFIG_FILE = "config.json"
ENV_FILE = "env.json"
POLICY_FILE = "policy.pt"
METRICS_FILE = "metrics.json"
CHECKPOINT_FILE = "checkpoint.pt"
PREVIOUS_CHECKPOINT_FILE = "checkpoint.prev.pt"


class RunFileError(ValueError):
    """A run folder or one of its files is missing, unreadable or corrupt (the message names it)."""


def file_mode() -> int:
    """The mode a new file gets from the process's umask (``0o666 & ~umask``), as ``open`` gives."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write_bytes(path: Path, write: Callable) -> None:
    """Write via ``write(fileobj)`` to a temp file in ``path``'s folder, fsync, then rename.

    The file gets the mode of the umask (a temporary file is created ``0600``).
    """
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def strict_json(value: Any) -> Any:
    """``value`` with every non-finite float replaced by ``None`` (JSON has no NaN or infinity)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict_json(v) for v in value]
    return value


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` as indented, key-sorted, strict JSON (``null`` for NaN), atomically."""
    text = json.dumps(strict_json(data), indent=2, sort_keys=True, allow_nan=False) + "\n"
    atomic_write_bytes(Path(path), lambda f: f.write(text.encode()))


def read_json(path: Path) -> Any:
    """Read a JSON file; a missing or corrupt file raises :class:`RunFileError` naming it."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise RunFileError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RunFileError(f"{path}: not a valid JSON file ({err})") from None


def save_checkpoint(folder: Path, state: dict) -> None:
    """``torch.save(state)`` to ``folder/checkpoint.pt`` atomically, keeping the previous one."""
    path = Path(folder) / CHECKPOINT_FILE
    if path.exists():
        os.replace(path, Path(folder) / PREVIOUS_CHECKPOINT_FILE)
    atomic_write_bytes(path, lambda f: torch.save(state, f))


def load_checkpoint(folder: Path, map_location: str | torch.device = "cpu") -> dict | None:
    """The checkpoint of ``folder`` (``None`` if there is none), read with ``weights_only=True``.

    Raises:
        RunFileError: the file is corrupt or not a checkpoint; the message names it and says how
            to resume from the previous checkpoint when there is one.
    """
    path = Path(folder) / CHECKPOINT_FILE
    if not path.exists():
        return None
    state, why = _read_checkpoint(path, map_location)
    if state is not None:
        return state
    prev = Path(folder) / PREVIOUS_CHECKPOINT_FILE
    if prev.exists():
        earlier, _ = _read_checkpoint(prev, map_location)
        if earlier is not None:
            print(
                f"warning: {path} is damaged ({why}); continuing from the previous checkpoint "
                f"{prev.name} (epoch {earlier['epoch']})",
                file=sys.stderr,
            )
            return earlier
    raise RunFileError(f"{path}: damaged checkpoint ({why}); no readable previous checkpoint")


def _read_checkpoint(path: Path, map_location) -> tuple[dict | None, str]:
    """``(state, "")`` of a readable checkpoint, else ``(None, why)`` in plain words."""
    if not zipfile.is_zipfile(path):
        return None, "not a complete torch file: truncated or overwritten"
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception:  # noqa: BLE001 - torch raises many kinds for a bad file
        return None, "torch cannot read it as plain data and tensors"
    if isinstance(state, dict) and "epoch" in state and "model" in state:
        return state, ""
    return None, "a torch file, but not a training checkpoint"


def finished_run(out: Path | None, ckpt: dict | None, total: int, unit: str, flag: str):
    """``(policy, metrics)`` of a finished run asked to resume with nothing left to do, else ``None``.

    Says so in one line on stderr (no evaluation is run again): a run at its last ``unit`` with
    its ``metrics.json`` is finished; ``flag`` extends it.
    """
    if out is None or ckpt is None or ckpt["epoch"] != total:
        return None
    if not (Path(out) / METRICS_FILE).exists():
        return None
    from ph_policy import load_policy

    print(
        f"{out}: the run is finished ({total} {unit}s); nothing to do: give a larger {flag} to "
        "extend it",
        file=sys.stderr,
    )
    return load_policy(Path(out) / POLICY_FILE), read_json(Path(out) / METRICS_FILE)


def check_device(device: str) -> None:
    """Raise ``ValueError`` unless ``device`` exists on this machine."""
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: CUDA is not available on this machine")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ValueError(f"device {device!r}: only {torch.cuda.device_count()} CUDA device(s)")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"device {device!r}: MPS is not available on this machine")


def check_out(out: Path, resume: bool) -> None:
    """Check that ``out`` can hold a run (before anything is written); ``ValueError`` if not.

    Without ``resume`` the folder must not hold a run already (nothing is overwritten); with it, it
    must hold one. The folder (or the nearest existing parent) must be a writable directory.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    holds_run = (out / CONFIG_FILE).exists()
    if resume and not holds_run:
        raise ValueError(f"--resume {out}: no run there ({CONFIG_FILE} missing)")
    if holds_run and not resume:
        raise ValueError(
            f"--out {out}: already holds a run; continue it with --resume {out} or choose "
            "another --out"
        )
    check_writable(out)


def check_writable(out: Path, flag: str = "--out") -> None:
    """``out`` (or its nearest existing parent) is a writable folder, else a one-line ``ValueError``.

    The message names ``flag``; called before any work that would write there.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{flag} {out}: exists and is not a folder")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {out}: {parent} is not a writable folder")
    try:  # the permission bits can say yes where the file system says no (/proc, read-only mounts)
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-check-"):
            pass
    except OSError as err:
        raise ValueError(f"{flag} {out}: cannot write there ({err.strerror or err})") from None


def load_config(out: str | os.PathLike, kind: type):
    """The configuration of the run in ``out``, which must be a ``kind`` (a clear error if not)."""
    from .config import config_from_json

    path = Path(out) / CONFIG_FILE
    cfg = config_from_json(read_json(path), source=str(path))
    if not isinstance(cfg, kind):
        raise RunFileError(f"{path}: holds a {type(cfg).__name__} run, not a {kind.__name__} one")
    return cfg


def start_run(out: Path | None, cfg: Any, resume: bool, resumable: Iterable[str]) -> dict | None:
    """Check everything, then write ``config.json`` and ``env.json``; return the checkpoint.

    Every check (device, folder, with ``resume`` the stored configuration and the checkpoint)
    happens before anything is written. A resumed run must have the stored configuration except
    for the ``resumable`` fields and the fields its policy never reads.
    """
    from .config import config_to_json, run_env_config

    check_device(cfg.env.device)
    if out is None:
        return None
    check_out(out, resume)
    ckpt = None
    if resume:
        old = load_config(out, type(cfg))
        skip = {*resumable, *cfg.unused_fields}
        diff = [
            f.name
            for f in dataclasses.fields(cfg)
            if f.name not in skip and getattr(old, f.name) != getattr(cfg, f.name)
        ]
        if diff:
            raise ValueError(
                f"--resume: {out} holds a run with another configuration ({diff} differ); "
                f"only {sorted(resumable)} may change"
            )
        ckpt = load_checkpoint(out, map_location=cfg.env.device)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / CONFIG_FILE, config_to_json(cfg))
    write_json(out / ENV_FILE, run_env_config(cfg).to_json())
    return ckpt


@contextlib.contextmanager
def deferred_interrupt():
    """Turn Ctrl-C into a flag (``flag["stop"]``) that a training loop reads at a safe point.

    The loop writes a checkpoint and stops there; a second Ctrl-C raises at once. Outside the main
    thread (where no signal handler can be set) Ctrl-C raises as usual.
    """
    flag = {"stop": False}
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum, frame):
        if flag["stop"]:
            raise KeyboardInterrupt
        flag["stop"] = True

    old = signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, old)


class Interrupted(KeyboardInterrupt):
    """Training was interrupted (Ctrl-C) after a checkpoint was written; ``str()`` says where."""

"""Run folders shared by the trainers: atomic writes, checkpoints, and the resume check.

A run folder holds ``config.json`` (the full configuration), ``checkpoint.pt`` (everything the
remaining work depends on, written atomically) and ``metrics.json`` at the end. Every write goes to
a temporary file in the same folder, is fsynced, then renamed over the old file, so an interrupted
write never leaves a truncated checkpoint behind: what a user saved is never lost.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

import torch

__all__ = [
    "CONFIG_FILE",
    "METRICS_FILE",
    "CHECKPOINT_FILE",
    "atomic_write_bytes",
    "write_json",
    "save_checkpoint",
    "prepare_out",
    "config_diff",
    "set_aside",
]

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.json"
CHECKPOINT_FILE = "checkpoint.pt"


def atomic_write_bytes(path: Path, write: Callable) -> None:
    """Write via ``write(fileobj)`` to a temp file in ``path``'s folder, fsync, then rename."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` as indented, key-sorted JSON, atomically."""
    text = json.dumps(data, indent=2, sort_keys=True) + "\n"
    atomic_write_bytes(path, lambda f: f.write(text.encode()))


def save_checkpoint(path: Path, state: dict) -> None:
    """``torch.save(state)`` to ``path``, atomically."""
    atomic_write_bytes(path, lambda f: torch.save(state, f))


def config_diff(old: dict, new: dict, skip: Iterable[str] = ()) -> list[str]:
    """The sorted names of the fields whose values differ between two configs, ``skip`` aside."""
    skip = set(skip)
    return sorted(k for k in set(old) | set(new) if k not in skip and old.get(k) != new.get(k))


def set_aside(out: Path, why: str) -> Path:
    """Rename the run folder ``out`` to ``<out>.stale-<k>`` (first free ``k``; nothing is deleted)."""
    k = 0
    while out.with_name(f"{out.name}.stale-{k}").exists():
        k += 1
    aside = out.with_name(f"{out.name}.stale-{k}")
    out.rename(aside)
    print(f"{out}: {why}; kept as .stale-{k}")
    return aside


def prepare_out(
    out: Path,
    cfg_dict: dict,
    resume: bool,
    normalise: Callable[[dict], dict],
    resumable: Iterable[str] = (),
    map_location: str | torch.device = "cpu",
) -> dict | None:
    """Create ``out``; refuse a folder holding another run; return the checkpoint to resume.

    Without ``resume``, a folder that already holds a run is an error (nothing is overwritten). With
    it, the stored configuration (read back through ``normalise``, which fills in defaults) must
    equal ``cfg_dict`` except for the ``resumable`` fields (settings that do not enter the
    arithmetic, such as the thread count); the checkpoint, if any, is returned.
    """
    out.mkdir(parents=True, exist_ok=True)
    cfg_path, ckpt_path = out / CONFIG_FILE, out / CHECKPOINT_FILE
    holds_run = cfg_path.exists() or ckpt_path.exists()
    if holds_run and not resume:
        raise ValueError(
            f"{out} already holds a run ({CONFIG_FILE} / {CHECKPOINT_FILE}); pass --resume to "
            "continue it or choose another --out"
        )
    if not holds_run:
        return None
    if cfg_path.exists():
        diff = config_diff(normalise(json.loads(cfg_path.read_text())), cfg_dict, resumable)
        if diff:
            raise ValueError(
                f"--resume: {out} holds a run with another configuration (fields differ: {diff})"
            )
    if not ckpt_path.exists():
        return None
    return torch.load(ckpt_path, map_location=map_location, weights_only=False)

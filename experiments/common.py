"""Helpers every experiment shares: cached results, worker processes, generated page blocks."""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Callable
from pathlib import Path

from train.runio import read_json, write_json

__all__ = [
    "cached",
    "in_processes",
    "replace_block",
    "relative_path",
    "aggregate",
    "fmt_range",
    "run_command",
]


def cached(path: Path, compute: Callable[[], dict]) -> dict:
    """The JSON in ``path``; computed by ``compute()`` and written there (atomically) if absent."""
    path = Path(path)
    if path.exists():
        return read_json(path)
    data = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, data)
    return data


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)  # one process per core


def in_processes(workers: int, job: Callable, items: list) -> None:
    """``job(item)`` for every item in ``workers`` processes (spawned), each taking the next."""
    if not items:
        return
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(workers, initializer=_one_thread) as pool:
        for _ in pool.imap_unordered(job, items, chunksize=1):
            pass


def replace_block(text: str, name: str, body: str) -> str:
    """``text`` with the block between ``<!-- BEGIN name -->`` and ``<!-- END name -->`` replaced.

    A page's generated blocks are rewritten, the prose around them kept; a missing block is
    appended.
    """
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    block = f"{begin}\n{body}\n{end}"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if pattern.search(text):
        return pattern.sub(lambda _: block, text)
    return text.rstrip() + f"\n\n{block}\n"


def relative_path(path: Path, out: Path) -> str:
    """``path`` relative to the folder of the page ``out`` (for its image links)."""
    try:
        return str(Path(path).resolve().relative_to(Path(out).resolve().parent))
    except ValueError:
        return str(path)


def aggregate(values: list[float | None]) -> tuple[float, float, float]:
    """Mean, min and max of the values that are not ``None`` (NaN when there is none)."""
    v = [x for x in values if x is not None]
    if not v:
        return math.nan, math.nan, math.nan
    return sum(v) / len(v), min(v), max(v)


def fmt_range(values: list[float | None], digits: int = 4) -> str:
    """``mean [min, max]`` of the values (just the mean for one), ``n/a`` for none."""
    mean, lo, hi = aggregate(values)
    if math.isnan(mean):
        return "n/a"
    f = f"{{:.{digits}g}}" if abs(mean) >= 1e4 or (0 < abs(mean) < 1e-3) else f"{{:.{digits}f}}"
    if len(values) < 2:
        return f.format(mean)
    return f"{f.format(mean)} [{f.format(lo)}, {f.format(hi)}]"


def run_command(job: Callable[[], list[Path]]) -> int:
    """Run an experiment's command: the files it wrote, one per line; errors in one line.

    A bad value exits with status 2 (``error: ...`` on stderr), Ctrl-C with 130 (what finished is
    kept: the same command continues).
    """
    from kuramoto_env import ConfigError

    try:
        paths = job()
    except KeyboardInterrupt:
        print("interrupted; run the same command again to continue", file=sys.stderr)
        return 130
    except (ValueError, ConfigError, FloatingPointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for path in paths:
        print(f"wrote {path}")
    return 0

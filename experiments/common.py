"""Helpers every experiment shares: cached results, parallel runs, generated page blocks."""

from __future__ import annotations

import functools
import math
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from train.runio import read_json, write_json

__all__ = [
    "cached",
    "ENGINES",
    "dispatch",
    "parallel",
    "replace_block",
    "relative_path",
    "aggregate",
    "fmt_range",
    "run_command",
    "GitRecorder",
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


ENGINES = ("processes", "ray")
"""How the independent runs of a plan are dispatched (:func:`dispatch`)."""


def parallel(workers: int, engine: str, n_items: int) -> bool:
    """Whether :func:`dispatch` is worth it: Ray always, processes for more than one of each."""
    return engine == "ray" or (workers > 1 and n_items > 1)


def dispatch(
    job: Callable,
    items: list,
    workers: int,
    engine: str = "processes",
    address: str | None = None,
    on_done: Callable | None = None,
) -> None:
    """``job(item)`` for every item, each in a worker with one torch thread; errors propagate.

    ``on_done(item)``, if given, is called here (in the calling process) as each item finishes,
    in the order they finish.

    ``engine="processes"``: ``workers`` local processes (spawned), each taking the next item.
    ``engine="ray"``: one Ray task per item (one CPU each): on a local Ray instance of ``workers``
    CPUs, or on the running cluster at ``address`` (e.g. ``"ray://head:10001"`` or ``"auto"``),
    whose workers get this repository on their path; the run folders must then be on a file
    system every node sees. The jobs are the plan's idempotent steps (a finished run is skipped, an
    interrupted one resumes from its checkpoint), so an interrupted dispatch resumes by running the
    command again, with either engine.
    """
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; choose one of {ENGINES}")
    if not items:
        return
    done = on_done or (lambda item: None)
    if engine == "ray":
        _on_ray(job, items, workers, address, done)
        return
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(workers, initializer=_one_thread) as pool:
        for item in pool.imap_unordered(functools.partial(_returning, job), items, chunksize=1):
            done(item)


def _returning(job: Callable, item):
    job(item)
    return item


def _ray_task(job: Callable, item):
    _one_thread()
    return job(item)


def _on_ray(job: Callable, items: list, workers: int, address: str | None, done: Callable) -> None:
    try:
        import ray
    except ImportError:
        raise ValueError("engine 'ray' needs ray: pip install ray") from None
    import os

    root = str(Path(__file__).resolve().parents[1])  # the repository: experiments/ is not installed
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
    started = not ray.is_initialized()
    if started:
        env = {"env_vars": {"PYTHONPATH": path}} if address is None else {"working_dir": root}
        if address is not None:
            env["excludes"] = ["runs/", ".venv/", ".git/", "site/", "docs/figures/"]
        ray.init(
            address=address,
            num_cpus=workers if address is None else None,
            runtime_env=env,
            include_dashboard=False,
            log_to_driver=False,
        )
    try:
        task = ray.remote(num_cpus=1)(_ray_task)
        pending = {task.remote(job, item): item for item in items}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            ray.get(ready)  # a job's error is raised here
            done(pending.pop(ready[0]))
    finally:
        if started:
            ray.shutdown()


class GitRecorder:
    """Commits a results folder's files as they are written (a plan's ``--commit``).

    ``recorder(paths, message)`` stages ``paths`` (git's ignore rules apply: a results folder's
    ``.gitignore`` keeps checkpoints and logs out) and commits only them, leaving anything else
    staged as it was; nothing is committed when they have not changed. A long study so leaves
    every finished run in the repository's history as it finishes, and survives the machine.
    """

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        top = self._git("rev-parse", "--show-toplevel", check=False)
        if top.returncode != 0:
            raise ValueError(f"--commit needs {self.folder} inside a git work tree")

    def _git(self, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        try:
            proc = subprocess.run(
                ["git", "-C", str(self.folder), *args], capture_output=True, text=True
            )
        except FileNotFoundError:
            raise ValueError("--commit needs git on the PATH") from None
        if check and proc.returncode != 0:
            raise ValueError(f"git {args[0]} failed: {proc.stderr.strip().splitlines()[-1]}")
        return proc

    def __call__(self, paths: list[Path], message: str) -> bool:
        """Commit ``paths`` (files or folders) with ``message``; whether a commit was made."""
        names = [str(Path(p).resolve()) for p in paths if Path(p).exists()]
        if not names:
            return False
        self._git("add", "--", *names)
        if self._git("diff", "--cached", "--quiet", "--", *names, check=False).returncode == 0:
            return False
        self._git("commit", "--quiet", "-m", message, "--", *names)
        return True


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

"""A quick side-by-side of policies on one registered task: ``python -m train compare``.

For a task of :mod:`kuramoto_env.tasks`, every policy is trained directly for every seed with a
small budget (the preset's recipe moved to the task, :func:`train.config.from_task`; by default
``grid`` for the grid tasks and ``study`` for the others, with ``--epochs``; a mini-batch
larger than the task's training split becomes the full batch), then read on the
task's *validation* split, beside the references of :func:`train.direct.references` (no control,
and the best constant gain or droop, chosen on that split too: a first look that favours the
reference, not the learned policies). The table gives each
policy's cost ``J`` (mean [min, max] over the seeds), the same relative to no control, and
``r(T)``. It is a first look in minutes, not the benchmark: the benchmark chooses its settings on
validation and reads its test split once (``make results``).
"""

from __future__ import annotations

import math
from pathlib import Path

from kuramoto_env.tasks import get_task

from .config import POLICIES, PRESETS, TrainConfig, from_task
from .direct import train
from .runio import check_writable, write_json

__all__ = ["compare", "compare_table"]


def _config(task: str, preset: str | None, policy: str, seed: int, epochs: int) -> TrainConfig:
    t = get_task(task)
    name = preset or ("grid" if t.env.plant == "swing" else "study")
    if name not in PRESETS:
        raise ValueError(f"unknown --preset {name!r}; choose one of {tuple(PRESETS)}")
    base = PRESETS[name]
    batch = base.batch_size if base.batch_size <= t.n_train else 0  # full batch if it is larger
    cfg = from_task(task, base=base, policy=policy, seed=seed, epochs=epochs, batch_size=batch)
    if t.n_val:  # read on the validation split, never on the test split
        cfg = cfg.replace(n_test=t.n_val, test_seed=t.split_seed("validation", seed))
    return cfg.replace(fine_check=False, hold_factor=1, val_every=max(1, epochs // 10))


def compare(
    task: str,
    policies: list[str],
    seeds: int = 2,
    epochs: int = 30,
    preset: str | None = None,
    out: str | Path | None = None,
    progress: bool = True,
) -> dict:
    """Train every policy for ``seeds`` seeds on ``task`` and read them on its validation split.

    Returns ``{"task", "split", "rows": {name: {"cost": [...], "r": [...]}}, "zero_gain",
    "reference"}``; with ``out``, also ``compare.json`` there (the folder is checked first).
    """
    for p in policies:
        if p not in POLICIES:
            raise ValueError(f"unknown policy {p!r}; choose among {POLICIES}")
    if not (isinstance(seeds, int) and seeds >= 1) or not (isinstance(epochs, int) and epochs >= 1):
        raise ValueError("--seeds and --epochs must be integers >= 1")
    if out is not None:
        check_writable(Path(out))
    t = get_task(task)
    rows: dict[str, dict] = {}
    refs: dict = {}
    for policy in policies:
        row = rows.setdefault(policy, {"cost": [], "r": [], "seconds": []})
        for seed in range(seeds):
            cfg = _config(task, preset, policy, seed, epochs)
            _, m = train(cfg, progress=progress)
            row["cost"].append(m["test_cost"])
            row["r"].append(m["r_final_test_mean"])
            row["seconds"].append(m["train_seconds"])
            if not refs:  # the references depend on the task and split only (seed 0's)
                refs = m
    result = {
        "task": t.name,
        "split": "validation" if t.n_val else "held-out (seed + 10,000)",
        "epochs": epochs,
        "seeds": seeds,
        "rows": rows,
        "zero_gain": {"cost": refs["zero_gain_test_cost"], "r": refs["zero_gain_r_test_mean"]},
        "reference": {
            "name": refs["reference"],
            "cost": refs["reference_test_cost"],
            "r": refs["reference_r_test_mean"],
        },
    }
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        write_json(Path(out) / "compare.json", result)
    return result


def _range(values: list[float], digits: str = ".4g") -> str:
    mean = sum(values) / len(values)
    if len(values) == 1:
        return f"{mean:{digits}}"
    return f"{mean:{digits}} [{min(values):{digits}}, {max(values):{digits}}]"


def compare_table(result: dict) -> str:
    """The result of :func:`compare` as a markdown table."""
    zero = result["zero_gain"]["cost"]

    def relative(cost: float) -> float:
        return cost / zero if zero > 0 and math.isfinite(zero) else math.nan

    ref = result["reference"]
    lines = [
        f"{result['task']}: {result['epochs']} epochs per run, {result['seeds']} seed(s), read "
        f"on the {result['split']} split (mean [min, max] over seeds)",
        "",
        "| policy | J | J / zero gain | r(T) |",
        "|---|---|---|---|",
        f"| zero gain | {zero:.4g} | 1 | {result['zero_gain']['r']:.4f} |",
        f"| {ref['name']} | {ref['cost']:.4g} | {relative(ref['cost']):.3g} | {ref['r']:.4f} |",
    ]
    for name, row in result["rows"].items():
        rel = [relative(c) for c in row["cost"]]
        lines.append(
            f"| {name} | {_range(row['cost'])} | {_range(rel, '.3g')} | {_range(row['r'], '.4f')} |"
        )
    return "\n".join(lines)

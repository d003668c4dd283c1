r"""Stronger grid references: a wider droop, droop plus an offset, a learned per-machine droop.

The grid tables (:mod:`experiments.grid.control`) compare the trained controllers with one
reference family: the uniform droop ``k_i = kappa S_i / (2 pi f_0 S_base)`` with ``kappa`` chosen
on validation from :data:`~experiments.grid.common.KAPPAS`. A trained controller that beats it may
only beat a weak reference. This script builds three stronger ones on each task, each chosen on
the task's **validation** split, and reads the **test** split once for the table:

``droop, wide``
    the uniform droop with ``kappa`` from :data:`WIDE_KAPPAS` (up to 5,000, where the largest
    value of the grid tables is 200);
``droop + offset``
    ``u_i = -k_i theta_i' + c S_i / S_base`` (plant input, p.u.; ``c`` from :data:`OFFSETS`, jointly
    with ``kappa`` from :data:`WIDE_KAPPAS`): droop plus a constant injection, the same fraction of
    every machine's rating, chosen for the task's events; an open-loop part that knows the events'
    sign and size on average;
``per-machine droop``
    ``k_i = k_i^0 exp(l_i)``, one learned factor per machine (``k_i >= 0`` for every value, so the
    controller stays passive and the passivity bound covers the loop), started at the chosen
    uniform droop ``k^0`` and trained on the task's training split with the ``grid`` preset's
    recipe (Adam, cosine schedule over :data:`EPOCHS` epochs, gradient clipping at 10, the epoch of
    lowest validation cost, checked every 10 epochs), its learning rate chosen on validation from
    :data:`~experiments.grid.common.LRS` with seed 0, then trained with seeds 0-2 (their training
    splits).

The cost is the task's ``J`` (:func:`train.metrics.grid_metrics`, the same number as the grid
tables), mean over the 256 test conditions; the per-machine droop row gives the mean over seeds and
``[min, max]``.

    python -m experiments.grid.references                                  # every grid task
    python -m experiments.grid.references --tasks grid39-trip-v1 --epochs 20   # a quick check
    python -m experiments.grid.references --page docs/grid_references.md       # the page's table
"""

from __future__ import annotations

import argparse
import copy
import math
import platform
import time
from pathlib import Path

import torch
from torch import Tensor, nn

from experiments.common import replace_block
from ph_policy import Droop

from .common import GRID_TASKS, KAPPAS, LRS, TRAIN_SEEDS, GridStudy

WIDE_KAPPAS = tuple(sorted(set(KAPPAS) | {300.0, 500.0, 1000.0, 2000.0, 5000.0}))
"""``kappa`` tried on validation by the wide droop (the grid tables' :data:`KAPPAS` and more)."""
OFFSETS = (-0.1, -0.03, -0.01, 0.0, 0.01, 0.03, 0.1, 0.3)
"""The offsets ``c`` tried (fractions of each machine's rating, p.u. on the machine's base)."""
EPOCHS = 100
"""Training epochs of the per-machine droop (the ``grid`` preset's)."""


class OffsetDroop(Droop):
    """Droop plus a constant injection: plant input ``-k_i y_i + c_i`` (``c_i`` in p.u.)."""

    def __init__(self, gains, offset):
        super().__init__(gains)
        self.register_buffer("offset", torch.as_tensor(offset, dtype=torch.float64))

    def policy(self, y: Tensor) -> Tensor:
        """``u_c = k y - c`` (the loop feeds ``-u_c`` to the plant)."""
        return self.gains.to(y)[:, None] * y - self.offset.to(y)[:, None]


class LearnedDroop(Droop):
    """Per-machine droop ``k_i = k_i^0 exp(l_i)`` with learned ``l_i`` (``k_i >= 0`` always)."""

    def __init__(self, gains):
        super().__init__(gains)
        self.log_factor = nn.Parameter(torch.zeros_like(self.gains))

    def policy(self, y: Tensor) -> Tensor:
        """``u_c = k y`` with the current ``k``."""
        return (self.gains * torch.exp(self.log_factor)).to(y)[:, None] * y

    def frozen(self) -> Droop:
        """The plain :class:`~ph_policy.Droop` of the current gains."""
        with torch.no_grad():
            return Droop(self.gains * torch.exp(self.log_factor))


def cost(study: GridStudy, policy, split: str = "validation") -> float:
    """Mean ``J`` over the split's conditions (``inf`` if not finite)."""
    cond = study.data.validation if split == "validation" else study.data.test
    c = float(study.metrics(policy, cond)["cost"].mean())
    return c if math.isfinite(c) else math.inf


def offset_droop(study: GridStudy, kappa: float, c: float) -> OffsetDroop:
    """:class:`OffsetDroop` of ``kappa`` (on ratings) and ``c`` (a fraction of each rating)."""
    grid = study.grid
    droop = Droop.from_kappa(grid, kappa)
    rating = torch.tensor(grid.rating_mva, dtype=torch.float64) / grid.base_mva
    return OffsetDroop(droop.gains, c * rating)


def train_policy(study: GridStudy, policy: nn.Module, seed: int, lr: float, epochs: int):
    """Train ``policy`` on seed ``seed``'s training split with the ``grid`` preset's recipe.

    Adam at ``lr`` with a cosine schedule over ``epochs``, gradients clipped at norm 10, the
    parameters of lowest validation cost kept (checked at the start, every 10 epochs and at the
    end). ``policy`` is trained in place; returns the kept copy (``policy.frozen()`` where the
    policy has one) and its validation cost.
    """

    def kept(p):
        return copy.deepcopy(p.frozen() if hasattr(p, "frozen") else p)

    torch.manual_seed(seed)
    train = study.conditions("train", seed)
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    best = (cost(study, kept(policy)), kept(policy))
    for epoch in range(1, epochs + 1):
        ro = study.rollout(policy, train)
        opt.zero_grad(set_to_none=True)
        ro.cost.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
        opt.step()
        sched.step()
        if epoch % 10 == 0 or epoch == epochs:
            candidate = kept(policy)
            c = cost(study, candidate)
            if c < best[0]:
                best = (c, candidate)
    return best[1], best[0]


def train_droop(study: GridStudy, k0: Tensor, seed: int, lr: float, epochs: int):
    """Per-machine droop from ``k0`` (:class:`LearnedDroop`) by :func:`train_policy`."""
    return train_policy(study, LearnedDroop(k0), seed, lr, epochs)


def task_references(name: str, epochs: int = EPOCHS) -> dict:
    """Every reference of task ``name``: the choices on validation and the test costs."""
    study = GridStudy.of(name)
    t0 = time.perf_counter()
    kappa, _ = study.choose_droop(KAPPAS)
    kappa_w, _ = study.choose_droop(WIDE_KAPPAS)
    pairs = {(k, c): cost(study, offset_droop(study, k, c)) for k in WIDE_KAPPAS for c in OFFSETS}
    kappa_o, c_o = min(pairs, key=pairs.get)
    k0 = Droop.from_kappa(study.grid, kappa_w).gains
    by_lr = {lr: train_droop(study, k0, TRAIN_SEEDS[0], lr, epochs) for lr in LRS}
    lr = min(by_lr, key=lambda v: by_lr[v][1])
    learned = {TRAIN_SEEDS[0]: by_lr[lr][0]}
    for seed in TRAIN_SEEDS[1:]:
        learned[seed] = train_droop(study, k0, seed, lr, epochs)[0]
    test = {
        "none": cost(study, Droop.from_kappa(study.grid, 0.0), "test"),
        "droop": cost(study, Droop.from_kappa(study.grid, kappa), "test"),
        "droop_wide": cost(study, Droop.from_kappa(study.grid, kappa_w), "test"),
        "droop_offset": cost(study, offset_droop(study, kappa_o, c_o), "test"),
        "per_machine": {s: cost(study, p, "test") for s, p in learned.items()},
    }
    spread = {
        s: float(p.gains.max() / p.gains.min()) for s, p in learned.items() if p.gains.min() > 0
    }
    return {
        "task": name,
        "kappa": kappa,
        "kappa_wide": kappa_w,
        "offset": (kappa_o, c_o),
        "lr": lr,
        "validation_by_lr": {lr_: v[1] for lr_, v in by_lr.items()},
        "gain_ratio": spread,
        "test": test,
        "seconds": time.perf_counter() - t0,
    }


def table(results: list[dict]) -> str:
    """The page's Markdown table of :func:`task_references`' results."""
    lines = [
        "| task | no control | droop (grid tables) | droop, wide | droop + offset | "
        "per-machine droop, mean [min, max] |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        t = r["test"]
        pm = list(t["per_machine"].values())
        k_o, c_o = r["offset"]
        lines.append(
            f"| {r['task']} | {t['none']:.4g} | {t['droop']:.4g} (kappa {r['kappa']:g}) | "
            f"{t['droop_wide']:.4g} (kappa {r['kappa_wide']:g}) | "
            f"{t['droop_offset']:.4g} (kappa {k_o:g}, c {c_o:g}) | "
            f"{sum(pm) / len(pm):.4g} [{min(pm):.4g}, {max(pm):.4g}] (lr {r['lr']:g}) |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(GRID_TASKS), choices=GRID_TASKS)
    parser.add_argument("--epochs", type=int, default=EPOCHS, help="per-machine droop's epochs")
    parser.add_argument("--page", default=None, help="write the table into this page's block")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = []
    for name in args.tasks:
        r = task_references(name, args.epochs)
        results.append(r)
        print(
            f"{name}: droop kappa {r['kappa']:g} (wide {r['kappa_wide']:g}), offset {r['offset']}, "
            f"per-machine lr {r['lr']:g} (validation {r['validation_by_lr']}), "
            f"largest k_i / smallest k_i {r['gain_ratio']}, test {r['test']}, "
            f"{r['seconds']:.0f} s",
            flush=True,
        )
    text = table(results)
    print(text)
    if args.page:
        machine = f"{platform.machine()}, torch {torch.__version__}, one thread"
        body = (
            f"Generated by `python -m experiments.grid.references --page {args.page}` "
            f"({machine}; per-machine droop: {args.epochs} epochs).\n\n{text}\n"
        )
        page = Path(args.page)
        old = page.read_text() if page.exists() else ""
        page.write_text(replace_block(old, "references", body))


if __name__ == "__main__":
    main()

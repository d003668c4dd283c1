"""Frequency control of a grid task: references, trained controllers, the guarantee.

For the task (default ``grid39-trip-v1``: IEEE 39-bus, one machine, uniform over the ten, loses its
mechanical power at ``t = 0``, small initial angle and frequency perturbations) the script

1. chooses the droop ``kappa`` on the validation set;
2. trains the pH controller and the distributed MLP directly, one run per seed (0, 1, 2), with
   Adam's learning rate chosen on validation from ``--lrs`` with the first seed;
3. prints the test metrics of no control, droop and the trained policies (mean over the test
   conditions; for the trained ones mean and [min, max] over the seeds), and each trained pH
   controller's certificate (``ph_policy.certificate``: its step, the measured ``y -> u`` gain
   against ``1/epsilon`` and the bound with its stored energy, ``dt max|lambda|``);
4. measures the closed-loop L2 gain ``w -> y`` of each loop (``train.metrics.swing_gain``: the
   lower bound of ``ph_policy.analysis.l2_gain``) against the passivity bound;
5. perturbs the weights (every parameter times 10, and fresh random pH controllers at
   ``init_scale`` 1 and 10) and simulates the test trips for ``4 T``, and the unforced loop from
   the test perturbations (``w = 0``), where ``S + H`` must not grow.

One thread, float64, CPU; about 40 minutes for the default task (its 100 epochs per run).

    python -m experiments.grid.control
    python -m experiments.grid.control --task grid39-load-v1 --epochs 60
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path

import torch

import ph_policy
from experiments.grid.common import GRID_TASKS, KAPPAS, LRS, TRAIN_SEEDS, GridStudy, perturbed


def table_row(name, values, spread=None):
    """A markdown row of test means (and their [min, max] over seeds)."""
    cells = []
    for key in ("cost", "deviation", "nadir_hz", "rocof_hz_s", "effort", "first_injection"):
        v = values[key]
        if spread is None:
            cells.append(f"{v:.4g}")
        else:
            lo, hi = spread[key]
            cells.append(f"{v:.4g} [{lo:.4g}, {hi:.4g}]")
    return f"| {name} | " + " | ".join(cells) + " |"


def robustness(study, policy, cond, unforced, n_steps, method, dt=None):
    """Finite/bounded fraction of the tripped runs, their largest deviation, and the unforced storage."""
    forced = study.simulate(policy, cond, n_steps, method, dt=dt)
    x = forced["x"]
    peak = x.abs().amax((0, -1))  # (S,)
    ok = torch.isfinite(peak) & (peak < 100.0)  # the envs' divergence threshold, rad/s
    free = study.simulate(policy, unforced, n_steps, method, disturbed=False, dt=dt)
    s = free["storage"]
    finite = torch.isfinite(s).all(0)
    last = x[-1].abs().amax(-1)
    return {
        "bounded": float(ok.double().mean()),
        "peak_hz": float(peak[ok].median() / (2 * math.pi)) if ok.any() else math.inf,
        "final_hz": float(last[ok].median() / (2 * math.pi)) if ok.any() else math.inf,
        "storage_finite": float(finite.double().mean()),
        "storage_peak": float((s.amax(0)[finite] / s[0][finite]).median())
        if finite.any()
        else math.inf,
        "storage_ratio": float((s[-1][finite] / s[0][finite]).median())
        if finite.any()
        else math.inf,
    }


_COLOURS = {"none": "0.5", "droop": "k", "ph": "tab:red", "distributed_mlp": "tab:blue"}
_LABELS = {"none": "no control", "droop": "droop", "ph": "pH", "distributed_mlp": "distributed MLP"}


def figures(study, test, kappa, trained, seeds, folder: Path) -> list[Path]:
    """Frequency after the first test trip per policy, and test-mean nadir against effort.

    The droop family is drawn at every ``kappa`` of ``experiments.grid.common.KAPPAS`` (a description of the
    family; ``kappa`` itself was chosen on validation).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    task = study.task
    folder.mkdir(parents=True, exist_ok=True)
    first = test.head(1)
    loops = [("none", None, study.policy("none"))]
    loops.append(("droop", None, study.policy("droop", kappa=kappa)))
    loops += [
        (name, seed, trained[(name, seed)]) for name in ("ph", "distributed_mlp") for seed in seeds
    ]
    m = study.inertia
    fig, (ax_coi, ax_max) = plt.subplots(1, 2, figsize=(10, 3.6))
    for name, seed, policy in loops:
        with torch.no_grad():
            x = study.rollout(policy, first, record=True).x[:, 0]  # (n + 1, N)
        t = study.dt * torch.arange(x.shape[0])
        coi = (x * m).sum(-1) / m.sum() / (2 * math.pi)
        label = _LABELS[name] if seed in (None, seeds[0]) else None
        if name == "droop":
            label = f"droop (kappa = {kappa:g})"
        kw = dict(color=_COLOURS[name], lw=1.2 if seed is None else 0.8, label=label)
        ax_coi.plot(t, coi, **kw)
        ax_max.plot(t, x.abs().amax(-1) / (2 * math.pi), **kw)
    ax_coi.set_ylabel("centre-of-inertia frequency deviation (Hz)")
    ax_max.set_ylabel("largest machine |frequency deviation| (Hz)")
    for ax in (ax_coi, ax_max):
        ax.set_xlabel("t (s)")
    ax_coi.legend(fontsize=7)
    fig.suptitle(
        f"{task.name}: the first test condition ({task.env.grid_event} at machine {int(test.machine[0])}); "
        "trained: every seed"
    )
    fig.tight_layout()
    trip = folder / f"grid_{task.name}_trip.png"
    fig.savefig(trip, dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 4))
    family = [(k, study.mean_metrics(study.policy("droop", kappa=k), test)) for k in KAPPAS]
    ax.plot(
        [v["effort"] for _, v in family],
        [v["nadir_hz"] for _, v in family],
        "k.--",
        lw=0.8,
        label="droop, every kappa",
    )
    ax.plot([], [], " ", label=f"(kappa = {kappa:g} chosen on validation)")
    for name in ("ph", "distributed_mlp"):
        pts = [study.mean_metrics(trained[(name, seed)], test) for seed in seeds]
        ax.plot(
            [p["effort"] for p in pts],
            [p["nadir_hz"] for p in pts],
            "o",
            color=_COLOURS[name],
            label=f"{_LABELS[name]} (one point per seed)",
        )
    ax.set_xscale("symlog", linthresh=1e-3)
    ax.set_xlabel("test-mean control effort  int |u|^2 dt  (p.u.^2 s)")
    ax.set_ylabel("test-mean frequency nadir (Hz)")
    ax.set_title(task.name)
    ax.legend(fontsize=7)
    fig.tight_layout()
    nadir = folder / f"grid_{task.name}_nadir_effort.png"
    fig.savefig(nadir, dpi=110)
    plt.close(fig)
    return [trip, nadir]


def print_certificates(study: GridStudy, policies: dict, iterations: int) -> dict:
    """Print and return :func:`ph_policy.certificate` of each trained pH controller ``{label: policy}``.

    Its own step, ``|y| = 1`` over the task's horizon: the measured ``y -> u`` gain against
    ``1/epsilon`` and against the bound with the stored energy, and ``dt max|lambda|``.
    """
    print(
        f"\nThe trained pH controllers' own map y -> u at their step, |y| = 1 over "
        f"{study.task.horizon:g} s (ph_policy.certificate): measured gain against 1/epsilon and "
        "against the bound with the stored energy H(xi0) - min H; dt max|lambda| of the "
        "linearisation at xi0\n"
    )
    print(
        "| controller | step | covered | measured gain | 1/epsilon | stored energy "
        "| bound with it | dt max\\|lambda\\| |"
    )
    print("|---|---|---|---|---|---|---|---|")
    certs = {}
    for label, policy in policies.items():
        c = ph_policy.certificate(policy, study.n_steps, study.dt, iterations=iterations)
        certs[label] = c.as_dict()
        print(
            f"| {label} | {c.step} | {'yes' if c.covered else 'no'} | {c.gain:.4g} "
            f"| {c.plain_bound:.4g} | {c.stored_energy:.4g} | {c.bound:.4g} "
            f"| {c.dt_stiffness:.3g} |"
        )
    return certs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="grid39-trip-v1", choices=GRID_TASKS)
    parser.add_argument("--epochs", type=int, default=None, help="default: the task's")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(TRAIN_SEEDS))
    parser.add_argument(
        "--lrs", type=float, nargs="+", default=list(LRS), help="Adam's lr, chosen on validation"
    )
    parser.add_argument("--gain-iterations", type=int, default=15)
    parser.add_argument("--robust-ics", type=int, default=64, help="test conditions for step 5")
    parser.add_argument("--fine", type=float, default=10.0, help="step factor of the fine check")
    parser.add_argument("--save", default=None, help="save the trained policies in this folder")
    parser.add_argument("--json", default=None, help="also write every number to this file")
    parser.add_argument(
        "--figures", default=None, help="write the trip and nadir-effort figures to this folder"
    )
    args = parser.parse_args()
    sys.stdout.reconfigure(line_buffering=True)  # every table line as it is measured
    torch.set_num_threads(1)
    # every row names the step it ran: the loop's warning about a step other than the
    # controller's own would only repeat it
    warnings.filterwarnings("ignore", message=r".* step; running it with '\w+' as told")
    t0 = time.perf_counter()
    study = GridStudy.of(args.task)
    task = study.task
    out = {"task": task.name, "seeds": args.seeds}

    kappa, val_costs = study.choose_droop()
    out["droop_validation"] = val_costs
    print(
        f"{task.name}: {task.env.grid}, {study.n_agents} machines, event {task.env.grid_event}, "
        f"T = {task.horizon:g} s at dt = {study.dt:g} s (RK4), beta = {task.env.beta:g}"
    )
    print(
        "droop on validation (J per kappa): "
        + ", ".join(f"{k:g}: {v:.4g}" for k, v in val_costs.items())
        + f"; chosen kappa = {kappa:g}"
    )

    test = study.data.test
    rows = {
        "none": study.mean_metrics(study.policy("none"), test),
        f"droop (kappa = {kappa:g})": study.mean_metrics(study.policy("droop", kappa=kappa), test),
    }
    trained = {}
    out["lr_validation"] = {}
    for name in ("ph", "distributed_mlp"):
        first = args.seeds[0]
        lr, lr_costs, chosen = study.choose_lr(name, args.lrs, args.epochs, seed=first)
        out["lr_validation"][name] = {"chosen": lr, "costs": lr_costs}
        print(
            f"  {name}: lr on validation (seed {first}; J of the kept epoch) "
            + ", ".join(f"{k:g}: {v:.4g}" for k, v in lr_costs.items())
            + f"; chosen lr = {lr:g}"
        )
        per_seed = []
        for seed in args.seeds:
            if seed == first:
                policy, info = chosen
            else:
                policy, info = study.train(name, seed, epochs=args.epochs, lr=lr)
            trained[(name, seed)] = policy
            if args.save:
                Path(args.save).mkdir(parents=True, exist_ok=True)
                ph_policy.save_policy(policy, Path(args.save) / f"{task.name}-{name}-{seed}.pt")
            per_seed.append(study.mean_metrics(policy, test))
            print(
                f"  trained {name} seed {seed}: best epoch {info['best_epoch']}, "
                f"validation J {min(info['validation'].values()):.4g}, test J "
                f"{per_seed[-1]['cost']:.4g} ({time.perf_counter() - t0:.0f} s)"
            )
        keys = per_seed[0].keys()
        mean = {k: sum(r[k] for r in per_seed) / len(per_seed) for k in keys}
        spread = {k: (min(r[k] for r in per_seed), max(r[k] for r in per_seed)) for k in keys}
        rows[name] = (mean, spread)
    out["test"] = {
        k: v if isinstance(v, dict) else {"mean": v[0], "spread": v[1]} for k, v in rows.items()
    }

    print(f"\nTest ({task.n_test} conditions; trained: mean [min, max] over seeds {args.seeds})\n")
    print(
        "| policy | J | int \\|theta'\\|^2 dt | nadir (Hz) | max RoCoF (Hz/s) | int \\|u\\|^2 dt "
        "| sum u at t = 0 (p.u.) |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, v in rows.items():
        print(table_row(name, v) if isinstance(v, dict) else table_row(name, *v))

    if args.figures:
        for path in figures(study, test, kappa, trained, args.seeds, Path(args.figures)):
            print(f"wrote {path}")

    # -------------------------------------------------------------- the controllers' own bound
    ph = {f"pH seed {seed}": pol for (name, seed), pol in trained.items() if name == "ph"}
    certs = print_certificates(study, ph, args.gain_iterations)
    out["certificates"] = certs

    # -------------------------------------------------------------- measured gains vs the bound
    print(
        f"\nClosed-loop L2 gain w -> y (rad/s per p.u.), |w| = 1 p.u. s^0.5 from the operating "
        f"point over {task.horizon:g} s; bound 1/min D = "
        f"{1 / float(study.damping.min()):.4g} (pH and droop loops)\n"
    )
    print("| loop | measured gain | bound (with storage released) |")
    print("|---|---|---|")
    gains = {}
    loops = [
        ("none", study.policy("none")),
        (f"droop kappa={kappa:g}", study.policy("droop", kappa=kappa)),
    ]
    loops += [(f"{n} seed {s}", p) for (n, s), p in trained.items()]
    s0 = args.seeds[0]
    loops += [
        (f"ph seed {s0} x10", perturbed(trained[("ph", s0)], 10.0)),
        (f"distributed_mlp seed {s0} x10", perturbed(trained[("distributed_mlp", s0)], 10.0)),
    ]
    for name, policy in loops:
        methods = ("euler", "discrete_gradient") if name.startswith("ph") else ("euler",)
        for method in methods:
            g = study.gain(policy, method, amplitude=1.0, iterations=args.gain_iterations)
            gains[f"{name} / {method}"] = g
            passive = not name.startswith("distributed_mlp")
            bound = f"{g['bound']:.4g}" if passive else "none (not passive)"
            label = f"{name} ({method} step)" if name.startswith("ph") else name
            print(f"| {label} | {g['gain']:.4g} | {bound} |")
    fine_dt = study.dt / args.fine
    n_fine = round(2.0 / fine_dt)
    for name, policy in loops[-2:]:
        method = "discrete_gradient" if name.startswith("ph") else "euler"
        g = study.gain(
            policy,
            method,
            n_steps=n_fine,
            dt=fine_dt,
            amplitude=1.0,
            iterations=max(1, args.gain_iterations // 2),
        )
        gains[f"{name} / {method} / dt {fine_dt:g}"] = g
        passive = not name.startswith("distributed_mlp")
        bound = f"{g['bound']:.4g}" if passive else "none (not passive)"
        print(f"| {name} ({method} step, dt = {fine_dt:g} s, 2 s) | {g['gain']:.4g} | {bound} |")
    out["gains"] = gains

    # -------------------------------------------------------------- perturbed weights
    n = min(args.robust_ics, task.n_test)
    sub = test.head(n)
    horizon = 4 * study.n_steps
    print(
        f"\nPerturbed weights: the {n} first test trips over {horizon * study.dt:g} s, and the same "
        "starts without disturbance (storage S + H)\n"
    )
    print(
        "| controller | step | bounded runs | median peak \\|x\\| (Hz) | median final \\|x\\| (Hz) "
        "| unforced: S + H finite | max S+H / S+H(0) | median S+H(end)/S+H(0) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    cases = []
    for seed in args.seeds:
        cases.append((f"pH trained seed {seed} x10", perturbed(trained[("ph", seed)], 10.0)))
    for scale in (1.0, 10.0):
        for seed in args.seeds:
            cases.append(
                (
                    f"pH random init_scale {scale:g} seed {seed}",
                    study.policy("ph", seed=seed, init_scale=scale),
                )
            )
    for seed in args.seeds:
        cases.append(
            (f"MLP trained seed {seed} x10", perturbed(trained[("distributed_mlp", seed)], 10.0))
        )
        cases.append(
            (
                f"MLP trained seed {seed} x(-1)",
                perturbed(trained[("distributed_mlp", seed)], -1.0),
            )
        )
    robust = {}
    for name, policy in cases:
        methods = ("euler", "discrete_gradient") if name.startswith("pH") else ("euler",)
        for method in methods:
            r = robustness(study, policy, sub, sub, horizon, method)
            robust[f"{name} / {method}"] = r
            print(
                f"| {name} | {method} | {r['bounded']:.0%} | {r['peak_hz']:.3g} | {r['final_hz']:.3g} "
                f"| {r['storage_finite']:.0%} | {r['storage_peak']:.3g} | {r['storage_ratio']:.3g} |"
            )
    out["robustness"] = robust

    fine_n = round(5.0 / fine_dt)
    print(
        f"\nThe same at a {args.fine:g}x finer step (dt = {fine_dt:g} s, plant RK4 and controller "
        f"discrete-gradient, 5 s): towards the continuous-time loop of the guarantee\n"
    )
    print(
        "| controller | bounded runs | median peak \\|x\\| (Hz) | median final \\|x\\| (Hz) "
        "| unforced: S + H finite | max S+H / S+H(0) | median S+H(end)/S+H(0) |"
    )
    print("|---|---|---|---|---|---|---|")
    fine = {}
    for name, policy in cases:
        method = "discrete_gradient" if name.startswith("pH") else "euler"
        r = robustness(study, policy, sub, sub, fine_n, method, dt=fine_dt)
        fine[name] = r
        print(
            f"| {name} | {r['bounded']:.0%} | {r['peak_hz']:.3g} | {r['final_hz']:.3g} "
            f"| {r['storage_finite']:.0%} | {r['storage_peak']:.3g} | {r['storage_ratio']:.3g} |"
        )
    out["robustness_fine"] = fine
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2, default=float)


if __name__ == "__main__":
    main()

"""The results plan of ``docs/results.md``: train what is missing, then write the tables.

``python -m train results --runs runs/results --out docs/results.md`` trains every run of
:data:`PLAN` whose folder lacks ``metrics.json`` (in :data:`PLAN`'s order of priority; an
interrupted run resumes from its checkpoint) and then rewrites the generated blocks of the markdown
file, the text between ``<!-- BEGIN name -->`` and ``<!-- END name -->``; the prose around them is
left as it is. A missing file is created with the blocks only. ``--no-train`` only reads the runs.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from kuramoto_env.graphs import TOPOLOGIES

from ..config import POLICIES, get_preset
from .figures import ensure_run, run_dir

__all__ = ["PLAN", "PRESET_PLANTS", "table", "write_results"]

PRESET_PLANTS = {
    "paper": ("second_order",),
    "paper_multi": ("second_order",),
    "benchmark": ("second_order", "first_order"),
}
"""The plants each preset is run on."""

POLICY_NAMES = {
    "ph": "pH (ours)",
    "centralised_mlp": "centralised MLP",
    "distributed_mlp": "distributed MLP",
    "gru": "distributed GRU",
}


def _plan() -> list[tuple[str, str, str, str]]:
    # Cheapest and most asked-for first: the pH rows of the paper's two protocols; the existing
    # paper baselines; then the sparse graphs (Watts-Strogatz, lattice: the RL comparison's
    # graphs) before the dense ones, whose runs cost 3-7x more per step.
    sparse, dense = ("watts_strogatz", "square_lattice"), ("erdos_renyi", "complete")
    baselines = POLICIES[1:]
    order = [(p, "second_order", t, "ph") for p in ("paper", "paper_multi") for t in TOPOLOGIES]
    order += [("paper", "second_order", t, p) for p in baselines for t in TOPOLOGIES]
    for topos in (sparse, dense):
        for plant in PRESET_PLANTS["benchmark"]:
            order += [("benchmark", plant, t, p) for t in topos for p in POLICIES]
        order += [("paper_multi", "second_order", t, p) for t in topos for p in baselines]
    assert (
        len(set(order))
        == len(order)
        == sum(len(PRESET_PLANTS[p]) * len(TOPOLOGIES) * len(POLICIES) for p in PRESET_PLANTS)
    )
    return order


PLAN = _plan()
"""Every run, as ``(preset, plant, topology, policy)``, in order of priority."""


def _load(runs: Path, preset, plant, topology, policy) -> dict | None:
    path = run_dir(runs, preset, policy, topology, plant) / "metrics.json"
    return json.loads(path.read_text()) if path.exists() else None


def _fmt_r(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.5f}"  # null: a metric that does not apply


def _fine(m: dict) -> str:
    v = m.get("r_final_test_mean_fine")
    return "n/a" if v is None else _fmt_r(v)  # null: discrete-time policy


def table(runs: Path, preset: str, plant: str) -> str:
    """The markdown table of one preset and plant: a row per topology and policy."""
    cfg = get_preset(preset)
    hold = cfg.hold_factor
    head = (
        f"| topology | policy | r(T) train | r(T) held-out mean | r(T) held-out min | "
        f"r({hold}T) held-out mean | control energy | train s | r(T) held-out at dt/10 |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for topo in TOPOLOGIES:
        for pol in POLICIES:
            m = _load(runs, preset, plant, topo, pol)
            name = POLICY_NAMES[pol]
            if m is None:
                rows.append(f"| {topo} | {name} | not run | | | | | | |")
                continue
            rows.append(
                f"| {topo} | {name} | {_fmt_r(m['r_final_train'])} | "
                f"{_fmt_r(m['r_final_test_mean'])} | {_fmt_r(m['r_final_test_min'])} | "
                f"{_fmt_r(m['r_hold_test_mean'])} | {m['control_energy']:.3g} | "
                f"{m['train_seconds']:.1f} | {_fine(m)} |"
            )
    notes = (
        f"\n\n{cfg.n_train} training initial condition(s), {cfg.n_test} held-out ones "
        f"(seed {cfg.resolved_test_seed(cfg.env)}), {cfg.epochs} epochs, T = {cfg.horizon:g}, "
        f"dt = {cfg.env.dt:.4g}, plant `{plant}`. r is on the {cfg.env.cost_on}; r(T) train is the minimum "
        "over the training initial conditions; control energy is the held-out mean of "
        "int_0^T |u|^2 dt; train s is the training loop's wall time on the shared 2-core machine; "
        "the last column simulates the same trained loop with a 10x smaller step (forward Euler, "
        "first 32 held-out conditions; n/a for the discrete-time GRU)."
    )
    return head + "\n".join(rows) + notes


def _one_ic_finding(runs: Path) -> str:
    """Held-out numbers of the pH controller: one training condition (paper) vs 32 (paper_multi)."""
    lines = [
        "| topology | paper: r(T) train | paper: held-out mean / min | paper: held-out r(5T) | "
        "paper_multi: held-out mean / min | paper_multi: held-out r(5T) |",
        "|---|---|---|---|---|---|",
    ]
    for topo in TOPOLOGIES:
        a = _load(runs, "paper", "second_order", topo, "ph")
        b = _load(runs, "paper_multi", "second_order", topo, "ph")

        def cells(m, train=False):
            if m is None:
                return ["not run", "not run"] + ([] if not train else ["not run"])
            out = [f"{m['r_final_test_mean']:.5f} / {m['r_final_test_min']:.5f}"]
            out.append(_fmt_r(m["r_hold_test_mean"]))
            return ([_fmt_r(m["r_final_train"])] if train else []) + out

        lines.append("| " + " | ".join([topo, *cells(a, True), *cells(b)]) + " |")
    return "\n".join(lines)


def _diagnostics(runs: Path) -> str:
    """Where the pH controller's effort comes from, per preset and topology (see ``diagnostics``)."""
    lines = [
        "| preset | topology | policy | u sign-flip rate | dt alpha max norm(K_i)^2 | max abs(b) | "
        "r(T) held-out | r(T) held-out at dt/10 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for preset in ("paper", "paper_multi"):
        for topo in TOPOLOGIES:
            for pol in ("ph", "distributed_mlp"):
                m = _load(runs, preset, "second_order", topo, pol)
                if m is None or "u_sign_flip_rate" not in m:
                    continue
                stiff = m["euler_stiffness"]
                stiff = "n/a" if stiff is None else f"{stiff:.3g}"
                bias = m["bias_max_abs"]
                bias = "n/a" if bias is None else f"{bias:.3g}"
                lines.append(
                    f"| {preset} | {topo} | {POLICY_NAMES[pol]} | {m['u_sign_flip_rate']:.3f} | "
                    f"{stiff} | {bias} | {_fmt_r(m['r_final_test_mean'])} | {_fine(m)} |"
                )
    return "\n".join(lines)


def _replace_block(text: str, name: str, body: str) -> str:
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    block = f"{begin}\n{body}\n{end}"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if pattern.search(text):
        return pattern.sub(lambda _: block, text)
    return text.rstrip() + f"\n\n{block}\n"


def write_results(
    runs: Path,
    out: Path,
    presets: list[str] | None = None,
    train_missing: bool = True,
    progress: bool = True,
    policies: list[str] | None = None,
    plants: list[str] | None = None,
    topologies: list[str] | None = None,
) -> Path:
    """Train the missing runs of :data:`PLAN`, then write the tables to ``out``.

    ``presets``, ``policies``, ``plants`` and ``topologies`` restrict which runs are trained (all
    when omitted).
    """
    runs, out = Path(runs), Path(out)
    wanted = set(PRESET_PLANTS) if not presets else set(presets)
    unknown = wanted - set(PRESET_PLANTS)
    if unknown:
        raise ValueError(f"unknown presets {sorted(unknown)}; choose from {tuple(PRESET_PLANTS)}")
    if train_missing:
        for preset, plant, topo, pol in PLAN:
            if (
                preset in wanted
                and (not policies or pol in policies)
                and (not plants or plant in plants)
                and (not topologies or topo in topologies)
            ):
                ensure_run(runs, preset, pol, topo, plant, progress=progress)
    text = out.read_text() if out.exists() else "# Results\n"
    for preset, plants in PRESET_PLANTS.items():
        for plant in plants:
            name = f"table {preset} {plant}"
            text = _replace_block(text, name, table(runs, preset, plant))
    text = _replace_block(text, "one-ic finding", _one_ic_finding(runs))
    text = _replace_block(text, "diagnostics", _diagnostics(runs))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return out

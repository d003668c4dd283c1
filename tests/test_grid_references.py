"""The stronger grid references: a learned per-machine droop stays passive and never ends worse on
validation than the uniform droop it starts from; the offset is a constant injection; every choice
reads validation."""

from __future__ import annotations

import pytest
import torch
from conftest import tiny_grid_task

import ph_policy
from experiments.grid import references as refs

TINY = "grid9-tiny-refs-v1"


@pytest.fixture
def tiny(monkeypatch):
    tiny_grid_task(monkeypatch, TINY)
    monkeypatch.setattr(refs, "WIDE_KAPPAS", (0.0, 5.0, 50.0))
    monkeypatch.setattr(refs, "KAPPAS", (0.0, 5.0))
    monkeypatch.setattr(refs, "OFFSETS", (-0.01, 0.0, 0.01))
    monkeypatch.setattr(refs, "LRS", (0.01, 0.1))
    return TINY


def test_learned_droop_is_passive_for_any_factor():
    k0 = torch.tensor([0.5, 1.0, 2.0], dtype=torch.float64)
    policy = refs.LearnedDroop(k0)
    y = torch.randn(4, 3, 1, dtype=torch.float64)
    torch.testing.assert_close(policy(y), ph_policy.Droop(k0)(y))  # starts at the uniform droop
    with torch.no_grad():
        policy.log_factor.copy_(torch.tensor([-30.0, 0.3, 8.0]))
    frozen = policy.frozen()
    assert bool((frozen.gains >= 0).all())
    torch.testing.assert_close(policy(y), frozen(y))


def test_offset_is_a_constant_injection():
    k = torch.tensor([1.0, 2.0], dtype=torch.float64)
    c = torch.tensor([0.1, -0.2], dtype=torch.float64)
    y = torch.randn(5, 2, 1, dtype=torch.float64)
    out = refs.OffsetDroop(k, c)(y) - ph_policy.Droop(k)(y)
    torch.testing.assert_close(out, -c[:, None].expand_as(out))  # the plant receives +c


def test_references_are_chosen_on_validation(tiny, monkeypatch):
    read = []
    cost = refs.cost

    def spy(study, policy, split="validation"):
        read.append(split)
        return cost(study, policy, split)

    monkeypatch.setattr(refs, "cost", spy)
    r = refs.task_references(tiny, epochs=3)
    first_test = read.index("test")
    assert all(s == "test" for s in read[first_test:])  # test is read only for the table
    study = refs.GridStudy.of(tiny)
    wide = {k: cost(study, ph_policy.Droop.from_kappa(study.grid, k)) for k in refs.WIDE_KAPPAS}
    assert r["kappa_wide"] == min(wide, key=wide.get)
    # the kept epoch includes the start: never worse on validation than the uniform droop
    assert min(r["validation_by_lr"].values()) <= wide[r["kappa_wide"]] + 1e-12
    assert len(r["test"]["per_machine"]) == 3
    assert "| " + tiny + " |" in refs.table([r])

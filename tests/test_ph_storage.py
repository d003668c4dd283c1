"""save_policy / load_policy: exact round trip of every policy class, atomic writes, clear errors."""

import os
import re

import networkx as nx
import pytest
import torch
from torch import nn

import ph_policy
from ph_policy import (
    CentralisedMLP,
    ConstantGain,
    DecayingGain,
    DistributedGRU,
    DistributedMLP,
    PolicyFileError,
    PortHamiltonianController,
    ZeroGain,
    load_policy,
    save_policy,
)
from ph_policy.storage import FORMAT, FORMAT_VERSION

GRAPH = nx.watts_strogatz_graph(7, 4, 0.3, seed=1)
N = GRAPH.number_of_nodes()

CASES = {
    "ph": lambda: PortHamiltonianController(
        GRAPH, seed=1, hamiltonian_kwargs={"bias": True, "amplitude": 2.0}
    ),
    "ph_mlp_f64": lambda: PortHamiltonianController(
        GRAPH,
        state_dim=3,
        hamiltonian="mlp",
        hamiltonian_kwargs={"hidden": 5},
        alpha_bound="schur",
        epsilon=0.5,
        dtype=torch.float64,
    ),
    "ph_decentralised": lambda: PortHamiltonianController(
        nx.to_numpy_array(GRAPH), hamiltonian="quadratic", decentralised=True, collatz_iters=3
    ),
    "central": lambda: CentralisedMLP(N, hidden=6, depth=1, activation=nn.ReLU),
    "dmlp": lambda: DistributedMLP(GRAPH, share_params=False, hidden=5, dtype=torch.float64),
    "gru": lambda: DistributedGRU(GRAPH, hidden=3),
    "const": lambda: ConstantGain(N, gain=-1.25),
    "schedule": lambda: DecayingGain(N, gain=3.0, tau=0.7),
    "zero": lambda: ZeroGain(N),
}


def perturbed(policy):
    """The policy with every parameter moved off its seeded value (the file must carry them)."""
    gen = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(0.1 * torch.randn(p.shape, generator=gen, dtype=torch.float64).to(p.dtype))
    return policy


def outputs(policy, gen):
    dtype = next(policy.parameters(), torch.zeros(())).dtype
    state = torch.randn(3, N, policy.state_dim, generator=gen, dtype=torch.float64).to(dtype)
    y = torch.randn(3, N, policy.input_dim, generator=gen, dtype=torch.float64).to(dtype)
    out = list(policy.step(state, y, 0.1))
    if not isinstance(policy, DistributedGRU):
        out += list(policy.dynamics(state, y))
    if isinstance(policy, PortHamiltonianController):
        out += list(policy.step(state, y, 0.5, method="discrete_gradient"))
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_round_trip_is_exact(case, tmp_path):
    policy = perturbed(CASES[case]())
    path = save_policy(policy, tmp_path / "policy.pt")
    assert path == tmp_path / "policy.pt" and path.is_file()
    loaded = load_policy(path)
    assert type(loaded) is type(policy)
    assert loaded.constructor_args().keys() == policy.constructor_args().keys()
    ref, got = policy.state_dict(), loaded.state_dict()
    assert ref.keys() == got.keys()
    for key in ref:
        assert ref[key].dtype == got[key].dtype and torch.equal(ref[key], got[key]), key
    for a, b in zip(
        outputs(policy, torch.Generator().manual_seed(0)),
        outputs(loaded, torch.Generator().manual_seed(0)),
        strict=True,
    ):
        assert torch.equal(a, b)
    # the same architecture: the communication pattern, and for the baselines the neighbourhoods
    if isinstance(policy, PortHamiltonianController):
        assert torch.equal(loaded.pattern, policy.pattern)
        assert loaded.decentralised == policy.decentralised
    if isinstance(policy, (DistributedMLP, DistributedGRU)):
        assert torch.equal(loaded.neigh.index, policy.neigh.index)
    assert os.listdir(tmp_path) == ["policy.pt"]  # no temporary file left behind


def test_save_replaces_and_map_location(tmp_path):
    path = tmp_path / "p.pt"
    save_policy(ConstantGain(N, 1.0), path)
    save_policy(CASES["gru"](), path)  # atomic replacement of the old file
    loaded = load_policy(str(path), map_location="cpu")
    assert isinstance(loaded, DistributedGRU)
    assert all(p.device.type == "cpu" for p in loaded.parameters())
    assert sorted(os.listdir(tmp_path)) == ["p.pt"]


def test_save_refuses_what_it_cannot_rebuild(tmp_path):
    with pytest.raises(TypeError, match="cannot store a Linear"):
        save_policy(nn.Linear(2, 2), tmp_path / "x.pt")

    class Custom(ConstantGain):
        pass

    with pytest.raises(TypeError, match="cannot store a Custom"):
        save_policy(Custom(N), tmp_path / "x.pt")

    class Act(nn.Module):
        def forward(self, x):
            return x

    with pytest.raises(ValueError, match="activation"):
        save_policy(CentralisedMLP(N, hidden=4, activation=Act), tmp_path / "x.pt")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        save_policy(ZeroGain(N), tmp_path / "missing" / "x.pt")
    assert os.listdir(tmp_path) == []


class _Marker:
    """Unpickling this would call _touch; a weights-only load must refuse it first."""

    touched = []

    def __reduce__(self):
        return (_touch, ())


def _touch():
    _Marker.touched.append(1)
    return "touched"


def _payload(**changes):
    policy = ZeroGain(N)
    out = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "class": "ZeroGain",
        "kwargs": policy.constructor_args(),
        "state_dict": {},
    }
    out.update(changes)
    return out


def _write_bad(path, kind):
    good = tmp_good = path.with_name("good.pt")
    save_policy(CASES["gru"](), tmp_good)
    if kind == "corrupt":
        path.write_bytes(b"this is not a torch file\n" * 10)
    elif kind == "truncated":
        data = good.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif kind == "state_dict":
        torch.save(CASES["gru"]().state_dict(), path)
    elif kind == "checkpoint":
        model = CASES["gru"]()
        opt = torch.optim.Adam(model.parameters())
        torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "epoch": 3}, path)
    elif kind == "tensor":
        torch.save(torch.zeros(3), path)
    elif kind == "version":
        torch.save(_payload(version=FORMAT_VERSION + 1), path)
    elif kind == "class":
        torch.save(_payload(**{"class": "PortHamiltonianNetwork"}), path)
    elif kind == "kwargs":
        torch.save(_payload(kwargs={"n_agents": 0}), path)
    elif kind == "state":
        torch.save(_payload(state_dict={"weight": torch.zeros(2)}), path)
    elif kind == "pickle":
        torch.save({"format": FORMAT, "version": FORMAT_VERSION, "obj": _Marker()}, path)
    good.unlink()


BAD = {
    "missing": "no such policy file",
    "corrupt": "not a torch file (truncated, damaged",
    "truncated": "not a torch file (truncated, damaged",
    "state_dict": "not a policy file",
    "checkpoint": "not a policy file",
    "tensor": "not a policy file",
    "version": f"format version {FORMAT_VERSION + 1}",
    "class": "unknown policy class 'PortHamiltonianNetwork'",
    "kwargs": "cannot rebuild ZeroGain",
    "state": "does not fit ZeroGain",
    "pickle": "weights_only",
}


@pytest.mark.parametrize("kind", list(BAD))
def test_bad_files_fail_clearly(kind, tmp_path):
    path = tmp_path / f"{kind}.pt"
    if kind != "missing":
        _write_bad(path, kind)
    with pytest.raises(PolicyFileError, match=re.escape(BAD[kind])) as err:
        load_policy(path)
    message = str(err.value)
    assert str(path) in message and "\n" not in message
    assert isinstance(err.value, ValueError)
    assert _Marker.touched == []


def test_load_reads_weights_only(tmp_path, monkeypatch):
    path = save_policy(CASES["ph"](), tmp_path / "p.pt")
    calls = []
    real = torch.load

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(ph_policy.storage.torch, "load", spy)
    load_policy(path)
    assert calls and all(c.get("weights_only") is True for c in calls)

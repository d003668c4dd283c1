"""Bad input gets the same one-line ValueError in every front-end (kuramoto_env.actions).

One table of cases (NaN, inf, a non-number, a wrong shape, a missing action, bad reset options),
run on PettingZoo parallel and AEC, Gymnasium single and vector and TorchRL.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

import kuramoto_env
from kuramoto_env.torchrl import KuramotoTorchEnv

N, B, BAD = 4, 2, 2  # agents, networks of the batched front-ends, the agent with the bad action


def _bad_value(kind):
    return {"nan": float("nan"), "inf": float("inf"), "string": "fast"}[kind]


class Parallel:
    def __init__(self):
        self.env = kuramoto_env.parallel_env(n_agents=N)

    def reset(self, options=None):
        return self.env.reset(seed=0, options=options)

    def step(self, kind):
        self.reset()
        actions = {a: np.array([1.0], dtype=np.float32) for a in self.env.agents}
        if kind == "missing":
            del actions[f"oscillator_{BAD}"]
        elif kind == "shape":
            actions[f"oscillator_{BAD}"] = np.ones(3)
        else:
            actions[f"oscillator_{BAD}"] = _bad_value(kind)
        self.env.step(actions)


class AEC:
    def __init__(self):
        self.env = kuramoto_env.env(n_agents=N)

    def reset(self, options=None):
        return self.env.reset(seed=0, options=options)

    def step(self, kind):
        self.reset()
        for _ in range(BAD):  # the agents before the bad one act
            self.env.step(np.array([1.0], dtype=np.float32))
        if kind == "missing":
            self.env.step(None)
        elif kind == "shape":
            self.env.step(np.ones(3))
        else:
            self.env.step(_bad_value(kind))


class Single:
    def __init__(self):
        self.env = gym.make("kuramoto/sync-v0", n_agents=N)

    def reset(self, options=None):
        return self.env.reset(seed=0, options=options)

    def step(self, kind):
        self.reset()
        if kind == "missing":
            self.env.step(None)
        elif kind == "shape":
            self.env.step(np.ones(N + 1))
        else:
            u = np.ones(N, dtype=object if kind == "string" else np.float64)
            u[BAD] = _bad_value(kind)
            self.env.step(u)


class Vector(Single):
    def __init__(self):
        self.env = gym.make_vec(
            "kuramoto/sync-v0", num_envs=B, vectorization_mode="vector_entry_point", n_agents=N
        )

    def step(self, kind):
        self.reset()
        if kind == "missing":
            self.env.step(None)
        elif kind == "shape":
            self.env.step(np.ones((B, N, 2)))
        else:
            u = np.ones((B, N), dtype=object if kind == "string" else np.float64)
            u[1, BAD] = _bad_value(kind)
            self.env.step(u)


class TorchRL:
    def __init__(self):
        self.env = KuramotoTorchEnv(num_envs=B, n_agents=N, seed=0)

    def reset(self, options=None):
        td = TensorDict({k: torch.as_tensor(v) for k, v in (options or {}).items()}, [])
        return self.env.reset(td.expand(B).clone() if options else None)

    def step(self, kind):
        td = self.env.reset()
        if kind == "missing":
            pass
        elif kind == "shape":
            td["agents", "action"] = torch.ones(B, N, 2)
        elif kind == "string":
            td["agents", "action"] = torch.ones(B, N, 1, dtype=torch.bool)
        else:
            u = torch.ones(B, N, 1)
            u[1, BAD] = _bad_value(kind)
            td["agents", "action"] = u
        self.env.step(td)


FRONT_ENDS = {"parallel": Parallel, "aec": AEC, "gym": Single, "vector": Vector, "torchrl": TorchRL}

ACTION_CASES = {
    "nan": rf"action of agent 'oscillator_{BAD}'.* is nan \(NaN or inf",
    "inf": rf"action of agent 'oscillator_{BAD}'.* is inf \(NaN or inf",
    "string": r"must be (a number|numbers|a real tensor)",
    "shape": r"(must have shape|must be a number or shape \(1,\))",
    "missing": r"(missing action|must be (a number|numbers))",
}


@pytest.mark.parametrize("front_end", FRONT_ENDS)
@pytest.mark.parametrize("case", ACTION_CASES)
def test_bad_actions_are_one_line_value_errors(front_end, case):
    fe = FRONT_ENDS[front_end]()
    with pytest.raises(ValueError, match=ACTION_CASES[case]) as err:
        fe.step(case)
    assert "\n" not in str(err.value)
    if case in ("nan", "inf") and front_end in ("vector", "torchrl"):
        assert "(network 1)" in str(err.value)  # the batched front-ends name the network


OPTION_CASES = {
    "not_a_dict": ([1, 2], r"reset options must be a dict"),
    "nan": ({"theta": [0.0, float("nan"), 0.0, 0.0]}, r"reset option 'theta' contains NaN"),
    "shape": ({"theta": [0.0, 0.0]}, r"reset option 'theta' must have shape"),
    "type": ({"x": ["a", "b", "c", "d"]}, r"reset option 'x' must be an array of numbers"),
}


@pytest.mark.parametrize("front_end", FRONT_ENDS)
@pytest.mark.parametrize("case", OPTION_CASES)
def test_bad_reset_options_are_one_line_value_errors(front_end, case):
    options, message = OPTION_CASES[case]
    if front_end == "torchrl" and case in ("not_a_dict", "type"):
        pytest.skip("TorchRL's reset options are tensordict entries (tensors)")
    fe = FRONT_ENDS[front_end]()
    with pytest.raises(ValueError, match=message) as err:
        fe.reset(options)
    assert "\n" not in str(err.value)


def test_torchrl_reset_entries_of_the_wrong_shape():
    env = KuramotoTorchEnv(num_envs=B, n_agents=N, seed=0)
    with pytest.raises(ValueError, match=r"state must have shape \(num_envs, 2 N\) = \(2, 8\)"):
        env.reset(TensorDict({"state": torch.zeros(B, N)}, [B]), set_state=True)
    with pytest.raises(ValueError, match="_reset must be a bool tensor"):
        env.reset(TensorDict({"_reset": torch.ones(B, 3, dtype=torch.bool)}, [B]))


def test_out_of_bounds_actions_are_clipped_in_every_front_end():
    """The same large action gives the same state everywhere (clipped, silently)."""
    high = 1e9
    par = Parallel()
    par.reset()
    par.env.step({a: np.array([high]) for a in par.env.agents})
    single = Single()
    single.reset()
    single.env.step(np.full(N, high))
    aec = AEC()
    aec.reset()
    for _ in range(N):
        aec.env.step(np.array([high]))
    want = par.env.state()
    np.testing.assert_allclose(single.env.unwrapped.state(), want, rtol=1e-6)
    np.testing.assert_allclose(aec.env.unwrapped.state(), want, rtol=1e-6)

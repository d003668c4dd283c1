"""PHPolicy: every policy through a rollout of a stand-in EnvBase and of KuramotoTorchEnv, state
reset by the primer, gradients through the rollout, and the ProbabilisticActor helper."""

import networkx as nx
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, InitTracker, TransformedEnv

from ph_policy import (
    CentralisedMLP,
    DistributedGRU,
    DistributedMLP,
    PortHamiltonianController,
)
from ph_policy.torchrl import PHPolicy, make_probabilistic_actor

N, B, OBS = 5, 3, 4
GRAPH = nx.cycle_graph(N)


class StandIn(EnvBase):
    """x' = -x + action (per agent), observation = [x, noise-free neighbour pad...]; differentiable."""

    batch_locked = True

    def __init__(self, dt=0.1):
        super().__init__(batch_size=[B])
        self.dt = dt
        self.observation_spec = Composite(
            agents=Composite(observation=Unbounded(shape=(B, N, OBS)), shape=(B, N)),
            x=Unbounded(shape=(B, N)),
            shape=(B,),
        )
        self.state_spec = Composite(x=Unbounded(shape=(B, N)), shape=(B,))
        self.action_spec = Composite(
            agents=Composite(action=Bounded(-10, 10, shape=(B, N, 1)), shape=(B, N)), shape=(B,)
        )
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded(shape=(B, N, 1)), shape=(B, N)), shape=(B,)
        )
        flag = Categorical(n=2, shape=(B, 1), dtype=torch.bool)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=(B,)
        )

    def _obs(self, x):
        return torch.stack([x, x.roll(1, -1), x.roll(-1, -1), torch.ones_like(x)], -1)

    def _reset(self, td):
        x = torch.linspace(-1, 1, N).expand(B, N).clone()
        return TensorDict(
            {
                "x": x,
                "agents": {"observation": self._obs(x)},
                "done": torch.zeros(B, 1, dtype=torch.bool),
                "terminated": torch.zeros(B, 1, dtype=torch.bool),
                "truncated": torch.zeros(B, 1, dtype=torch.bool),
            },
            [B],
        )

    def _step(self, td):
        x = td["x"]
        x = x + self.dt * (-x + x * td["agents", "action"].squeeze(-1))
        return TensorDict(
            {
                "x": x,
                "agents": {"observation": self._obs(x), "reward": -(x * x)[..., None]},
                "done": torch.zeros(B, 1, dtype=torch.bool),
                "terminated": torch.zeros(B, 1, dtype=torch.bool),
                "truncated": torch.zeros(B, 1, dtype=torch.bool),
            },
            [B],
        )

    def _set_seed(self, seed):
        return seed


def make_policy(kind):
    if kind == "ph":
        return PortHamiltonianController(GRAPH, seed=0, hamiltonian_kwargs={"bias": True})
    if kind == "ph_dg":
        return PortHamiltonianController(GRAPH, seed=0, hamiltonian_kwargs={"bias": True})
    if kind == "central":
        return CentralisedMLP(N, hidden=8)
    if kind == "dmlp":
        return DistributedMLP(GRAPH, hidden=8)
    if kind == "gru":
        return DistributedGRU(GRAPH, hidden=4)
    raise AssertionError(kind)


KINDS = ["ph", "ph_dg", "central", "dmlp", "gru"]


@pytest.mark.parametrize("kind", KINDS)
def test_rollout_stand_in(kind):
    pol = make_policy(kind)
    module = PHPolicy(pol, dt=0.1, method="discrete_gradient" if kind == "ph_dg" else "euler")
    env = TransformedEnv(StandIn(), InitTracker())
    env.append_transform(module.make_tensordict_primer(env))
    td = env.rollout(6, module)
    assert td["agents", "action"].shape == (B, 6, N, 1)
    assert td["agents", "ph_state"].shape == (B, 6, N, pol.state_dim)
    torch.testing.assert_close(td["agents", "action"], -td["agents", "ph_output"])
    # the state is carried: step k's state is step k-1's next state, and starts at the initial one
    torch.testing.assert_close(
        td["agents", "ph_state"][:, 1:], td["next", "agents", "ph_state"][:, :-1]
    )
    assert torch.all(td["agents", "ph_state"][:, 0] == 0)
    # the state of the policy is reproduced by stepping it by hand
    xi = pol.initial_state((B,))
    for k in range(6):
        y = td["agents", "observation"][:, k, :, :1]
        xi, u = pol.step(xi, y, 0.1, method=module.method)
        torch.testing.assert_close(u, td["agents", "ph_output"][:, k])
    # a second rollout starts from the reset state again
    td2 = env.rollout(6, module)
    torch.testing.assert_close(td2["agents", "action"], td["agents", "action"])


@pytest.mark.parametrize("kind", ["ph", "gru"])
def test_is_init_resets_state(kind):
    module = PHPolicy(make_policy(kind), dt=0.1)
    obs = torch.randn(B, N, OBS)
    state = torch.randn(B, N, module.policy.state_dim)
    td = TensorDict(
        {
            "agents": {"observation": obs, "ph_state": state},
            "is_init": torch.tensor([[True], [False], [True]]),
        },
        [B],
    )
    out = module(td.clone())
    ref = module(
        TensorDict({"agents": {"observation": obs, "ph_state": torch.zeros_like(state)}}, [B])
    )
    torch.testing.assert_close(out["agents", "action"][0], ref["agents", "action"][0])
    assert not torch.allclose(out["agents", "action"][1], ref["agents", "action"][1])


@pytest.mark.parametrize("kind", ["ph", "ph_dg"])
def test_structure_reused_without_grad_until_a_parameter_changes(kind):
    pol = make_policy(kind)
    module = PHPolicy(pol, dt=0.1, method="discrete_gradient" if kind == "ph_dg" else "euler")
    built = []
    fresh = pol.structure

    def counting():
        built.append(1)
        return fresh()

    pol.structure = counting
    xi = 0.5 * torch.randn(B, N, pol.state_dim)
    td = TensorDict({"agents": {"observation": torch.randn(B, N, OBS), "ph_state": xi}}, [B])

    def action():
        out = module(td.clone())
        y = td["agents", "observation"][..., :1]
        xi_next, u = pol.step(xi, y, 0.1, module.method, fresh())
        # what a structure built for this call gives
        assert torch.equal(out["agents", "ph_output"], u)
        assert torch.equal(out["next", "agents", "ph_state"], xi_next)
        return out["next", "agents", "ph_state"]

    with torch.no_grad():
        first = action()
        action()
        assert len(built) == 1  # one structure for both steps
        with torch.no_grad():
            pol.d.add_(0.5)  # an in-place update (an optimiser step) moves the version counter
        second = action()
        assert len(built) == 2 and not torch.equal(first, second)
        pol.load_state_dict({k: v + 0.1 for k, v in pol.state_dict().items()})
        action()
        assert len(built) == 3
    out = module(td.clone())  # with autograd the structure is built in the call's graph
    assert len(built) == 4 and out["agents", "action"].requires_grad


@pytest.mark.parametrize("kind", ["ph", "ph_dg", "dmlp"])
def test_gradients_through_rollout(kind):
    pol = make_policy(kind)
    module = PHPolicy(pol, dt=0.1, method="discrete_gradient" if kind == "ph_dg" else "euler")
    base = StandIn()
    env = TransformedEnv(base, module.make_tensordict_primer(base))
    td = env.rollout(5, module)
    td["next", "agents", "reward"].sum().backward()
    for name, p in pol.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    assert sum(p.grad.abs().sum() for p in pol.parameters()) > 0


def test_probabilistic_actor():
    pol = make_policy("ph")
    module = PHPolicy(pol, dt=0.1)
    actor = make_probabilistic_actor(module, init_log_std=-2.0)
    base = StandIn()
    env = TransformedEnv(base, module.make_tensordict_primer(base))
    from tensordict.nn import InteractionType, set_interaction_type

    with set_interaction_type(InteractionType.RANDOM):
        td = env.rollout(4, actor)
    assert td["agents", "action"].shape == (B, 4, N, 1)
    assert td["agents", "action_log_prob"].shape == (B, 4, N, 1)
    torch.testing.assert_close(td["agents", "loc"], -td["agents", "ph_output"])
    assert not torch.allclose(td["agents", "action"], td["agents", "loc"])
    td["agents", "action_log_prob"].sum().backward()
    scale = [m for m in actor.modules() if hasattr(m, "log_std")][0]
    assert scale.log_std.grad is not None and pol.G.grad is not None
    # deterministic mode gives the mean
    with set_interaction_type(InteractionType.DETERMINISTIC):
        td_det = env.rollout(4, actor)
    torch.testing.assert_close(td_det["agents", "action"], td_det["agents", "loc"])


def test_primer_keeps_the_group_shape_in_the_env_specs():
    module = PHPolicy(make_policy("ph"), dt=0.1)
    base = StandIn()
    env = TransformedEnv(base, module.make_tensordict_primer(base))
    spec = env.full_observation_spec
    assert spec["agents"].shape == (B, N)  # what a Collector preallocates from
    assert spec["agents", "ph_state"].shape == (B, N, module.policy.state_dim)
    assert torch.equal(
        env.reset()["agents", "ph_state"], torch.zeros(B, N, module.policy.state_dim)
    )
    other = PHPolicy(make_policy("ph"), dt=0.1, state_key=("team", "ph_state"))
    with pytest.raises(ValueError, match="no group"):
        other.make_tensordict_primer(base)


def test_bad_arguments():
    with pytest.raises(ValueError, match="dt"):
        PHPolicy(make_policy("ph"), dt=0.0)
    module = PHPolicy(make_policy("ph"), dt=0.1, y_index=OBS)
    with pytest.raises(ValueError, match="y_index"):
        module(TensorDict({"agents": {"observation": torch.zeros(B, N, OBS)}}, [B]))


kt = pytest.importorskip("kuramoto_env.torchrl")


@pytest.mark.parametrize("kind", KINDS)
def test_rollout_kuramoto_torch_env(kind):
    env = kt.KuramotoTorchEnv(num_envs=2, n_agents=N, topology=GRAPH, seed=0, max_steps=8)
    pol = make_policy(kind)
    module = PHPolicy(
        pol, dt=env.config.dt, method="discrete_gradient" if kind == "ph_dg" else "euler"
    )
    tenv = TransformedEnv(env, InitTracker())
    tenv.append_transform(module.make_tensordict_primer(env))
    td = tenv.rollout(8, module)
    assert td["agents", "action"].shape == (2, 8, N, 1)
    assert torch.isfinite(td["next", "agents", "reward"]).all()
    torch.testing.assert_close(
        td["agents", "ph_state"][:, 1:], td["next", "agents", "ph_state"][:, :-1]
    )


def test_make_probabilistic_actor_leaves_its_module_unchanged():
    pol = make_policy("ph")
    module = PHPolicy(pol, dt=0.1)
    keys = list(module.out_keys)
    first = make_probabilistic_actor(module, init_log_std=-2.0)
    second = make_probabilistic_actor(module, init_log_std=-1.0)
    assert module.action_key == ("agents", "action") and module.out_keys == keys
    td = TensorDict({"agents": {"observation": torch.randn(B, N, OBS)}}, [B])
    out = module(td.clone())
    assert ("agents", "action") in out.keys(True) and ("agents", "loc") not in out.keys(True)
    base = StandIn()
    env = TransformedEnv(base, module.make_tensordict_primer(base))
    from tensordict.nn import InteractionType, set_interaction_type

    with set_interaction_type(InteractionType.DETERMINISTIC):
        ref = env.rollout(4, module)
        for actor in (first, second):
            td = env.rollout(4, actor)
            torch.testing.assert_close(td["agents", "loc"], ref["agents", "action"])
            torch.testing.assert_close(td["agents", "action"], ref["agents", "action"])
    # both actors drive the same policy; each has its own scale
    for actor in (first, second):
        inner = [m for m in actor.modules() if isinstance(m, PHPolicy)]
        assert len(inner) == 1 and inner[0] is not module and inner[0].policy is pol
    scales = [[m for m in a.modules() if hasattr(m, "log_std")][0] for a in (first, second)]
    assert scales[0] is not scales[1]
    assert torch.all(scales[0].log_std == -2.0) and torch.all(scales[1].log_std == -1.0)
    with pytest.raises(TypeError, match="PHPolicy"):
        make_probabilistic_actor(pol)


def test_bad_replace_argument():
    with pytest.raises(TypeError, match="no argument"):
        PHPolicy(make_policy("ph"), dt=0.1).replace(action="x")


def _kuramoto(n_agents, low=-5.0, high=5.0):
    return kt.KuramotoTorchEnv(
        num_envs=4,
        n_agents=n_agents,
        topology="complete",
        seed=0,
        max_steps=6,
        action_low=low,
        action_high=high,
    )


@pytest.mark.parametrize("leaf", [False, True])
def test_tanh_normal_takes_the_bounds_of_the_action_spec(leaf):
    from tensordict.nn import InteractionType, set_interaction_type
    from torchrl.modules import TanhNormal

    base = _kuramoto(4)
    module = PHPolicy(PortHamiltonianController(nx.complete_graph(4), seed=0), dt=base.config.dt)
    env = TransformedEnv(base, InitTracker())
    env.append_transform(module.make_tensordict_primer(base))
    spec = env.action_spec[("agents", "action")] if leaf else env.action_spec
    actor = make_probabilistic_actor(
        module, init_log_std=0.5, spec=spec, distribution_class=TanhNormal
    )
    with torch.random.fork_rng(), set_interaction_type(InteractionType.RANDOM):
        torch.manual_seed(0)
        td = env.rollout(6, actor)
    a = td["agents", "action"]
    assert torch.isfinite(a).all() and a.abs().max() <= 5.0
    assert a.abs().max() > 1.0  # not squashed to [-1, 1]
    # explicit bounds (and other distribution arguments) are passed through and win over the spec
    actor = make_probabilistic_actor(
        module,
        init_log_std=0.5,
        spec=spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -2.0, "high": 2.0, "upscale": 3.0},
    )
    with torch.random.fork_rng(), set_interaction_type(InteractionType.RANDOM):
        torch.manual_seed(0)
        td = env.rollout(6, actor)
        dist = actor.get_dist(td[:, 0].clone())
    a = td["agents", "action"]
    assert a.abs().max() <= 2.0 and a.abs().max() > 1.0
    assert float(dist.upscale) == 3.0


def test_tanh_normal_needs_bounds():
    from torchrl.modules import TanhNormal

    module = PHPolicy(make_policy("ph"), dt=0.1)
    with pytest.raises(ValueError, match="bounded"):
        make_probabilistic_actor(
            module, spec=Unbounded(shape=(B, N, 1)), distribution_class=TanhNormal
        )
    low = -torch.ones(B, N, 1)
    low[0] = -2.0  # the networks of the batch have different bounds
    spec = Bounded(low=low, high=torch.ones(B, N, 1), shape=(B, N, 1))
    with pytest.raises(ValueError, match="differ"):
        make_probabilistic_actor(module, spec=spec, distribution_class=TanhNormal)


def test_controller_for_another_n_fails_clearly():
    env = _kuramoto(4)
    module = PHPolicy(PortHamiltonianController(nx.complete_graph(9), seed=0), dt=env.config.dt)
    with pytest.raises(ValueError, match=r"has 4 agents.*n_agents = 9"):
        module.make_tensordict_primer(env)
    td = env.reset()
    with pytest.raises(ValueError, match=r"has 4 agents.*n_agents = 9"):
        module(td)
    other = PHPolicy(make_policy("ph"), dt=0.1, observation_key=("agents", "obs"))
    with pytest.raises(ValueError, match="no such observation"):
        other.make_tensordict_primer(env)

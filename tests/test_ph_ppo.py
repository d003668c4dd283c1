"""PHPolicy in a stock TorchRL PPO step (Collector, GAE, ClipPPOLoss) on KuramotoTorchEnv.

The loss runs the actor in TorchRL's recurrent mode: PHPolicy replays each trajectory from its
stored state at t = 0 with the current parameters, so every parameter of the pH controller gets a
gradient, including A (J) and d (Lambda), which act on the output only through the state. A policy
that replays the stored states step by step (sequential mode) gives A and d none.
"""

import networkx as nx
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, TensorDictModule, set_interaction_type
from torchrl.collectors import Collector
from torchrl.envs import InitTracker, TransformedEnv
from torchrl.modules import MultiAgentMLP, set_recurrent_mode
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from kuramoto_env.torchrl import KuramotoTorchEnv
from ph_policy import DistributedGRU, DistributedMLP, PortHamiltonianController
from ph_policy.torchrl import PHPolicy, make_probabilistic_actor

N, B, T, EPISODE = 4, 4, 8, 6
GRAPH = nx.complete_graph(N)


def make_policy(kind):
    if kind in ("ph", "ph_dg"):
        return PortHamiltonianController(
            GRAPH, seed=0, hamiltonian_kwargs={"bias": True, "amplitude": 1.0}
        )
    if kind == "gru":
        return DistributedGRU(GRAPH, hidden=4)
    if kind == "dmlp":
        return DistributedMLP(GRAPH, hidden=8)
    raise AssertionError(kind)


class SequentialReplay(PHPolicy):
    """A PHPolicy that ignores the recurrent mode: the loss replays the stored states."""

    @property
    def recurrent_mode(self):
        return False


def make_setup(kind, module_cls=PHPolicy):
    base = KuramotoTorchEnv(num_envs=B, n_agents=N, topology="complete", seed=0, max_steps=EPISODE)
    method = "discrete_gradient" if kind == "ph_dg" else "euler"
    module = module_cls(make_policy(kind), dt=base.config.dt, method=method)
    env = TransformedEnv(base, InitTracker())
    env.append_transform(module.make_tensordict_primer(base))
    actor = make_probabilistic_actor(module, init_log_std=-1.0, spec=env.action_spec)
    critic = TensorDictModule(
        MultiAgentMLP(
            n_agent_inputs=base.network.obs_dim,
            n_agent_outputs=1,
            n_agents=N,
            centralized=True,
            share_params=True,
            depth=1,
            num_cells=16,
        ),
        in_keys=[("agents", "observation")],
        out_keys=[("agents", "state_value")],
    )
    return env, module, actor, critic


def ppo_step(kind, module_cls=PHPolicy):
    """Collect one batch, GAE, one ClipPPOLoss backward; return the policy and the batch."""
    with torch.random.fork_rng():
        torch.manual_seed(0)
        env, module, actor, critic = make_setup(kind, module_cls)
        collector = Collector(env, actor, frames_per_batch=B * T, total_frames=B * T)
        data = next(iter(collector))
        collector.shutdown()
        loss = ClipPPOLoss(actor_network=actor, critic_network=critic, entropy_coeff=0.01)
        loss.set_keys(
            reward=("agents", "reward"),
            action=("agents", "action"),
            sample_log_prob=("agents", "action_log_prob"),
            value=("agents", "state_value"),
            done=("agents", "done"),
            terminated=("agents", "terminated"),
        )
        loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
        shape = data.get(("next", "agents", "reward")).shape
        for key in ("done", "terminated"):  # root flags (B, T, 1) -> the agents' (B, T, N, 1)
            data.set(("next", "agents", key), data.get(("next", key)).unsqueeze(-1).expand(shape))
        with torch.no_grad():
            loss.value_estimator(
                data,
                params=loss.critic_network_params,
                target_params=loss.target_critic_network_params,
            )
        out = loss(data)
        (out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]).backward()
    return module.policy, actor, data


@pytest.mark.parametrize("kind", ["ph", "ph_dg", "gru"])
def test_ppo_gradient_reaches_every_parameter(kind):
    policy, actor, data = ppo_step(kind)
    assert data.batch_size == (B, T)
    assert data["is_init"][:, EPISODE].all()  # the batch crosses an episode boundary
    for name, p in policy.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name
    scale = [m for m in actor.modules() if hasattr(m, "log_std")][0]
    assert scale.log_std.grad.abs().sum() > 0


def test_sequential_replay_gives_j_and_lambda_no_gradient():
    """What the test above guards against: replaying the stored states leaves A and d untrained."""
    policy, _, _ = ppo_step("ph", module_cls=SequentialReplay)
    for name in ("A", "d"):
        grad = getattr(policy, name).grad
        assert grad is None or torch.all(grad == 0), name
    assert policy.G.grad.abs().sum() > 0


@pytest.mark.parametrize("kind", ["ph", "gru"])
def test_collected_means_are_reproduced_in_recurrent_mode(kind):
    """Before any update, the loss's replay gives the mean the collector's actor used."""
    with torch.random.fork_rng():
        torch.manual_seed(0)
        env, _, actor, _ = make_setup(kind)
        collector = Collector(env, actor, frames_per_batch=B * T, total_frames=B * T)
        data = next(iter(collector))
        collector.shutdown()
    with torch.no_grad(), set_recurrent_mode(True):
        replay = actor(data.clone())
    torch.testing.assert_close(replay["agents", "loc"], data["agents", "loc"])
    torch.testing.assert_close(
        replay["next", "agents", "ph_state"], data["next", "agents", "ph_state"]
    )


@pytest.mark.parametrize("kind", ["ph", "ph_dg", "gru", "dmlp"])
def test_recurrent_mode_reproduces_the_sequential_rollout(kind):
    env, module, _, _ = make_setup(kind)
    steps = 2 * EPISODE + 2
    with torch.no_grad():
        td = env.rollout(steps, module, break_when_any_done=False)
    assert td["is_init"][:, EPISODE].all() and td["is_init"][:, 2 * EPISODE].all()
    # the stored states after t = 0 are not read: scramble them
    scrambled = td.clone()
    state = scrambled.get(("agents", "ph_state"))
    state[:, 1:] = torch.randn_like(state[:, 1:])
    with torch.no_grad(), set_recurrent_mode(True):
        replay = module(scrambled)
    for key in (("agents", "action"), ("agents", "ph_output"), ("next", "agents", "ph_state")):
        torch.testing.assert_close(replay[key], td[key])
    # a window that starts inside an episode starts from its stored state
    with torch.no_grad(), set_recurrent_mode(True):
        window = module(td[:, 3 : 3 + EPISODE].clone())
    torch.testing.assert_close(
        window["agents", "action"], td["agents", "action"][:, 3 : 3 + EPISODE]
    )


def test_recurrent_mode_follows_torchrl_convention():
    pol = make_policy("ph")
    seq = PHPolicy(pol, dt=0.1)
    rec = PHPolicy(pol, dt=0.1, default_recurrent_mode=True)
    assert not seq.recurrent_mode and rec.recurrent_mode
    with set_recurrent_mode(True):
        assert seq.recurrent_mode
    with set_recurrent_mode(False):
        assert not rec.recurrent_mode
    with pytest.raises(RuntimeError, match="set_recurrent_mode"):
        seq.recurrent_mode = True
    # default_recurrent_mode=True replays a [B, T] batch without the context manager
    obs = torch.randn(2, 5, N, 3)
    td = TensorDict({"agents": TensorDict({"observation": obs}, [2, 5, N])}, [2, 5])
    with set_recurrent_mode(True):
        ref = seq(td.clone())
    torch.testing.assert_close(rec(td.clone())["agents", "action"], ref["agents", "action"])
    # recurrent mode needs a time dimension
    flat = TensorDict({"agents": TensorDict({"observation": obs[0, 0]}, [N])}, [])
    with pytest.raises(ValueError, match="time dimension"):
        rec(flat)


def test_deterministic_actor_in_recurrent_mode_is_the_module():
    env, module, actor, _ = make_setup("ph")
    with torch.no_grad():
        td = env.rollout(5, module)
    with torch.no_grad(), set_recurrent_mode(True):
        with set_interaction_type(InteractionType.DETERMINISTIC):
            out = actor(td.clone())
    torch.testing.assert_close(out["agents", "action"], td["agents", "action"])

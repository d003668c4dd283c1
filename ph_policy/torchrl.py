r"""TorchRL integration: the pH controller (or any baseline) as a stateful ``TensorDictModule``.

:class:`PHPolicy` wraps any policy with the closed-loop interface of :mod:`ph_policy` (the
:class:`~ph_policy.PortHamiltonianController` or a baseline of :mod:`ph_policy.baselines`) for a
TorchRL multi-agent env with the ``"agents"`` group (e.g. ``kuramoto_env.torchrl.KuramotoTorchEnv``):

==================================  ============================================================
read ``("agents", "observation")``  ``(*B, N, obs_dim)``; the controller input ``y_i`` is the
                                    slice ``obs[..., y_index : y_index + m]`` (default: the first
                                    feature, the agent's own output), or ``y_fn(obs)``
read ``("agents", "ph_state")``     ``(*B, N, state_dim)`` controller state ``xi_k`` (the
                                    policy's :meth:`initial_state` when absent)
read ``"is_init"`` (optional)       ``(*B, 1)`` bool from :class:`torchrl.envs.InitTracker`:
                                    where set, the state is reset to its initial value first
write ``("agents", "action")``      ``(*B, N, 1)``: the plant gain ``-u`` (negative feedback,
                                    :func:`~ph_policy.plant_gain`), i.e. ``action_sign * u``
write ``("agents", "ph_output")``   ``(*B, N, m)``: the controller output ``u_k``
write ``("next", "agents",          ``(*B, N, state_dim)``: ``xi_{k+1}``, moved to the root by
"ph_state")``                       ``step_mdp`` at the next step, like TorchRL's ``GRUModule``
==================================  ============================================================

The state is reset on env reset by the primer of :meth:`PHPolicy.make_tensordict_primer` (a
:class:`torchrl.envs.TensorDictPrimer` that registers ``("agents", "ph_state")`` in the env's
specs and fills it with zeros, the initial state of every policy here). Append it to the env::

    base = KuramotoTorchEnv(...)
    env = TransformedEnv(base, policy.make_tensordict_primer(base))
    td = env.rollout(100, policy)  # deterministic; differentiable end to end

For RL, :func:`make_probabilistic_actor` puts the same module inside a
:class:`torchrl.modules.ProbabilisticActor`: the Normal mean is the (deterministic) gain above and
the scale ``exp(log_std)`` is a learned per-agent parameter.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import (
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictSequential,
)
from torch import Tensor, nn
from torchrl.data import Unbounded
from torchrl.modules import ProbabilisticActor

__all__ = ["PHPolicy", "LearnedScale", "make_probabilistic_actor"]

NestedKey = str | tuple[str, ...]


class PHPolicy(TensorDictModuleBase):
    """A closed-loop policy of :mod:`ph_policy` as a stateful TensorDict module (see module doc).

    Args:
        policy: the controller or baseline (``n_agents``, ``input_dim``, ``state_dim``,
            ``initial_state``, ``structure``, ``step``).
        dt: the env's sampling period (one ``step`` of the policy per env step).
        method: the policy's step method (``"euler"`` or ``"discrete_gradient"`` for the pH
            controller).
        observation_key: where the agents' observations are read.
        y_index: first feature of the observation used as ``y_i`` (``input_dim`` features taken).
        y_fn: alternatively, a callable ``obs (*B, N, obs_dim) -> y (*B, N, m)``.
        state_key: where the controller state lives (``("next", *state_key)`` is written).
        action_key: where the plant gain is written.
        output_key: where the raw controller output ``u`` is written (``None`` to skip).
        action_sign: the action is ``action_sign * u``; ``-1`` (default) is the paper's negative
            feedback, :func:`~ph_policy.plant_gain`.
        reset_key: the optional "is_init" flag (``None`` to ignore it).
    """

    def __init__(
        self,
        policy: nn.Module,
        dt: float,
        method: str = "euler",
        observation_key: NestedKey = ("agents", "observation"),
        y_index: int = 0,
        y_fn: Callable[[Tensor], Tensor] | None = None,
        state_key: NestedKey = ("agents", "ph_state"),
        action_key: NestedKey = ("agents", "action"),
        output_key: NestedKey | None = ("agents", "ph_output"),
        action_sign: float = -1.0,
        reset_key: NestedKey | None = "is_init",
    ):
        super().__init__()
        if not float(dt) > 0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        if not isinstance(y_index, int) or y_index < 0:
            raise ValueError(f"y_index must be a non-negative integer, got {y_index!r}")
        self.policy = policy
        self.dt = float(dt)
        self.method = method
        self.observation_key = observation_key
        self.y_index = y_index
        self.y_fn = y_fn
        self.state_key = _as_tuple(state_key)
        self.action_key = action_key
        self.output_key = output_key
        self.action_sign = float(action_sign)
        self.reset_key = reset_key
        self.in_keys = [observation_key, self.state_key] + ([reset_key] if reset_key else [])
        self.out_keys = [action_key, ("next", *self.state_key)] + (
            [output_key] if output_key is not None else []
        )

    def observation_to_y(self, obs: Tensor) -> Tensor:
        """The controller input ``y`` of shape ``(*B, N, m)`` from the observations."""
        if self.y_fn is not None:
            return self.y_fn(obs)
        m = self.policy.input_dim
        if obs.shape[-1] < self.y_index + m:
            raise ValueError(
                f"observation has {obs.shape[-1]} features; y_index={self.y_index} needs "
                f"{self.y_index + m}"
            )
        return obs[..., self.y_index : self.y_index + m]

    def make_tensordict_primer(self, env=None):
        """A :class:`~torchrl.envs.TensorDictPrimer` of ``state_key`` for ``env`` (zeros on reset).

        With ``env``, the spec nests the state in the groups of ``state_key`` with the groups' own
        shapes in ``env`` (``(*B, N)`` for ``"agents"``), so a
        :class:`~torchrl.collectors.Collector` can preallocate its batches from the env's specs;
        the state is ``(*B, N, state_dim)`` and is zeroed wherever the root ``"_reset"`` flag is
        set (an env that also carries per-group reset flags, such as ``PettingZooWrapper``'s,
        resets the same networks). Without ``env`` (the no-argument call TorchRL makes when it
        wires primers itself), a flat ``(N, state_dim)`` spec expanded to the env's batch shape:
        enough for ``env.rollout``, not for a ``Collector``.

        Args:
            env: the env (before or after transforms) the primer will be appended to; its
                ``full_observation_spec`` must hold the groups of ``state_key``.
        """
        from torchrl.data import Composite
        from torchrl.envs.transforms import TensorDictPrimer

        p = next(self.policy.parameters())
        if env is None:
            flat = Unbounded(
                shape=(self.policy.n_agents, self.policy.state_dim), dtype=p.dtype, device=p.device
            )
            return TensorDictPrimer({self.state_key: flat}, expand_specs=True)
        *groups, name = self.state_key
        spec_of = env.full_observation_spec
        for depth in range(1, len(groups) + 1):
            if tuple(groups[:depth]) not in spec_of.keys(include_nested=True):
                raise ValueError(
                    f"state_key {self.state_key!r}: the env has no group {tuple(groups[:depth])!r}"
                )
        shape = spec_of[tuple(groups)].shape if groups else env.batch_size
        spec = Unbounded(shape=(*shape, self.policy.state_dim), dtype=p.dtype, device=env.device)
        for depth in range(len(groups), 0, -1):
            inner = spec_of[tuple(groups[:depth])].shape
            spec = Composite({name: spec}, shape=inner, device=env.device)
            name = groups[depth - 1]
        return TensorDictPrimer(
            Composite({name: spec}, shape=env.batch_size, device=env.device),
            expand_specs=False,
            reset_key="_reset",
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Read the observation and state, step the policy, write action, output and next state."""
        obs = tensordict.get(self.observation_key)
        y = self.observation_to_y(obs)
        batch = y.shape[:-2]
        init = self.policy.initial_state(batch, device=y.device, dtype=y.dtype)
        state = tensordict.get(self.state_key, None)
        if state is None:
            state = init
        elif self.reset_key is not None:
            is_init = tensordict.get(self.reset_key, None)
            if is_init is not None:
                flag = is_init.reshape(*batch, *([1] * (state.dim() - len(batch))))
                state = torch.where(flag, init, state)
        next_state, u = self.policy.step(state, y, self.dt, method=self.method)
        tensordict.set(self.action_key, self.action_sign * u)
        if self.output_key is not None:
            tensordict.set(self.output_key, u)
        tensordict.set(("next", *self.state_key), next_state)
        return tensordict


class LearnedScale(nn.Module):
    """``loc -> (loc, exp(log_std))`` with a learned per-agent, per-feature ``log_std``.

    Args:
        n_agents: ``N``.
        n_features: action size per agent.
        init_log_std: initial value of ``log_std``.
    """

    def __init__(self, n_agents: int, n_features: int = 1, init_log_std: float = -1.0, dtype=None):
        super().__init__()
        self.log_std = nn.Parameter(
            torch.full((n_agents, n_features), float(init_log_std), dtype=dtype)
        )

    def forward(self, loc: Tensor) -> tuple[Tensor, Tensor]:
        """Return ``(loc, scale)`` with ``scale`` broadcast to ``loc``'s shape."""
        return loc, torch.exp(self.log_std).expand_as(loc)


def make_probabilistic_actor(
    module: PHPolicy,
    init_log_std: float = -1.0,
    spec=None,
    distribution_class=torch.distributions.Normal,
    return_log_prob: bool = True,
    log_prob_key: NestedKey = ("agents", "action_log_prob"),
) -> ProbabilisticActor:
    """A :class:`~torchrl.modules.ProbabilisticActor` whose Normal mean is ``module``'s action.

    ``module`` (a :class:`PHPolicy`) is re-pointed to write its deterministic gain to
    ``("agents", "loc")``; a :class:`LearnedScale` adds ``("agents", "scale")``; the actor samples
    ``("agents", "action")`` (and its log-probability, under ``log_prob_key``). The controller
    state still goes to ``("next", *state_key)``: use ``module.make_tensordict_primer(env)`` on the env.

    Args:
        module: the deterministic policy module.
        init_log_std: initial ``log_std`` of the learned scale.
        spec: optional action spec (e.g. ``env.action_spec``) for the actor.
        distribution_class: the distribution (elementwise ``Normal`` by default).
        return_log_prob: whether the log-probability is written.
        log_prob_key: where it is written.
    """
    group = _as_tuple(module.action_key)[:-1]
    loc_key, scale_key = (*group, "loc"), (*group, "scale")
    action_key = module.action_key
    module.action_key = loc_key
    module.out_keys = [loc_key] + list(module.out_keys[1:])
    p = next(module.policy.parameters())
    scale = TensorDictModule(
        LearnedScale(
            module.policy.n_agents, module.policy.input_dim, init_log_std, dtype=p.dtype
        ).to(p.device),
        in_keys=[loc_key],
        out_keys=[loc_key, scale_key],
    )
    return ProbabilisticActor(
        TensorDictSequential(module, scale),
        in_keys={"loc": loc_key, "scale": scale_key},
        out_keys=[action_key],
        spec=spec,
        distribution_class=distribution_class,
        return_log_prob=return_log_prob,
        log_prob_key=log_prob_key,
    )


def _as_tuple(key: NestedKey | Sequence[str]) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)

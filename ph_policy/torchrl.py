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

**Recurrent mode** (TorchRL's convention for ``GRUModule`` / ``LSTMModule``). The module reads
:func:`torchrl.modules.recurrent_mode` (set by :class:`torchrl.modules.set_recurrent_mode`; every
TorchRL loss, e.g. :class:`~torchrl.objectives.ClipPPOLoss`, runs its forward inside
``set_recurrent_mode(True)``), falling back to ``default_recurrent_mode``. In sequential mode
(collectors, ``env.rollout``) it makes one step per call, as above. In recurrent mode the input has
batch dims ``[*B, T]`` (time last, as a collector's batch): the module takes the stored state at
``t = 0``, resets it to the initial state wherever ``is_init`` is set, and recomputes the states
over the ``T`` steps with the current parameters, writing the action, output and next state of
every step. The pH controller's ``J`` (``A``) and ``Lambda`` (``d``) act on the output only through
the state (with the Euler step, ``u_k = G^T dH(xi_k)``), so without this replay a loss on stored
states gives them no gradient; the same holds for the part of a GRU's gradient that flows through
its hidden state. A stateless policy
(``state_dim = 0``) is evaluated in one call in both modes.

For RL, :func:`make_probabilistic_actor` puts a copy of the module (same policy, writing the mean
key) inside a :class:`torchrl.modules.ProbabilisticActor`: the Normal mean is the (deterministic)
gain above and the scale ``exp(log_std)`` is a learned per-agent parameter.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import (
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictSequential,
)
from torch import Tensor, nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.modules import recurrent_mode as _torchrl_recurrent_mode

from .controller import resolve_step

__all__ = ["PHPolicy", "LearnedScale", "make_probabilistic_actor"]

NestedKey = str | tuple[str, ...]


class PHPolicy(TensorDictModuleBase):
    """A closed-loop policy of :mod:`ph_policy` as a stateful TensorDict module (see module doc).

    Args:
        policy: the controller or baseline (``n_agents``, ``input_dim``, ``state_dim``,
            ``initial_state``, ``structure``, ``step``).
        dt: the env's sampling period (one ``step`` of the policy per env step).
        method: the step the policy runs; ``None`` (default): its own (a pH controller's
            ``step_method``, saved with it). Another one is run as told, with a warning.
        observation_key: where the agents' observations are read.
        y_index: first feature of the observation used as ``y_i`` (``input_dim`` features taken).
        y_fn: alternatively, a callable ``obs (*B, N, obs_dim) -> y (*B, N, m)``.
        state_key: where the controller state lives (``("next", *state_key)`` is written).
        action_key: where the plant gain is written.
        output_key: where the raw controller output ``u`` is written (``None`` to skip).
        action_sign: the action is ``action_sign * u``; ``-1`` (default) is the paper's negative
            feedback, :func:`~ph_policy.plant_gain`.
        reset_key: the optional "is_init" flag (``None`` to ignore it).
        default_recurrent_mode: the mode used when no :class:`torchrl.modules.set_recurrent_mode`
            context is active (``None`` or ``False``: sequential), as in TorchRL's
            ``GRUModule``.

    Raises:
        ValueError: ``dt <= 0`` or a negative ``y_index``; at call time, an observation whose
            agent dimension is not ``policy.n_agents`` (the message names both numbers).
    """

    def __init__(
        self,
        policy: nn.Module,
        dt: float,
        method: str | None = None,
        observation_key: NestedKey = ("agents", "observation"),
        y_index: int = 0,
        y_fn: Callable[[Tensor], Tensor] | None = None,
        state_key: NestedKey = ("agents", "ph_state"),
        action_key: NestedKey = ("agents", "action"),
        output_key: NestedKey | None = ("agents", "ph_output"),
        action_sign: float = -1.0,
        reset_key: NestedKey | None = "is_init",
        default_recurrent_mode: bool | None = None,
    ):
        super().__init__()
        if not float(dt) > 0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        if not isinstance(y_index, int) or y_index < 0:
            raise ValueError(f"y_index must be a non-negative integer, got {y_index!r}")
        # read through its closed-loop interface (n_agents, input_dim, state_dim, initial_state,
        # structure, step), which nn.Module's type does not declare
        self.policy: Any = policy
        self.dt = float(dt)
        self.method = resolve_step(policy, method)
        self._structure_cache = None  # (tensors, their stamps, structure): _frozen_structure
        self.observation_key = observation_key
        self.y_index = y_index
        self.y_fn = y_fn
        self.state_key = _as_tuple(state_key)
        self.action_key = action_key
        self.output_key = output_key
        self.action_sign = float(action_sign)
        self.reset_key = reset_key
        self._recurrent_mode = default_recurrent_mode
        self._init_kwargs = {
            "dt": dt,
            "method": method,
            "observation_key": observation_key,
            "y_index": y_index,
            "y_fn": y_fn,
            "state_key": state_key,
            "action_key": action_key,
            "output_key": output_key,
            "action_sign": action_sign,
            "reset_key": reset_key,
            "default_recurrent_mode": default_recurrent_mode,
        }
        self.in_keys = [observation_key, self.state_key] + ([reset_key] if reset_key else [])
        self.out_keys = [action_key, ("next", *self.state_key)] + (
            [output_key] if output_key is not None else []
        )

    @property
    def recurrent_mode(self) -> bool:
        """Whether calls replay whole ``[*B, T]`` trajectories (see the module docstring).

        The mode of the active :class:`torchrl.modules.set_recurrent_mode` context if any, else
        ``default_recurrent_mode``.
        """
        mode = _torchrl_recurrent_mode()
        return bool(self._recurrent_mode) if mode is None else bool(mode)

    @recurrent_mode.setter
    def recurrent_mode(self, value) -> None:
        raise RuntimeError(
            "recurrent_mode cannot be changed in place; use torchrl.modules.set_recurrent_mode "
            "or the default_recurrent_mode argument"
        )

    def replace(self, **changes) -> PHPolicy:
        """A new module wrapping the same ``policy`` with some constructor arguments changed.

        Args:
            **changes: constructor arguments other than ``policy`` (e.g. ``action_key=...``).
        """
        unknown = sorted(set(changes) - set(self._init_kwargs))
        if unknown:
            raise TypeError(f"PHPolicy has no argument(s) {unknown}")
        return type(self)(self.policy, **{**self._init_kwargs, **changes})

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

    def _check_agents(self, shape, what: str) -> None:
        n = self.policy.n_agents
        if len(shape) < 2 or shape[-2] != n:
            got = shape[-2] if len(shape) >= 2 else "no"
            raise ValueError(
                f"{what} {self.observation_key!r} of shape {tuple(shape)} has {got} agents, but "
                f"the policy was built for n_agents = {n}"
            )

    def make_tensordict_primer(self, env=None):
        """A :class:`~torchrl.envs.TensorDictPrimer` of ``state_key`` for ``env`` (zeros on reset).

        With ``env``, the spec nests the state in the groups of ``state_key`` with the groups' own
        shapes in ``env`` (``(*B, N)`` for ``"agents"``), so a
        :class:`~torchrl.collectors.Collector` can preallocate its batches from the env's specs;
        the state is ``(*B, N, state_dim)`` and is zeroed wherever the root ``"_reset"`` flag is
        set (an env that also carries per-group reset flags, such as ``PettingZooWrapper``'s,
        resets the same networks). Without ``env`` (the no-argument call TorchRL makes when it
        wires primers itself), a flat ``(N, state_dim)`` spec expanded to the env's batch shape:
        enough for ``env.rollout``, not for a ``Collector``. The state's dtype is the policy's
        (its first floating parameter or buffer), or the env's observation dtype for a policy
        without any (the default dtype without ``env``).

        Args:
            env: the env (before or after transforms) the primer will be appended to; its
                ``full_observation_spec`` must hold ``observation_key`` and the groups of
                ``state_key``.

        Raises:
            ValueError: the env lacks the observation or a group of ``state_key``, or its
                observation's agent dimension is not ``policy.n_agents``.
        """
        from torchrl.envs.transforms import TensorDictPrimer

        ref = _floating_tensor(self.policy)
        if env is None:
            flat = Unbounded(
                shape=(self.policy.n_agents, self.policy.state_dim),
                dtype=torch.get_default_dtype() if ref is None else ref.dtype,
                device=None if ref is None else ref.device,
            )
            return TensorDictPrimer({self.state_key: flat}, expand_specs=True)
        spec_of = env.full_observation_spec
        try:
            obs_spec = spec_of[self.observation_key]
        except KeyError:
            raise ValueError(
                f"observation_key {self.observation_key!r}: the env has no such observation"
            ) from None
        self._check_agents(obs_spec.shape, "the env's observation")
        *groups, name = self.state_key
        for depth in range(1, len(groups) + 1):
            if tuple(groups[:depth]) not in spec_of.keys(include_nested=True):
                raise ValueError(
                    f"state_key {self.state_key!r}: the env has no group {tuple(groups[:depth])!r}"
                )
        dtype = obs_spec.dtype if ref is None else ref.dtype
        shape = spec_of[tuple(groups)].shape if groups else env.batch_size
        spec = Unbounded(shape=(*shape, self.policy.state_dim), dtype=dtype, device=env.device)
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
        """Read the observation and state, step the policy, write action, output and next state.

        One step per call in sequential mode; the whole ``[*B, T]`` trajectory, recomputed from
        its state at ``t = 0``, in recurrent mode (:attr:`recurrent_mode`).
        """
        obs = tensordict.get(self.observation_key)
        self._check_agents(obs.shape, "the observation")
        y = self.observation_to_y(obs)
        if self.recurrent_mode and self.policy.state_dim > 0:
            next_state, u = self._replay(tensordict, y)
        else:
            next_state, u = self._step(tensordict, y)
        tensordict.set(self.action_key, self.action_sign * u)
        if self.output_key is not None:
            tensordict.set(self.output_key, u)
        tensordict.set(("next", *self.state_key), next_state)
        return tensordict

    def _is_init(self, tensordict: TensorDictBase) -> Tensor | None:
        return None if self.reset_key is None else tensordict.get(self.reset_key, None)

    def _step(self, tensordict: TensorDictBase, y: Tensor) -> tuple[Tensor, Tensor]:
        """One step from the stored state (reset where ``is_init``), every batch entry at once."""
        batch = y.shape[:-2]
        init = self.policy.initial_state(batch, device=y.device, dtype=y.dtype)
        state = tensordict.get(self.state_key, None)
        if state is None:
            state = init
        else:
            is_init = self._is_init(tensordict)
            if is_init is not None:
                flag = is_init.reshape(*batch, *([1] * (state.dim() - len(batch))))
                state = torch.where(flag, init, state)
        structure = self._frozen_structure()
        return self.policy.step(state, y, self.dt, method=self.method, structure=structure)

    def _frozen_structure(self):
        """The policy's ``structure()``, reused over steps while no parameter changes (no grad).

        A collector steps the policy thousands of times between two optimiser updates; the pH
        controller's structure (``J - R`` with the ``alpha`` bound, ``O(|E_c|)``, and the
        discrete-gradient step's constants cached on it) is the same at every one of them. It is
        rebuilt when any parameter or buffer of the policy is another tensor or was modified in
        place (an optimiser step, ``load_state_dict``: its version counter moves), and never
        reused with autograd on (there it is part of each call's graph): ``None`` then, and the
        policy builds its own. Same numbers as building it at every step.
        """
        if torch.is_grad_enabled():
            return None
        tensors = tuple(itertools.chain(self.policy.parameters(), self.policy.buffers()))
        stamp = tuple((t._version, t.data_ptr(), t.dtype, t.device) for t in tensors)
        cached = self._structure_cache
        if (
            cached is None
            or len(cached[0]) != len(tensors)
            or any(a is not b for a, b in zip(cached[0], tensors, strict=True))
            or cached[1] != stamp
        ):
            # the tensors themselves are held, so a freed one's id cannot be mistaken for it
            cached = self._structure_cache = (tensors, stamp, self.policy.structure())
        return cached[2]

    def _replay(self, tensordict: TensorDictBase, y: Tensor) -> tuple[Tensor, Tensor]:
        """Recompute the states of ``[*B, T]`` trajectories from ``t = 0`` (recurrent mode)."""
        batch = y.shape[:-2]
        if len(batch) == 0:
            raise ValueError(
                "recurrent mode needs a time dimension: the input must have batch dims [*B, T], "
                "got a tensordict without batch dims"
            )
        lead, steps = batch[:-1], batch[-1]
        init = self.policy.initial_state(lead, device=y.device, dtype=y.dtype)
        stored = tensordict.get(self.state_key, None)
        state = init if stored is None else stored[..., 0, :, :]
        is_init = self._is_init(tensordict)
        flags = None if is_init is None else is_init.reshape(*batch, 1, 1)
        structure = self.policy.structure()  # the parameters are fixed within the replay
        states, outputs = [], []
        for t in range(steps):
            if flags is not None:
                state = torch.where(flags[..., t, :, :], init, state)
            state, u = self.policy.step(
                state, y[..., t, :, :], self.dt, method=self.method, structure=structure
            )
            states.append(state)
            outputs.append(u)
        return torch.stack(states, dim=len(lead)), torch.stack(outputs, dim=len(lead))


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
        """Return ``(loc, scale)`` with ``scale`` broadcast to ``loc``'s shape and dtype."""
        return loc, torch.exp(self.log_std).to(loc.dtype).expand_as(loc)


def make_probabilistic_actor(
    module: PHPolicy,
    init_log_std: float = -1.0,
    spec=None,
    distribution_class=torch.distributions.Normal,
    return_log_prob: bool = True,
    log_prob_key: NestedKey = ("agents", "action_log_prob"),
    distribution_kwargs: dict | None = None,
) -> ProbabilisticActor:
    """A :class:`~torchrl.modules.ProbabilisticActor` whose distribution's ``loc`` is ``module``'s action.

    ``module`` is left unchanged: the actor holds a new :class:`PHPolicy` (:meth:`PHPolicy.replace`)
    sharing ``module.policy`` that writes the deterministic gain to ``(*group, "loc")`` (``group``
    the groups of ``module.action_key``); a :class:`LearnedScale` adds ``(*group, "scale")``; the
    actor samples ``module.action_key`` (and its log-probability, under ``log_prob_key``). The
    controller state still goes to ``("next", *state_key)``: use
    ``module.make_tensordict_primer(env)`` on the env. Each call builds a new actor (and a new
    scale); actors built from one module share the policy's parameters.

    Args:
        module: the deterministic policy module.
        init_log_std: initial ``log_std`` of the learned scale.
        spec: optional action spec (``env.action_spec`` or the leaf spec of the action).
        distribution_class: the distribution (elementwise ``Normal`` by default).
        return_log_prob: whether the log-probability is written.
        log_prob_key: where it is written.
        distribution_kwargs: extra arguments of ``distribution_class`` (e.g. ``{"upscale": 1.0}``
            for :class:`~torchrl.modules.TanhNormal`). For ``TanhNormal`` with ``spec``, a missing
            ``low`` / ``high`` is taken from the spec's bounds (reduced to one value, or one per
            agent and feature, when they are equal over the env's batch).

    Raises:
        TypeError: ``module`` is not a :class:`PHPolicy`.
        ValueError: ``TanhNormal`` bounds requested from a spec without bounds on the action, or
            bounds that differ between the env's batch entries.
    """
    if not isinstance(module, PHPolicy):
        raise TypeError(f"module must be a PHPolicy, got {type(module).__name__}")
    group = _as_tuple(module.action_key)[:-1]
    loc_key, scale_key = (*group, "loc"), (*group, "scale")
    action_key = module.action_key
    mean = module.replace(action_key=loc_key)
    kwargs = dict(distribution_kwargs or {})
    leaf = None if spec is None else _action_leaf(spec, action_key)
    if leaf is not None and distribution_class is TanhNormal and not {"low", "high"} <= set(kwargs):
        if not isinstance(leaf, Bounded):
            raise ValueError(
                f"TanhNormal needs low/high: the action spec of {action_key!r} is "
                f"{type(leaf).__name__}, not bounded; pass them in distribution_kwargs"
            )
        policy = module.policy
        kwargs.setdefault("low", _reduce_bound(leaf.space.low, policy.n_agents, policy.input_dim))
        kwargs.setdefault("high", _reduce_bound(leaf.space.high, policy.n_agents, policy.input_dim))
    ref = _floating_tensor(module.policy)
    if ref is not None:
        dtype, device = ref.dtype, ref.device
    elif leaf is not None:
        dtype, device = leaf.dtype, leaf.device
    else:
        dtype, device = torch.get_default_dtype(), None
    scale = TensorDictModule(
        LearnedScale(module.policy.n_agents, module.policy.input_dim, init_log_std, dtype=dtype).to(
            device
        ),
        in_keys=[loc_key],
        out_keys=[loc_key, scale_key],
    )
    return ProbabilisticActor(
        TensorDictSequential(mean, scale),
        in_keys={"loc": loc_key, "scale": scale_key},
        out_keys=[action_key],
        spec=spec,
        distribution_class=distribution_class,
        distribution_kwargs=kwargs,
        return_log_prob=return_log_prob,
        log_prob_key=log_prob_key,
    )


def _action_leaf(spec, action_key: NestedKey):
    """The spec of ``action_key`` in ``spec`` (a Composite), or ``spec`` itself (a leaf)."""
    if not isinstance(spec, Composite):
        return spec
    try:
        return spec[action_key]
    except KeyError:
        raise ValueError(f"the action spec has no entry {action_key!r}") from None


def _reduce_bound(bound: Tensor, n_agents: int, n_features: int) -> Tensor:
    """A spec bound ``(*B, N, m)`` as one 0-d value, or ``(N, m)``, if equal over ``*B``."""
    bound = bound.detach()
    flat = bound.reshape(-1)
    if bool((flat == flat[0]).all()):
        return flat[0].clone()
    if bound.dim() >= 2 and tuple(bound.shape[-2:]) == (n_agents, n_features):
        rows = bound.reshape(-1, n_agents, n_features)
        if bool((rows == rows[:1]).all()):
            return rows[0].clone()
    raise ValueError(
        "the action spec's bounds differ between the env's batch entries; pass low and high in "
        "distribution_kwargs"
    )


def _floating_tensor(module: nn.Module) -> Tensor | None:
    """The first floating-point parameter or buffer of ``module`` (``None`` if it has none)."""
    for t in itertools.chain(module.parameters(), module.buffers()):
        if t.is_floating_point():
            return t
    return None


def _as_tuple(key: NestedKey | Sequence[str]) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)

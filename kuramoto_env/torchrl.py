"""TorchRL environment: ``B`` independent Kuramoto networks stepped as one batch.

:class:`KuramotoTorchEnv` is a stateless :class:`torchrl.envs.EnvBase`: the dynamic state travels
in the tensordict (``"state" = [theta, theta_dot]`` and ``"step_count"``); the generators and the
constants of each network (``omega (B, N)`` and ``K / N (B, 1)``) live in the env's
:class:`~kuramoto_env.episode.EpisodeCore`, whose pure parts do the work: ``_reset`` is
:meth:`~kuramoto_env.episode.EpisodeCore.reset_state` and ``_step`` is
:meth:`~kuramoto_env.episode.EpisodeCore.advance` (physics, reward, divergence, truncation), plus
the observation. Everything is differentiable: gradients of a rollout's return reach a policy's
parameters.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .actions import check_action_tensor
from .config import KuramotoConfig
from .episode import RESET_OPTIONS, EpisodeCore, order_parameters
from .problem import KuramotoProblem

__all__ = ["KuramotoTorchEnv"]


class KuramotoTorchEnv(EnvBase):
    r"""Batched Kuramoto synchronisation env (``batch_size = [B]``), agents grouped under ``"agents"``.

    Dynamics: paper eq. (passive_kuramoto) (default) or eq. (kuramoto), via
    :func:`kuramoto_env.physics.plant_step`; a positive gain is attractive. Same physics, reward,
    observation layout and episode end as :class:`~kuramoto_env.KuramotoParallelEnv`. With
    ``plant="swing", grid=...``: a power grid, the action an injected power (``docs/grids.md``).

    ==============================  ==============================================================
    ``("agents", "action")``        ``(B, N, 1)`` gain ``u_i``, spec ``Bounded(action_low,
                                    action_high)``; clamped to the bounds in ``_step``
    ``("agents", "observation")``   ``(B, N, obs_dim)``: ``[y_i, y_neighbours, 0-pad | mask]``
                                    (+ relative phases); see ``KuramotoProblem.observe``
    ``("agents", "reward")``        ``(B, N, 1)``: local or global negative stage cost
    ``"state"``                     ``(B, 2N)``: global state ``[theta, theta_dot]`` (also the
                                    carrier of the dynamic state between steps)
    ``"step_count"``                ``(B, 1)`` int64: steps since the last reset
    ``"r_phase"``, ``"r_frequency"``  ``(B, 1)``: the order parameter ``r`` of the phases and of
                                    the frequencies of the state
    ``"done"``, ``"terminated"``,   ``(B, 1)`` bool, at the root (shared by all agents of a
    ``"truncated"``                 network): terminated on divergence, truncated after
                                    ``max_steps``
    ==============================  ==============================================================

    Partial resets: ``"_reset"`` ``(B, 1)``. Exact initial conditions: the reset options of every
    front-end, as entries ``"theta"``, ``"x"``, ``"omega"`` ``(B, N)`` of the reset tensordict
    (validated as in :meth:`~kuramoto_env.episode.EpisodeCore.reset_state`; ``"x"`` only for the
    second-order plant, whose ``x(0)`` is otherwise drawn; a given ``"omega"`` replaces the natural
    frequencies of the reset networks and their ``K``); or
    ``env.reset(TensorDict({"state": s}, [B]), set_state=True)``, which starts from
    ``s = [theta, x]`` (the first-order plant's ``x(0)`` is always ``omega``).

    Seeding: :meth:`set_seed` (or ``seed=`` in the config) creates the env's generator and draws
    every network's ``omega`` from it; initial conditions and disturbances come from the same
    generator, in the order of :mod:`kuramoto_env.episode` (a full reset draws
    ``network.sample_initial_state((B,), generator, omega)``; a partial reset of ``k`` networks
    draws ``(k, N)`` arrays). The same seed gives the numbers of the native Gymnasium vector env
    (and for ``B = 1`` those of the PettingZoo and single Gymnasium envs). No global RNG is used.

    The hot path does no spec validation and builds nothing but the output tensordict. A NaN or
    infinite action raises a ``ValueError`` that names the first offending network and agent (one
    reduction and one host sync per step); finite actions outside the bounds are clamped. The
    divergence test terminates a network whose state became non-finite.

    Args:
        num_envs: number ``B`` of independent networks (same graph, own ``omega``, ``K`` and
            state).
        config: a :class:`~kuramoto_env.KuramotoConfig`; keyword arguments override its fields.
        **kwargs: configuration fields (``device``, ``dtype``, ``seed``, ... included).
    """

    batch_locked = True
    _supports_set_state = True

    def __init__(
        self, num_envs: int = 1, config: KuramotoConfig | None = None, **kwargs: Any
    ) -> None:
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.network = net = KuramotoProblem(config, **kwargs)
        self.config = cfg = net.config
        super().__init__(device=net.device, batch_size=torch.Size([num_envs]))
        self.num_envs = num_envs
        self.n_agents = n = cfg.n_agents
        self.core = EpisodeCore(net, (num_envs,))  # seeded with cfg.seed
        self._make_specs()
        self._low = cfg.action_low
        self._high = cfg.action_high
        self._agents_shape = torch.Size([num_envs, n])

    @property
    def omega(self) -> Tensor:
        """Natural frequencies ``(B, N)`` (the core's; the reset entry ``"omega"`` changes them)."""
        return self.core.omega

    @property
    def coupling(self) -> Tensor:
        """``K / N`` of the networks, ``(B, 1)`` (the core's)."""
        return self.core.coupling

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        net, cfg = self.network, self.config
        b, n, dtype, dev = self.num_envs, cfg.n_agents, net.dtype, net.device
        self.observation_spec = Composite(
            agents=Composite(
                observation=Unbounded(shape=(b, n, net.obs_dim), dtype=dtype, device=dev),
                shape=(b, n),
            ),
            state=Unbounded(shape=(b, 2 * n), dtype=dtype, device=dev),
            step_count=Unbounded(shape=(b, 1), dtype=torch.int64, device=dev),
            r_phase=Unbounded(shape=(b, 1), dtype=dtype, device=dev),
            r_frequency=Unbounded(shape=(b, 1), dtype=dtype, device=dev),
            shape=(b,),
        )
        self.state_spec = Composite(
            state=Unbounded(shape=(b, 2 * n), dtype=dtype, device=dev),
            step_count=Unbounded(shape=(b, 1), dtype=torch.int64, device=dev),
            shape=(b,),
        )
        self.action_spec = Composite(
            agents=Composite(
                action=Bounded(
                    low=cfg.action_low,
                    high=cfg.action_high,
                    shape=(b, n, 1),
                    dtype=dtype,
                    device=dev,
                ),
                shape=(b, n),
            ),
            shape=(b,),
        )
        self.reward_spec = Composite(
            agents=Composite(
                reward=Unbounded(shape=(b, n, 1), dtype=dtype, device=dev), shape=(b, n)
            ),
            shape=(b,),
        )
        flag = Categorical(n=2, shape=(b, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=(b,)
        )

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        """New generator from ``seed``; every network's ``omega`` (and ``K``) is redrawn."""
        self.core.seed(seed)

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None, **kwargs: Any) -> TensorDictBase:
        net, n = self.network, self.n_agents
        td = tensordict if tensordict is not None else TensorDict._new_unsafe({}, self.batch_size)
        reset = td.get("_reset", None)
        if reset is not None and (
            reset.dtype != torch.bool
            or tuple(reset.shape) not in ((self.num_envs,), (self.num_envs, 1))
        ):
            raise ValueError(
                f"_reset must be a bool tensor of shape ({self.num_envs},) or ({self.num_envs}, 1), "
                f"got {reset.dtype} {tuple(reset.shape)}"
            )
        mask = None if reset is None else reset.reshape(self.num_envs)
        if mask is not None and bool(mask.all()):
            mask = None
        options = {key: td.get(key, None) for key in RESET_OPTIONS}
        state = td.get("state", None)
        if state is not None and tuple(state.shape) != (self.num_envs, 2 * n):
            raise ValueError(
                f"state must have shape (num_envs, 2 N) = ({self.num_envs}, {2 * n}) "
                f"([theta | x]), got {tuple(state.shape)}"
            )
        if kwargs.get("set_state") and state is not None:
            options["theta"] = state[..., :n]
            if self.config.plant != "first_order":
                options["x"] = state[..., n:]
        keep = mask is not None and state is not None
        theta, x = self.core.reset_state(
            state[..., :n] if keep else None, state[..., n:] if keep else None, mask, options
        )
        step_count = torch.zeros((self.num_envs, 1), dtype=torch.int64, device=net.device)
        old_count = td.get("step_count", None)
        if mask is not None and old_count is not None:
            # keep the networks that are not reset (reset() merges on its own as well)
            step_count = torch.where(mask[:, None], step_count, old_count)
        flag = torch.zeros((self.num_envs, 1), dtype=torch.bool, device=net.device)
        return self._output(theta, x, step_count, None, flag, flag)

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        n = self.n_agents
        u = check_action_tensor(
            tensordict.get(("agents", "action"), None),
            (self.num_envs, n, 1),
            self._low,
            self._high,
        )
        state = tensordict.get("state")
        # contiguous halves: the gathers on strided views are about twice as slow
        out = self.core.advance(
            state[..., :n].contiguous(),
            state[..., n:].contiguous(),
            u,
            tensordict.get("step_count").squeeze(-1),
        )
        return self._output(
            out.theta,
            out.x,
            out.steps.unsqueeze(-1),
            out.reward,
            out.terminated.unsqueeze(-1),
            out.truncated.unsqueeze(-1),
            out.order_parameters,
        )

    def _output(
        self,
        theta: Tensor,
        x: Tensor,
        step_count: Tensor,
        reward: Tensor | None,
        terminated: Tensor,
        truncated: Tensor,
        r: Tensor | None = None,
    ) -> TensorDictBase:
        agents = {"observation": self.network.observe(theta, x)}
        if reward is not None:
            agents["reward"] = reward.unsqueeze(-1)
        r = (order_parameters(theta, x) if r is None else r).unsqueeze(-1)
        return TensorDict._new_unsafe(
            {
                "agents": TensorDict._new_unsafe(agents, batch_size=self._agents_shape),
                "state": torch.cat([theta, x], dim=-1),
                "step_count": step_count,
                "r_phase": r[0],
                "r_frequency": r[1],
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
            batch_size=self.batch_size,
        )

    # ------------------------------------------------------------------ helpers
    def theta_x(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor]:
        """Split the ``"state"`` entry of ``tensordict`` into ``(theta, x)``, each ``(B, N)``."""
        state = tensordict.get("state")
        return state[..., : self.n_agents], state[..., self.n_agents :]

    def order_parameter(self, tensordict: TensorDictBase, on: str = "phase") -> Tensor:
        """``r`` of every network in ``tensordict``, shape ``(B,)``, on phases or frequencies."""
        theta, x = self.theta_x(tensordict)
        return self.network.order_parameter(theta if on == "phase" else x)

    def __repr__(self) -> str:
        cfg = self.config
        return (
            f"{type(self).__name__}(num_envs={self.num_envs}, n_agents={cfg.n_agents}, "
            f"topology={cfg.topology!r}, plant={cfg.plant!r}, device={self.device})"
        )

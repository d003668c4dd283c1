r"""The closed loop: a plant and a policy over a horizon, the one loop every trainer and experiment runs.

Loop closure (sampled data, zero-order hold), for ``k = 0 .. n_steps - 1``::

    y_k              = x_k + v_k                              (plant output, noise v optional)
    (s_{k+1}, u_k)   = policy step (s_k, y_k, dt)             (u_k at the start of the period)
    (theta, x)_{k+1} = plant.step(theta_k, x_k, plant_gain(u_k), dt, w_k)   (u and w held)

``plant`` is a :class:`kuramoto_env.Plant` (the first- or second-order Kuramoto plant, eq. kuramoto
and eq. passive_kuramoto, or the swing equation of a power grid) integrated over each period by
its integrator in ``substeps`` steps; the plant receives ``plant_gain(u) = -u``, the paper's
negative-feedback interconnection (for the swing plant: a passive controller adds damping, and
droop ``u = -k y`` is the controller ``u_c = k y``). ``w`` is a disturbance added to the plant's
input (a grid's event: a power in p.u.), held over every period or given per period.

Cost, eq. (opt_prob): the mean over the ``S`` initial conditions of the time average over
``[0, T]`` of the stage cost ``l = (1/N) [c(z) + beta |u|^2]``, ``c(z) = sum_ij P_ij sin^2(z_j - z_i)``
with ``z`` the frequencies ``x`` (as the authors' code does) or the phases ``theta``, or
``c = sum_i x_i^2`` (``cost_on="deviation"``, the swing plant's frequency deviation). The time
average is the right-endpoint Riemann sum for ``c`` (the state at ``T`` counts, the state at ``0``
does not depend on the parameters) and the left-endpoint sum for ``u`` (``u_k`` is held over
``[t_k, t_{k+1})``)::

    J = mean_S (1 / n_steps) sum_{k=1}^{n_steps} (1/N) [ c(z_k) + beta |u_{k-1}|^2 ]

The ``1/N`` is the authors' normalisation; it does not change the minimiser.

Backends (:func:`choose_backend`, explicit predicates; a test runs each against the generic path):

- ``"generic"``: the step-by-step loop above with autograd; with ``segments > 1`` and autograd on,
  gradient checkpointing over time (:func:`torch.utils.checkpoint.checkpoint`, non-reentrant):
  memory of one segment's edge-sized terms, for one more forward pass;
- ``"fused_euler"``: pH controller (affine Hamiltonian, ``m = 1``) with the Euler step, second-order
  plant under Euler, no disturbance, noise or substeps: the same loop and numbers as one autograd
  node, differentiated by the discrete adjoint (:mod:`train.loop_adjoint`), with ``segments``;
- ``"fused_dg"``: the same with the discrete-gradient controller step (no ``segments``); a step
  whose Newton solve fails sends the rollout to the generic path, whose solver halves that period;
- ``"adjoint"`` (``gradient="adjoint"``): the continuous-time closed loop integrated by
  ``dopri5`` with the running cost as an extra state, gradients by the adjoint method
  (torchdiffeq); the second-order plant and continuous-time policies only, no disturbance.

Memory of backpropagation: autograd keeps every step's edge-sized terms of the plant step
(``|E| x B`` per step). The cost's disagreement term keeps only the per-node trajectory
(:func:`kuramoto_env.physics.disagreement`, a closed-form backward pass).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint

from kuramoto_env import Plant
from kuramoto_env.choices import COST_SIGNALS
from kuramoto_env.graphs import EdgeList
from kuramoto_env.physics import disagreement, edge_sin2, order_parameter, second_order_rhs
from ph_policy import DistributedGRU, PortHamiltonianController, plant_gain, resolve_step

from .loop_adjoint import (
    NotConverged,
    can_fuse,
    can_fuse_dg,
    ph_dg_rollout,
    ph_euler_rollout,
    segment_bounds,
)

__all__ = [
    "BACKENDS",
    "GRADIENTS",
    "Rollout",
    "LoopSystem",
    "closed_loop_rollout",
    "choose_backend",
    "policy_step",
    "is_discrete_time",
    "trajectory_cost",
    "stage_disagreement",
]

BACKENDS = ("generic", "fused_euler", "fused_dg", "adjoint")
"""The loop's implementations (module docstring)."""
GRADIENTS = ("bptt", "adjoint")
"""Gradient methods: backpropagation through the discretised loop, or the adjoint method."""


@dataclass
class Rollout:
    """Result of a closed-loop rollout.

    Attributes:
        cost: scalar cost ``J`` of eq. (opt_prob) (mean over the batch), differentiable.
        cost_per_ic: ``(*B,)`` the cost of each initial condition.
        theta: phases, ``(n_steps + 1, *B, N)`` when recorded, else only the final ``(*B, N)``.
        x: frequencies, same layout as ``theta``.
        u: plant inputs ``plant_gain(u_k)``, ``(n_steps, *B, N)`` when recorded, else ``None``.
        energy: ``(*B,)`` control energy ``int_0^T |u|^2 dt`` (left Riemann sum, ZOH-exact).
        r_final: ``(*B,)`` order parameter of the cost variable ``z`` at ``T``.
        backend: the backend that ran (:data:`BACKENDS`).
        policy_state: the policy's states ``(n_steps + 1, *B, N, n)`` when recorded on the
            generic backend, else ``None``.
    """

    cost: Tensor
    cost_per_ic: Tensor
    theta: Tensor
    x: Tensor
    u: Tensor | None
    energy: Tensor
    r_final: Tensor
    backend: str = "generic"
    policy_state: Tensor | None = None


def is_discrete_time(policy: nn.Module) -> bool:
    """Whether ``policy`` only has a discrete-time ``step`` (the GRU baseline)."""
    return isinstance(policy, DistributedGRU)


def policy_step(
    policy: nn.Module,
    state: Tensor,
    y: Tensor,
    dt: float,
    method: str | None = None,
    structure=None,
) -> tuple[Tensor, Tensor]:
    """One sampling period of a policy: ``(next_state, u_k)`` with ``u_k`` at the start of the step.

    ``method`` is passed to the policy's own ``step`` (the common closed-loop interface of
    :mod:`ph_policy`); ``None`` runs the policy's own step (a pH controller's ``step_method``:
    ``"euler"``, ``"rk4"`` or ``"discrete_gradient"``). The baselines have one step whatever the
    name.
    """
    interface: Any = policy  # step, which nn.Module's type does not declare
    return interface.step(state, y, dt, method=method, structure=structure)


def _structure(policy: Any):
    return policy.structure() if hasattr(policy, "structure") else None


# --------------------------------------------------------------------------- the cost
STAGE_CHUNK = 1 << 20
"""Edge terms per chunk of :func:`stage_disagreement` (4 MiB per intermediate in float32).

Small on purpose: glibc's ``malloc`` serves blocks above its mmap threshold (at most 32 MiB) with
fresh pages from the kernel on every allocation, and touching them costs page faults
(``benchmarks/kernels.py``)."""


def stage_disagreement(z: Tensor, edges: EdgeList) -> Tensor:
    """``sum_ij P_ij sin^2(z_j - z_i)`` of every step of ``z (n_steps, *B, N)``: ``(n_steps, *B)``.

    A chunk of steps at a time: all steps at once would hold ``n_steps x B x |E|`` edge terms.
    Each step's sum is over its own edges, so the numbers are bitwise those of one pass.
    """
    per_step = z[0].numel() // z.shape[-1] * edges.n_edges  # B x |E| edge terms
    chunk = max(1, STAGE_CHUNK // max(1, per_step))
    if chunk >= len(z):
        return disagreement(z, edges)
    return torch.cat([disagreement(part, edges) for part in z.split(chunk)])


def trajectory_cost(
    theta: Tensor,
    x: Tensor,
    u: Tensor,
    edges: EdgeList,
    cost_on: str = "frequency",
    beta: float = 0.0,
    n_steps: int | None = None,
    stage: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """``J`` per condition and its effort part, over the first ``n_steps`` periods of a trajectory.

    ``theta``, ``x`` ``(K + 1, *B, N)`` and ``u`` ``(K, *B, N)`` (the plant's inputs) as a
    recorded :class:`Rollout` holds them; ``n_steps`` defaults to ``K``. Returns
    ``(J, beta mean_k |u_k|^2 / N)``, each ``(*B,)`` (module docstring). ``stage``: the
    disagreement of ``z_1 .. z_K`` when the loop summed it already.
    """
    if cost_on not in COST_SIGNALS:
        raise ValueError(f"unknown cost_on {cost_on!r}; choose one of {COST_SIGNALS}")
    k = u.shape[0] if n_steps is None else n_steps
    z = (theta if cost_on == "phase" else x)[1 : k + 1]
    u_sq = (u[:k] * u[:k]).sum(-1)
    if cost_on == "deviation":
        stage = (z * z).sum(-1)  # sum_i x_i^2, no edge terms
    elif stage is None:  # keeps only z for the backward pass
        stage = stage_disagreement(z, edges)
    if beta:
        stage = stage + beta * u_sq
    n = edges.n_nodes
    return stage.mean(0) / n, beta * u_sq.mean(0) / n


# --------------------------------------------------------------------------- backends
def choose_backend(
    policy: nn.Module,
    plant: Plant,
    controller_step: str,
    *,
    gradient: str = "bptt",
    disturbed: bool = False,
    substeps: int = 1,
    segments: int = 1,
) -> str:
    """The backend :func:`closed_loop_rollout` runs for these options (module docstring).

    ``disturbed``: a disturbance or measurement noise is given.
    """
    if gradient == "adjoint":
        return "adjoint"
    plain = not disturbed and substeps == 1 and plant.losses is None
    args = (policy, plant.kind, plant.integrator, controller_step, plant.coupling)
    if plain and segments == 1 and can_fuse_dg(*args):
        return "fused_dg"
    if plain and can_fuse(*args):
        return "fused_euler"
    return "generic"


def closed_loop_rollout(
    policy: nn.Module,
    plant: Plant,
    theta0: Tensor,
    x0: Tensor,
    dt: float,
    n_steps: int,
    *,
    controller_step: str | None = None,
    w: Tensor | None = None,
    noise: Tensor | None = None,
    substeps: int = 1,
    cost_on: str = "frequency",
    beta: float = 0.0,
    record: bool = False,
    gradient: str = "bptt",
    segments: int = 1,
    backend: str = "auto",
) -> Rollout:
    """Simulate the sampled-data closed loop and return the cost of eq. (opt_prob) (module docstring).

    Args:
        policy: a policy with ``initial_state``, ``step`` (and ``dynamics``, ``structure`` where it
            has them): any of :mod:`ph_policy`.
        plant: the plant's constants (:meth:`kuramoto_env.KuramotoProblem.plant`).
        theta0: initial phases ``(*B, N)``.
        x0: initial frequencies ``(*B, N)`` (for the first-order plant: ``theta'`` before control).
        dt: sampling period ``> 0``.
        n_steps: periods (``T = n_steps dt``).
        controller_step: the policy's step within a period (``"euler"``, ``"rk4"`` or
            ``"discrete_gradient"``); ``None`` (default): the policy's own
            (:func:`ph_policy.resolve_step`, which warns when told another one).
        w: a disturbance added to the plant's input: ``(*B, N)`` held over every period, or
            ``(n_steps, *B, N)``, ``w[k]`` held over period ``k``.
        noise: measurement noise ``(n_steps, *B, N)``: the policy sees ``y_k = x_k + noise[k]``.
        substeps: the plant integrates each period in this many steps of its integrator
            (``dt / substeps`` each), the policy still sampled every ``dt``: a more accurate plant
            under the same controller.
        cost_on: ``"frequency"``, ``"phase"`` or ``"deviation"`` (module docstring).
        beta: weight of ``|u|^2`` in the stage cost.
        record: keep the whole trajectory (and, on the generic backend, the policy's states)
            instead of the last state.
        gradient: ``"bptt"`` (backpropagation through the discretised loop) or ``"adjoint"``
            (the continuous-time loop, module docstring).
        segments: ``> 1``: gradient checkpointing over this many time segments (at most
            ``n_steps`` are used); without autograd it changes nothing.
        backend: ``"auto"`` (:func:`choose_backend`), or one of :data:`BACKENDS` to insist on it
            (``ValueError`` if it does not apply).
    """
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    if not (isinstance(substeps, int) and not isinstance(substeps, bool) and substeps >= 1):
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    if cost_on not in COST_SIGNALS:
        raise ValueError(f"unknown cost_on {cost_on!r}; choose one of {COST_SIGNALS}")
    if gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {GRADIENTS}, got {gradient!r}")
    controller_step = resolve_step(policy, controller_step)
    w_seq = _per_step(w, "w", n_steps, theta0)
    if noise is not None and _per_step(noise, "noise", n_steps, theta0) is None:
        raise ValueError(f"noise must have shape (n_steps, *B, N), got {tuple(noise.shape)}")
    bounds = segment_bounds(n_steps, segments)
    chosen = choose_backend(
        policy,
        plant,
        controller_step,
        gradient=gradient,
        disturbed=w is not None or noise is not None,
        substeps=substeps,
        segments=len(bounds) - 1,
    )
    if backend != "auto":
        if backend not in BACKENDS:
            raise ValueError(f"backend must be 'auto' or one of {BACKENDS}, got {backend!r}")
        if backend != "generic" and backend != chosen:
            raise ValueError(
                f"backend {backend!r} does not apply to this loop (it runs {chosen!r})"
            )
        chosen = backend
    if chosen == "adjoint":
        return _adjoint_rollout(policy, plant, theta0, x0, dt * n_steps, cost_on, beta, w, noise)
    structure = _structure(policy)
    signals = stage = states = None
    if chosen == "fused_dg":
        assert isinstance(policy, PortHamiltonianController)  # can_fuse_dg checked it
        try:
            signals = ph_dg_rollout(policy, theta0, x0, plant.edges, plant.coupling, dt, n_steps)
        except NotConverged:  # the generic path's solver halves the failing period
            chosen = "generic"
    elif chosen == "fused_euler":
        # Without autograd the loop also sums the disagreement from the plant's edge differences
        # (bitwise that of stage_disagreement).
        of = {"frequency": "x", "phase": "theta"}.get(cost_on)
        assert isinstance(policy, PortHamiltonianController)  # can_fuse checked it
        out = ph_euler_rollout(
            policy,
            theta0,
            x0,
            plant.edges,
            plant.coupling,
            dt,
            n_steps,
            structure,
            segments=len(bounds) - 1,
            disagreement_of=of,
        )
        signals, stage = out[:3], (out[3] if len(out) == 4 else None)  # 4 items iff `of` is set
    if signals is None:
        loop = _Loop(policy, plant, dt, controller_step, structure, substeps, w, w_seq, noise)
        if torch.is_grad_enabled() and len(bounds) > 2:
            signals, states = loop.checkpointed(theta0, x0, bounds)
        else:
            signals, states = loop.run(theta0, x0, n_steps, record)
    theta_all, x_all, u_all = signals
    cost_per_ic, _ = trajectory_cost(
        theta_all, x_all, u_all, plant.edges, cost_on, beta, n_steps, stage
    )
    u_sq = (u_all * u_all).sum(-1)
    z_final = (theta_all if cost_on == "phase" else x_all)[-1]
    return Rollout(
        cost=cost_per_ic.mean(),
        cost_per_ic=cost_per_ic,
        theta=theta_all if record else theta_all[-1],
        x=x_all if record else x_all[-1],
        u=u_all if record else None,
        energy=dt * u_sq.sum(0),
        r_final=order_parameter(z_final),
        backend=chosen,
        policy_state=states if record else None,
    )


def _per_step(value: Tensor | None, name: str, n_steps: int, like: Tensor) -> Tensor | None:
    """``value`` if it is given per period ``(n_steps, *B, N)``; ``None`` if held or absent."""
    if value is None or value.dim() != like.dim() + 1:
        return None
    if value.shape[0] != n_steps or value.shape[1:] != like.shape:
        raise ValueError(
            f"a per-period {name} must have shape (n_steps, *B, N) = {(n_steps, *like.shape)}, "
            f"got {tuple(value.shape)}"
        )
    return value


OWN_SAVED_STEPS = ("discrete_gradient",)
"""Policy step methods that keep their own saved tensors inside a checkpointed segment.

The discrete-gradient step's reference solver differentiates inside its forward pass (its Newton
Jacobians come from ``torch.autograd.grad``). Inside a non-reentrant checkpoint every such call
would unpack a dropped tensor and re-run the segment up to it (time quadratic in the segment's
length), so this step runs under pass-through saved-tensor hooks: its saved tensors are kept as in
plain backpropagation, and the plant step's and the cost's edge-sized terms are still recomputed."""


def _pass_through(t: Tensor) -> Tensor:
    return t


class _Loop:
    """The generic backend: the loop body of the module docstring, step by step."""

    def __init__(self, policy, plant, dt, controller_step, structure, substeps, w, w_seq, noise):
        self.policy, self.plant, self.dt = policy, plant, dt
        self.method, self.structure, self.substeps = controller_step, structure, substeps
        self.w, self.w_seq, self.noise = w, w_seq, noise

    def step(self, state, theta, x, k):
        """Period ``k``: ``(state, theta, x, plant input)`` after it."""
        y = x if self.noise is None else x + self.noise[k]
        state, u = policy_step(
            self.policy, state, y.unsqueeze(-1), self.dt, self.method, self.structure
        )
        gain = plant_gain(u)
        w = self.w if self.w_seq is None else self.w_seq[k]
        theta, x = self.plant.step(theta, x, gain, self.dt, w, self.substeps)
        return state, theta, x, gain

    def run(self, theta0, x0, n_steps, record):
        """Every period; ``((thetas, xs, gains), states)``, the states only when recorded."""
        policy = self.policy
        state = policy.initial_state(theta0.shape[:-1], device=theta0.device, dtype=theta0.dtype)
        theta, x = theta0, x0
        states = [state] if record else None
        if torch.is_grad_enabled():
            thetas, xs, us = [theta0], [x0], []
            for k in range(n_steps):
                state, theta, x, gain = self.step(state, theta, x, k)
                thetas.append(theta)
                xs.append(x)
                us.append(gain)
                if states is not None:
                    states.append(state)
            signals = (torch.stack(thetas), torch.stack(xs), torch.stack(us))
        else:
            # Without autograd the trajectory goes into buffers allocated once: a list of small
            # per-step tensors between the large edge-sized temporaries fragments the heap.
            thetas = theta0.new_empty((n_steps + 1, *theta0.shape))
            xs = x0.new_empty((n_steps + 1, *x0.shape))
            us = theta0.new_empty((n_steps, *theta0.shape))
            thetas[0], xs[0] = theta0, x0
            for k in range(n_steps):
                state, theta, x, gain = self.step(state, theta, x, k)
                thetas[k + 1], xs[k + 1], us[k] = theta, x, gain
                if states is not None:
                    states.append(state)
            signals = (thetas, xs, us)
        return signals, (None if states is None else torch.stack(states))

    def checkpointed(self, theta0, x0, bounds):
        """Every period, each time segment's forward run again in the backward pass."""
        policy = self.policy
        state = policy.initial_state(theta0.shape[:-1], device=theta0.device, dtype=theta0.dtype)
        theta, x = theta0, x0
        thetas, xs, us = [theta0[None]], [x0[None]], []
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            state, theta, x, seg_theta, seg_x, seg_u = checkpoint(
                self._segment, state, theta, x, a, b, use_reentrant=False
            )
            thetas.append(seg_theta)
            xs.append(seg_x)
            us.append(seg_u)
        return (torch.cat(thetas), torch.cat(xs), torch.cat(us)), None

    def _segment(self, state, theta, x, a, b):
        own = self.method in OWN_SAVED_STEPS and not is_discrete_time(self.policy)
        thetas, xs, us = [], [], []
        for k in range(a, b):
            with (
                torch.autograd.graph.saved_tensors_hooks(_pass_through, _pass_through)
                if own
                else contextlib.nullcontext()
            ):
                state, theta, x, gain = self.step(state, theta, x, k)
            thetas.append(theta)
            xs.append(x)
            us.append(gain)
        return state, theta, x, torch.stack(thetas), torch.stack(xs), torch.stack(us)


# --------------------------------------------------------------------------- the adjoint backend
class _ClosedLoopODE(nn.Module):
    """The joint continuous-time closed loop with the running cost and energy as extra states."""

    def __init__(self, policy, plant: Plant, beta, cost_on):
        super().__init__()
        self.policy, self.plant, self.beta, self.cost_on = policy, plant, beta, cost_on

    def forward(self, t, s):
        theta, x, xi, _, _ = s
        # The structure is rebuilt at every evaluation so that the adjoint pass can differentiate
        # through it; this path is for exactness, not speed.
        xi_dot, u = self.policy.dynamics(xi, x.unsqueeze(-1), _structure(self.policy))
        gain = plant_gain(u)
        edges = self.plant.edges
        theta_dot, x_dot = second_order_rhs(theta, x, gain, edges, self.plant.coupling)
        z = x if self.cost_on == "frequency" else theta
        u_sq = (gain * gain).sum(-1)
        stage = edge_sin2(z, edges).sum(-1) + self.beta * u_sq
        return theta_dot, x_dot, xi_dot, stage, u_sq


ADJOINT_TOLERANCES = {"method": "dopri5", "rtol": 1e-7, "atol": 1e-9}
"""The adjoint backend's ODE solver and tolerances (torchdiffeq)."""


def _adjoint_rollout(policy, plant, theta0, x0, horizon, cost_on, beta, w, noise) -> Rollout:
    """The continuous-time loop, cost ``(1/T) int_0^T l dt``, gradients by the adjoint method.

    ``torchdiffeq.odeint_adjoint`` over the joint state ``(theta, x, xi)`` plus the running cost
    and energy (``y = x`` and ``u`` are continuous here: no zero-order hold). Only the
    second-order plant: in the first-order plant ``y = theta'`` depends on ``u`` algebraically,
    which has no ODE form for a policy with feed-through.
    """
    from torchdiffeq import odeint_adjoint

    if cost_on == "deviation":
        raise ValueError("the adjoint rollout has no cost_on='deviation'; use gradient='bptt'")
    if plant.kind != "second_order":
        raise ValueError(
            f"the adjoint rollout supports plant='second_order' only, got {plant.kind!r}; "
            "use gradient='bptt'"
        )
    if w is not None or noise is not None:
        raise ValueError("the adjoint rollout takes no disturbance or noise; use gradient='bptt'")
    if is_discrete_time(policy):
        raise ValueError(
            f"{type(policy).__name__} is a discrete-time policy; the adjoint method needs a "
            "continuous-time policy (pH controller or static MLP); use gradient='bptt'"
        )
    batch = theta0.shape[:-1]
    xi0 = policy.initial_state(batch, device=theta0.device, dtype=theta0.dtype)
    zeros = theta0.new_zeros(batch)
    func = _ClosedLoopODE(policy, plant, beta, cost_on)
    t = torch.tensor([0.0, float(horizon)], dtype=theta0.dtype, device=theta0.device)
    params = tuple(p for p in policy.parameters() if p.requires_grad)
    theta, x, xi, c, e = odeint_adjoint(
        func, (theta0, x0, xi0, zeros, zeros), t, adjoint_params=params, **ADJOINT_TOLERANCES
    )
    cost_per_ic = c[-1] / (horizon * plant.n_agents)
    z_final = x[-1] if cost_on == "frequency" else theta[-1]
    return Rollout(
        cost=cost_per_ic.mean(),
        cost_per_ic=cost_per_ic,
        theta=theta[-1],
        x=x[-1],
        u=None,
        energy=e[-1],
        r_final=order_parameter(z_final),
        backend="adjoint",
    )


# --------------------------------------------------------------------------- the loop as a system
class LoopSystem(nn.Module):
    """The closed loop as a system from a plant disturbance ``w`` to an output ``z``.

    State ``(*B, N, 2 + n)``: ``[theta_i, x_i, s_i]`` (``s`` the policy's state). One :meth:`step`
    holds ``w_k`` over ``dt`` and runs one period of :func:`closed_loop_rollout`'s loop (the same
    body); its output is ``output(theta_{k+1}, x_{k+1})`` (default ``x_{k+1}``). The interface is
    the one :func:`ph_policy.analysis.l2_gain` reads (``n_agents``, ``input_dim``,
    ``initial_state``, ``structure``, ``step``), so that function estimates the loop's gain
    ``w -> z`` from below.

    Args:
        policy: the controller.
        plant: the plant.
        rest: ``(theta*, x*)`` of shape ``(N,)`` each, the state :meth:`initial_state` starts
            the plant from (an operating point).
        controller_step: the policy's step; ``None`` (default): its own
            (:func:`ph_policy.resolve_step`).
        output: ``z = output(theta, x)``, ``(*B, N)``.
        substeps: the plant's steps per period.
    """

    input_dim = 1
    policy: Any  # the controller, read through its closed-loop interface (state_dim, ...)

    def __init__(
        self,
        policy: nn.Module,
        plant: Plant,
        rest: tuple[Tensor, Tensor],
        controller_step: str | None = None,
        output: Callable[[Tensor, Tensor], Tensor] | None = None,
        substeps: int = 1,
    ):
        super().__init__()
        self.policy, self.plant, self.rest = policy, plant, rest
        self.controller_step = resolve_step(policy, controller_step)
        self.output, self.substeps = output, substeps
        self.n_agents = plant.n_agents
        self.state_dim = 2 + self.policy.state_dim

    def initial_state(self, batch_shape=(), device=None, dtype=None) -> Tensor:
        """``[theta*, x*, s_0]`` of shape ``(*batch_shape, N, 2 + n)``."""
        theta, x = self.rest
        dtype = theta.dtype if dtype is None else dtype
        device = theta.device if device is None else device
        shape = (*tuple(batch_shape), self.n_agents)
        s = self.policy.initial_state(batch_shape, device=device, dtype=dtype)
        at_rest = [v.to(device=device, dtype=dtype).expand(shape) for v in (theta, x)]
        return torch.cat([torch.stack(at_rest, dim=-1), s], dim=-1)

    def structure(self):
        """The policy's structure (computed once per rollout)."""
        return _structure(self.policy)

    def step(self, state, w, dt, method=None, structure=None) -> tuple[Tensor, Tensor]:
        """``(next state, z_{k+1})`` under ``w_k`` of shape ``(*B, N, 1)``.

        ``method`` is ignored: the policy steps with the constructor's ``controller_step``.
        """
        theta, x, s = state[..., 0], state[..., 1], state[..., 2:]
        loop = _Loop(
            self.policy, self.plant, dt, self.controller_step, structure, self.substeps,
            w.squeeze(-1), None, None,
        )  # fmt: skip
        s, theta, x, _ = loop.step(s, theta, x, 0)
        z = x if self.output is None else self.output(theta, x)
        return torch.cat([torch.stack([theta, x], dim=-1), s], dim=-1), z.unsqueeze(-1)

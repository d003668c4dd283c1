r"""The closed loop (Kuramoto or swing plant + policy) as one differentiable rollout, and the paper's cost.

Loop closure (sampled data, zero-order hold), for ``k = 0 .. n_steps - 1``::

    y_k              = x_k[..., None]                          (plant output, eq. passive_kuramoto)
    (s_{k+1}, u_k)   = policy.step(s_k, y_k, dt, structure=c)  (u_k at the start of the step)
    (theta, x)_{k+1} = plant_step(plant, theta_k, x_k, plant_gain(u_k), ...)   (u held over the step)

``c = policy.structure()`` is computed once per rollout (the parameters do not change within one).
The plant receives ``plant_gain(u) = -u``: the paper's negative-feedback interconnection.

Cost, eq. (opt_prob): the mean over the ``S`` initial conditions of the time average over ``[0, T]``
of the stage cost ``l = (1/N) [sum_ij P_ij sin^2(z_j - z_i) + beta |u|^2]``, with ``z`` the
frequencies ``x`` (as the authors' code does) or the phases ``theta``. The time average is the
right-endpoint Riemann sum over the grid for the disagreement term (the state at ``T`` counts, the
state at ``0`` does not depend on the parameters) and the left-endpoint sum for ``u`` (``u_k`` is
held over ``[t_k, t_{k+1})``)::

    J = mean_S (1 / n_steps) sum_{k=1}^{n_steps} (1/N) [ sin2(z_k) + beta |u_{k-1}|^2 ]

The ``1/N`` is the authors' normalisation; it does not change the minimiser. As ``dt -> 0`` the sum
tends to ``(1/T) int_0^T l dt``, which :func:`adjoint_rollout` integrates exactly (up to the ODE
solver's tolerance) over the continuous-time closed loop, with gradients by the adjoint method.

Swing plant (``plant="swing"``, a power grid; ``docs/grids.md``): ``M_i theta_i'' + D_i theta_i' =
P_i - sum_j K_ij sin(theta_i - theta_j) + u_i + w_i`` with the plant's ``inertia`` ``M`` and
``damping`` ``D`` passed as keywords, ``omega`` read as the injections ``P`` and ``coupling`` as the
factor on ``K_ij`` (1 for a grid). The same negative feedback: the controller's output ``u_c`` (fed
with ``y = theta'`` in rad/s) enters as the injection ``plant_gain(u_c) = -u_c`` (p.u.), so a
passive controller adds damping, and droop ``u = -k y`` is the controller ``u_c = k y``. Its stage
cost is the frequency deviation (``cost_on="deviation"``, the envs' ``x_i^2``)::

    J = mean_S (1 / n_steps) sum_{k=1}^{n_steps} (1/N) [ |x_k|^2 + beta |u_{k-1}|^2 ]

A disturbance ``w`` (e.g. the loss of a machine's power from ``t = 0``: ``w_i = -P_g,i``) is held
over the whole rollout. The swing plant always runs the generic step-by-step loop.

Memory of backpropagation: autograd keeps every step's edge-sized terms (``|E| x B`` per step) of
the plant step, ``O(|E| B n_steps)`` in all. The cost's disagreement term keeps only the per-node
trajectory (:func:`kuramoto_env.physics.disagreement`, a closed-form backward pass). With
``segments = S > 1`` (gradient checkpointing over time) the rollout is cut into ``S`` segments of
consecutive steps (:func:`train.loop_adjoint.segment_bounds`); the forward pass keeps only the
states at the segment boundaries and the per-node trajectory, and the backward pass recomputes one
segment's forward at a time, so the edge-sized terms of one segment are alive at once:
``O(|E| B n_steps / S)`` plus ``S`` boundary states, for about one more forward pass of time. The
fused Euler loop does this inside its discrete adjoint (:mod:`train.loop_adjoint`), the generic
loop through :func:`torch.utils.checkpoint.checkpoint` (non-reentrant). The gradients are those
of plain backpropagation, up to the order of the sums.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint

from kuramoto_env.choices import COST_SIGNALS
from kuramoto_env.graphs import EdgeList
from kuramoto_env.physics import (
    disagreement,
    edge_sin2,
    order_parameter,
    plant_step,
    second_order_rhs,
)
from ph_policy import DistributedGRU, plant_gain

from .loop_adjoint import (
    NotConverged,
    can_fuse,
    can_fuse_dg,
    ph_dg_rollout,
    ph_euler_rollout,
    segment_bounds,
)

__all__ = [
    "Rollout",
    "closed_loop_rollout",
    "adjoint_rollout",
    "policy_step",
    "is_discrete_time",
]


@dataclass
class Rollout:
    """Result of a closed-loop rollout.

    Attributes:
        cost: scalar cost ``J`` of eq. (opt_prob) (mean over the batch), differentiable.
        cost_per_ic: ``(*B,)`` the cost of each initial condition.
        theta: phases, ``(n_steps + 1, *B, N)`` when recorded, else only the final ``(*B, N)``.
        x: frequencies, same layout as ``theta``.
        u: plant gains ``plant_gain(u_k)``, ``(n_steps, *B, N)`` when recorded, else ``None``.
        energy: ``(*B,)`` control energy ``int_0^T |u|^2 dt`` (left Riemann sum, ZOH-exact).
        r_final: ``(*B,)`` order parameter of the cost variable ``z`` at ``T``.
    """

    cost: Tensor
    cost_per_ic: Tensor
    theta: Tensor
    x: Tensor
    u: Tensor | None
    energy: Tensor
    r_final: Tensor


def is_discrete_time(policy: nn.Module) -> bool:
    """Whether ``policy`` only has a discrete-time ``step`` (the GRU baseline)."""
    return isinstance(policy, DistributedGRU)


def policy_step(
    policy: nn.Module,
    state: Tensor,
    y: Tensor,
    dt: float,
    method: str = "euler",
    structure=None,
) -> tuple[Tensor, Tensor]:
    """One sampling period of a policy: ``(next_state, u_k)`` with ``u_k`` at the start of the step.

    ``method`` is passed to the policy's own ``step`` (the common closed-loop interface of
    :mod:`ph_policy`: ``"euler"``, or ``"discrete_gradient"`` for the pH controller), except
    ``"rk4"``, which integrates a continuous-time policy's ``dynamics`` over the period with ``y``
    held (classical Runge-Kutta; ``u_k`` from the state at the start of the period).
    """
    if method != "rk4" or is_discrete_time(policy):
        return policy.step(state, y, dt, method=method, structure=structure)
    d1, u = policy.dynamics(state, y, structure)
    d2, _ = policy.dynamics(state + (dt / 2) * d1, y, structure)
    d3, _ = policy.dynamics(state + (dt / 2) * d2, y, structure)
    d4, _ = policy.dynamics(state + dt * d3, y, structure)
    return state + (dt / 6) * (d1 + 2 * d2 + 2 * d3 + d4), u


def _structure(policy: nn.Module):
    return policy.structure() if hasattr(policy, "structure") else None


def _check_cost_on(cost_on: str) -> None:
    if cost_on not in COST_SIGNALS:
        raise ValueError(f"unknown cost_on {cost_on!r}; choose one of {COST_SIGNALS}")


def closed_loop_rollout(
    policy: nn.Module,
    plant: str,
    theta0: Tensor,
    x0: Tensor,
    omega: Tensor,
    edges: EdgeList,
    coupling: float,
    dt: float,
    n_steps: int,
    method: str = "euler",
    beta: float = 0.0,
    cost_on: str = "frequency",
    record: bool = False,
    policy_method: str | None = None,
    fused: bool = True,
    segments: int = 1,
    plant_substeps: int = 1,
    *,
    inertia: Tensor | None = None,
    damping: Tensor | None = None,
    w: Tensor | None = None,
) -> Rollout:
    """Simulate the sampled-data closed loop and return the cost of eq. (opt_prob).

    Gradients by backpropagation through the discretised rollout. The loop body holds only the
    policy step and the plant step; the structure of the policy, the stage cost and the control
    energy are computed once per rollout (the latter two on the stacked trajectory).

    Args:
        policy: a policy with ``initial_state``, ``structure`` and ``step`` (or ``dynamics``).
        plant: ``"first_order"`` or ``"second_order"`` (see :func:`kuramoto_env.physics.plant_step`).
        theta0: initial phases ``(*B, N)``.
        x0: initial frequencies ``(*B, N)`` (for the first-order plant: ``theta'`` before control).
        omega: natural frequencies, broadcastable to ``(*B, N)`` (first-order plant only).
        edges: the coupling graph.
        coupling: ``K / N``.
        dt: sampling period ``> 0``.
        n_steps: number of periods (``T = n_steps dt``).
        method: ``"euler"`` or ``"rk4"``, the plant's integrator within a period.
        beta: weight of ``|u|^2`` in the stage cost.
        cost_on: ``"frequency"`` (authors' code), ``"phase"`` (paper's text) or ``"deviation"``
            (``sum_i x_i^2``, the swing plant's; module docstring).
        record: keep the whole trajectory (for evaluation and figures) instead of the last state.
        policy_method: the policy's step method (see :func:`policy_step`); default ``method``.
        fused: run the loop through :func:`train.loop_adjoint.ph_euler_rollout` (Euler
            controller step) or :func:`train.loop_adjoint.ph_dg_rollout` (discrete-gradient
            step, without ``segments``) when it applies (:func:`~train.loop_adjoint.can_fuse`,
            :func:`~train.loop_adjoint.can_fuse_dg`): the same loop, discrete-adjoint gradients
            in one autograd node. ``False`` forces the generic step-by-step path.
        segments: ``> 1``: gradient checkpointing over this many time segments (module docstring;
            at most ``n_steps`` are used): memory of one segment's edge-sized terms instead of all
            steps', for one more forward pass; the same gradients up to rounding. ``1``: plain
            backpropagation. Without autograd (``torch.no_grad``) it changes nothing.
        plant_substeps: integrate the plant over each period with this many steps of ``method``
            of length ``dt / plant_substeps``, the policy still sampled every ``dt`` with its
            output held (zero-order hold): a more accurate plant under the same controller. ``1``:
            one plant step per period (what training uses). ``> 1`` runs the step-by-step path.
        inertia: ``M`` of the swing plant, broadcastable to ``(*B, N)`` (p.u. s^2/rad); required
            for ``plant="swing"``, refused otherwise.
        damping: ``D`` of the swing plant, broadcastable to ``(*B, N)``
            (p.u. s/rad), as ``inertia``.
        w: a disturbance added to the plant's input (for the swing plant a power in p.u.):
            ``(*B, N)`` held over every step, or ``(n_steps, *B, N)``, ``w[k]`` held over period
            ``k`` (zero-order hold, as ``u``); it runs the step-by-step path, without ``segments``
            when it varies in time.
    """
    _check_cost_on(cost_on)
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    w_seq = None
    if w is not None and w.dim() == theta0.dim() + 1:
        if tuple(w.shape) != (n_steps, *theta0.shape):
            raise ValueError(
                f"a time-varying w must have shape (n_steps, *B, N) = "
                f"{(n_steps, *theta0.shape)}, got {tuple(w.shape)}"
            )
        if segments > 1:
            raise ValueError("a time-varying w cannot be combined with segments > 1")
        w_seq, w = w, (w[0] if n_steps else w.new_zeros(theta0.shape))
    plant_kw = _plant_keywords(plant, inertia, damping, w)
    if not (isinstance(plant_substeps, int) and plant_substeps >= 1):
        raise ValueError(f"plant_substeps must be an integer >= 1, got {plant_substeps!r}")
    bounds = segment_bounds(n_steps, segments)
    policy_method = method if policy_method is None else policy_method
    structure = _structure(policy)
    batch = theta0.shape[:-1]
    state = policy.initial_state(batch, device=theta0.device, dtype=theta0.dtype)
    signals = None
    fused = fused and plant_substeps == 1 and w is None
    if plant_substeps > 1 and torch.is_grad_enabled() and len(bounds) > 2:
        raise ValueError("plant_substeps > 1 cannot be combined with segments > 1 (checkpointing)")
    if fused and len(bounds) == 2 and can_fuse_dg(policy, plant, method, policy_method, coupling):
        # The discrete-gradient loop as one autograd node (train.loop_adjoint); a step whose
        # solve fails sends the rollout to the step-by-step path, which halves that period.
        try:
            signals = ph_dg_rollout(policy, theta0, x0, edges, coupling, dt, n_steps, structure)
        except NotConverged:
            signals = None
    stage = None  # the disagreement of z_1 .. z_T, when the loop sums it
    if signals is not None:
        theta_all, x_all, u_all = signals
    elif fused and can_fuse(policy, plant, method, policy_method, coupling):
        # The same loop and numbers as below, differentiated by the discrete adjoint in one
        # autograd node (train.loop_adjoint); without autograd it also sums the disagreement
        # from the plant's edge differences (bitwise that of _disagreement below).
        of = {"frequency": "x", "phase": "theta"}.get(cost_on)
        out = ph_euler_rollout(
            policy,
            theta0,
            x0,
            edges,
            coupling,
            dt,
            n_steps,
            structure,
            segments=len(bounds) - 1,
            disagreement_of=of,
        )
        (theta_all, x_all, u_all), stage = out[:3], (out[3] if of else None)
    elif torch.is_grad_enabled() and len(bounds) > 2:
        # Checkpointing over time: each segment's forward runs again in the backward pass.
        step = (policy, plant, omega, edges, coupling, dt, method, policy_method, structure)
        step += (plant_kw,)
        theta, x = theta0, x0
        thetas, xs, us = [theta0[None]], [x0[None]], []
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            state, theta, x, seg_theta, seg_x, seg_u = checkpoint(
                _segment, state, theta, x, b - a, step, use_reentrant=False
            )
            thetas.append(seg_theta)
            xs.append(seg_x)
            us.append(seg_u)
        theta_all, x_all, u_all = torch.cat(thetas), torch.cat(xs), torch.cat(us)
    else:
        theta, x = theta0, x0
        stacked = torch.is_grad_enabled()
        if stacked:
            thetas, xs, us = [theta0], [x0], []
        else:
            # Without autograd the trajectory goes into buffers allocated once: a list of small
            # per-step tensors between the large edge-sized temporaries fragments the heap, and
            # the process grew past 24 GB on the complete graph's held-out set. Same numbers.
            thetas = theta0.new_empty((n_steps + 1, *theta0.shape))
            xs = x0.new_empty((n_steps + 1, *x0.shape))
            us = theta0.new_empty((n_steps, *theta0.shape))
            thetas[0], xs[0] = theta0, x0
        h = dt / plant_substeps
        for k in range(n_steps):
            state, u = policy_step(policy, state, x.unsqueeze(-1), dt, policy_method, structure)
            gain = plant_gain(u)
            if w_seq is not None:
                plant_kw["w"] = w_seq[k]
            for _ in range(plant_substeps):
                theta, x = plant_step(
                    plant, theta, x, gain, omega, edges, coupling, h, method, **plant_kw
                )
            if stacked:
                thetas.append(theta)
                xs.append(x)
                us.append(gain)
            else:
                thetas[k + 1], xs[k + 1], us[k] = theta, x, gain
        if stacked:
            theta_all, x_all, u_all = torch.stack(thetas), torch.stack(xs), torch.stack(us)
        else:
            theta_all, x_all, u_all = thetas, xs, us
    z = x_all[1:] if cost_on != "phase" else theta_all[1:]  # (n_steps, *B, N)
    u_sq = (u_all * u_all).sum(-1)  # (n_steps, *B)
    if cost_on == "deviation":
        stage = (z * z).sum(-1)  # sum_i x_i^2, no edge terms
    elif stage is None:  # keeps only z for the backward pass, so no segments are needed
        stage = _disagreement(z, edges)
    if beta:
        stage = stage + beta * u_sq
    cost_per_ic = stage.mean(0) / edges.n_nodes
    energy = dt * u_sq.sum(0)
    z_final = z[-1]
    return Rollout(
        cost=cost_per_ic.mean(),
        cost_per_ic=cost_per_ic,
        theta=theta_all if record else theta_all[-1],
        x=x_all if record else x_all[-1],
        u=u_all if record else None,
        energy=energy,
        r_final=order_parameter(z_final),
    )


OWN_SAVED_STEPS = ("discrete_gradient",)
"""Policy step methods that keep their own saved tensors inside a checkpointed segment.

The discrete-gradient step's reference solver differentiates inside its forward pass (its Newton
Jacobians come from ``torch.autograd.grad``). Inside a non-reentrant checkpoint every such call
would unpack a dropped tensor and re-run the segment up to it (time quadratic in the segment's
length), so this step runs under pass-through saved-tensor hooks: its saved tensors are kept as in
plain backpropagation, and the plant step's and the cost's edge-sized terms are still recomputed."""


def _pass_through(t: Tensor) -> Tensor:
    return t


def _segment(state, theta, x, n, step):
    """``n`` steps of the generic loop; the state reached and the segment's stacked signals.

    Returns ``(state, theta, x, thetas, xs, gains)`` with ``thetas``, ``xs``: the states after each
    step ``(n, *B, N)`` and ``gains`` the plant's inputs ``(n, *B, N)``.
    """
    policy, plant, omega, edges, coupling, dt, method, policy_method, structure, plant_kw = step
    own = policy_method in OWN_SAVED_STEPS and not is_discrete_time(policy)
    thetas, xs, us = [], [], []
    for _ in range(n):
        with (
            torch.autograd.graph.saved_tensors_hooks(_pass_through, _pass_through)
            if own
            else contextlib.nullcontext()
        ):
            state, u = policy_step(policy, state, x.unsqueeze(-1), dt, policy_method, structure)
        gain = plant_gain(u)
        theta, x = plant_step(plant, theta, x, gain, omega, edges, coupling, dt, method, **plant_kw)
        thetas.append(theta)
        xs.append(x)
        us.append(gain)
    return state, theta, x, torch.stack(thetas), torch.stack(xs), torch.stack(us)


def _plant_keywords(plant: str, inertia, damping, w) -> dict:
    """The keywords of :func:`~kuramoto_env.physics.plant_step` beyond the Kuramoto plants' own.

    Empty for a Kuramoto plant without ``w``, so those loops call the physics exactly as before.
    """
    if plant == "swing":
        if inertia is None or damping is None:
            raise ValueError("plant='swing' needs inertia= and damping= (the grid's M and D)")
        kw = {"inertia": inertia, "damping": damping}
    elif inertia is not None or damping is not None:
        raise ValueError(f"inertia= and damping= belong to plant='swing', got plant={plant!r}")
    else:
        kw = {}
    if w is not None:
        kw["w"] = w
    return kw


STAGE_CHUNK = 1 << 20
"""Edge terms per chunk of :func:`_disagreement` (4 MiB per intermediate in float32).

Small on purpose: glibc's ``malloc`` serves blocks above its mmap threshold (at most 32 MiB) with
fresh pages from the kernel on every allocation, and touching them costs page faults: the
disagreement of a 30-step trajectory of a million edges took 16.9 ms per step in chunks of
``2^24`` terms and 6.4 ms in chunks of ``2^20`` (``benchmarks/kernels.py``)."""


def _disagreement(z: Tensor, edges: EdgeList) -> Tensor:
    """``sum_ij P_ij sin^2(z_j - z_i)`` of every step, ``(n_steps, *B)``, a chunk of steps at a time.

    All steps at once would hold ``n_steps x B x |E|`` edge terms: 5 GB per intermediate for the
    complete graph's 1,024 held-out conditions over 5 T. Chunking over time leaves every sum as it
    was (each step's sum is over its own edges), so the numbers are bitwise the same.
    """
    per_step = z[0].numel() // z.shape[-1] * edges.n_edges  # B x |E| edge terms
    chunk = max(1, STAGE_CHUNK // max(1, per_step))
    if chunk >= len(z):
        return disagreement(z, edges)
    return torch.cat([disagreement(part, edges) for part in z.split(chunk)])


class _ClosedLoopODE(nn.Module):
    """The joint continuous-time closed loop with the running cost and energy as extra states."""

    def __init__(self, policy, plant, omega, edges, coupling, beta, cost_on):
        super().__init__()
        self.policy = policy
        self.plant = plant
        self.omega = omega
        self.edges = edges
        self.coupling = coupling
        self.beta = beta
        self.cost_on = cost_on

    def forward(self, t, s):
        theta, x, xi, _, _ = s
        # The structure is rebuilt at every evaluation so that the adjoint pass can differentiate
        # through it; this path is for exactness, not speed.
        xi_dot, u = self.policy.dynamics(xi, x.unsqueeze(-1), _structure(self.policy))
        gain = plant_gain(u)
        theta_dot, x_dot = second_order_rhs(theta, x, gain, self.edges, self.coupling)
        z = x if self.cost_on == "frequency" else theta
        u_sq = (gain * gain).sum(-1)
        stage = edge_sin2(z, self.edges).sum(-1) + self.beta * u_sq
        return theta_dot, x_dot, xi_dot, stage, u_sq


def adjoint_rollout(
    policy: nn.Module,
    plant: str,
    theta0: Tensor,
    x0: Tensor,
    omega: Tensor,
    edges: EdgeList,
    coupling: float,
    horizon: float,
    beta: float = 0.0,
    cost_on: str = "frequency",
    method: str = "dopri5",
    rtol: float = 1e-7,
    atol: float = 1e-9,
    options: dict | None = None,
) -> Rollout:
    """The continuous-time closed loop, cost ``(1/T) int_0^T l dt``, gradients by the adjoint method.

    Uses ``torchdiffeq.odeint_adjoint`` over the joint state ``(theta, x, xi)`` plus the running cost
    and energy (``y = x`` and ``u`` are continuous here: no zero-order hold). Only continuous-time
    policies (with ``dynamics``: the pH controller, the static MLPs) qualify; a discrete-time policy
    such as the GRU raises ``ValueError``. Only the second-order plant: in the first-order plant
    the output ``y = theta'`` depends on ``u`` algebraically, which has no ODE form for a policy
    with feed-through (use ``gradient="bptt"`` there).
    """
    from torchdiffeq import odeint_adjoint

    _check_cost_on(cost_on)
    if cost_on == "deviation":
        raise ValueError("the adjoint rollout has no cost_on='deviation'; use gradient='bptt'")
    if plant != "second_order":
        raise ValueError(
            f"the adjoint rollout supports plant='second_order' only, got {plant!r}; "
            "use gradient='bptt'"
        )
    if is_discrete_time(policy):
        raise ValueError(
            f"{type(policy).__name__} is a discrete-time policy; the adjoint method needs a "
            "continuous-time policy (pH controller or static MLP); use gradient='bptt'"
        )
    batch = theta0.shape[:-1]
    xi0 = policy.initial_state(batch, device=theta0.device, dtype=theta0.dtype)
    zeros = theta0.new_zeros(batch)
    func = _ClosedLoopODE(policy, plant, omega, edges, coupling, beta, cost_on)
    t = torch.tensor([0.0, float(horizon)], dtype=theta0.dtype, device=theta0.device)
    params = tuple(p for p in policy.parameters() if p.requires_grad)
    theta, x, xi, c, e = odeint_adjoint(
        func,
        (theta0, x0, xi0, zeros, zeros),
        t,
        rtol=rtol,
        atol=atol,
        method=method,
        options=options,
        adjoint_params=params,
    )
    cost_per_ic = c[-1] / (horizon * edges.n_nodes)
    z_final = x[-1] if cost_on == "frequency" else theta[-1]
    return Rollout(
        cost=cost_per_ic.mean(),
        cost_per_ic=cost_per_ic,
        theta=theta[-1],
        x=x[-1],
        u=None,
        energy=e[-1],
        r_final=order_parameter(z_final),
    )

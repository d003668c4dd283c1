r"""One plant's constants bundled with its step: what a closed loop needs to advance the physics.

:class:`Plant` holds everything :func:`kuramoto_env.physics.plant_step` takes besides the state,
the input and the step: the plant's kind, the coupling graph, ``omega`` (the swing plant's
injections ``P``), the coupling ``K / N`` (the swing plant's factor on ``K_ij``), ``M`` and ``D``
of the swing plant, and the integrator. :meth:`kuramoto_env.KuramotoProblem.plant` builds one for
a network; the trainers' closed loop (``train.closed_loop``) advances it with :meth:`Plant.step`.
Sign convention and units: :mod:`kuramoto_env.physics` (a positive gain is attractive; the swing
plant's input is an injected power).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, cast

from torch import Tensor

from .choices import INTEGRATORS, PLANTS
from .graphs import EdgeList
from .physics import TransferConductances, plant_step

__all__ = ["Plant"]


@dataclass(frozen=True, eq=False)
class Plant:
    """A plant's constants and its step over one sampling period (module docstring).

    Attributes:
        kind: ``"first_order"`` (eq. kuramoto), ``"second_order"`` (eq. passive_kuramoto) or
            ``"swing"``.
        edges: the coupling graph (weights ``P_ij``; the swing plant's ``K_ij``).
        omega: natural frequencies (the swing plant's injections ``P``), broadcastable to
            ``(*B, N)``; ``None`` for the second-order plant, which does not read them.
        coupling: ``K / N`` (the swing plant's factor on ``K_ij``), a float or broadcastable to
            ``(*B, 1)``.
        integrator: ``"euler"`` or ``"rk4"`` over each (sub)step, the input held.
        inertia, damping: ``M`` and ``D`` of the swing plant (``None`` for the others).
        losses: the swing plant's transfer conductances (the lossy variant of
            :mod:`kuramoto_env.physics`; :func:`kuramoto_env.power_grid.transfer_conductances`);
            ``None``: lossless. A lossy plant runs on the generic closed loop only.
    """

    kind: str
    edges: EdgeList
    omega: Tensor | None
    coupling: float | Tensor
    integrator: str = "euler"
    inertia: Tensor | None = None
    damping: Tensor | None = None
    losses: TransferConductances | None = None

    def __post_init__(self) -> None:
        if self.kind not in PLANTS:
            raise ValueError(f"plant kind must be one of {PLANTS}, got {self.kind!r}")
        if self.omega is None and self.kind != "second_order":
            raise ValueError(f"the {self.kind} plant needs omega")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {self.integrator!r}")
        swing = self.inertia is not None and self.damping is not None
        if (self.kind == "swing") != swing or (self.inertia is None) != (self.damping is None):
            raise ValueError("the swing plant, and only it, needs inertia and damping")
        if self.losses is not None and self.kind != "swing":
            raise ValueError(
                f"transfer conductances apply to the swing plant only, not {self.kind!r}"
            )

    @property
    def n_agents(self) -> int:
        """Number of nodes ``N``."""
        return self.edges.n_nodes

    def replace(self, **changes) -> Plant:
        """A copy with ``changes`` (e.g. another ``integrator``)."""
        return dataclasses.replace(self, **changes)

    def step(
        self,
        theta: Tensor,
        x: Tensor,
        u: Tensor,
        dt: float,
        w: Tensor | None = None,
        substeps: int = 1,
    ) -> tuple[Tensor, Tensor]:
        """``(theta, x)`` after one sampling period ``dt`` under the held input ``u (*B, N)``.

        The period is integrated by ``substeps`` steps of :attr:`integrator` of length
        ``dt / substeps`` (:func:`kuramoto_env.physics.plant_step`); ``w`` is a disturbance added
        to the input, held over the period.
        """
        h = dt / substeps
        kw: dict[str, Any] = {}
        if self.kind == "swing":
            kw = {"inertia": self.inertia, "damping": self.damping, "losses": self.losses}
        # None only for the second-order plant, whose step does not read omega (__post_init__)
        omega = cast(Tensor, self.omega)
        for _ in range(substeps):
            theta, x = plant_step(
                self.kind,
                theta,
                x,
                u,
                omega,
                self.edges,
                self.coupling,
                h,
                self.integrator,
                w,
                **kw,
            )
        return theta, x

r"""Power-grid data for the swing plant: IEEE test systems from pandapower, Kron-reduced.

:func:`load_grid` turns one of pandapower's bundled test cases (:data:`GRID_CASES`) into a
:class:`GridModel`, the constants of the swing equation (``kuramoto_env.physics``, ``plant="swing"``)::

    M_i theta_i'' + D_i theta_i' = P_i - sum_j K_ij sin(theta_i - theta_j) + u_i + w_i

with one node per generator bus. The pipeline (``docs/grids.md`` gives the reasons and sources) is the
classical machine model with constant-impedance loads, reduced to the machines' internal nodes
(Kron reduction; Dorfler and Bullo, "Kron reduction of graphs with applications to electrical
networks", IEEE Trans. Circuits Syst. I 60, 2013; the "effective network" model of Nishikawa and
Motter, "Comparative analysis of existing models for power-grid synchronization", New J. Phys. 17,
2015):

1. the AC power flow of pandapower (``pandapower.runpp``) gives every bus voltage ``V_k`` and every
   machine's output ``S_g = P_g + j Q_g``; machines (``gen`` and ``ext_grid``) at one bus are merged
   into one;
2. each machine is an EMF ``E_i = V_i + j x'_d,i I_i`` (``I_i = conj(S_i / V_i)``) behind its transient
   reactance ``x'_d,i``; each load (and static generator, with the opposite sign) becomes the constant
   admittance ``(P_L - j Q_L) / |V_k|^2`` of its operating point;
3. every bus is eliminated from the network's admittance matrix (pandapower's ``Ybus``, lines,
   transformers, shunts and line charging included) plus the loads and the machine reactances:
   ``Y_red = Y_d - Y_d C^T (Y_bus + Y_L + C Y_d C^T)^{-1} C Y_d`` over the internal nodes;
4. ``K_ij = |E_i| |E_j| B_ij`` with ``B = Im Y_red`` (the lossless part; ``G = Re Y_red`` is frozen at
   the operating point), the operating point ``theta*_i = arg E_i``, and
   ``P_i = sum_j K_ij sin(theta*_i - theta*_j)``, the machine's power less what its conductances
   take at the operating point, so that ``theta*`` (with ``theta' = 0``) is an exact equilibrium;
   the transfer conductances ``G'_ij = |E_i| |E_j| G_ij`` (``i != j``) are kept beside the model
   (:attr:`GridModel.conductance`) for the lossy plant of :func:`transfer_conductances`, which
   adds ``-sum_j G'_ij [cos(theta_i - theta_j) - cos(theta*_i - theta*_j)]`` to the swing
   equation's right-hand side (the same equilibrium ``theta*``);
5. ``M_i = 2 H_i S_i / (2 pi f_0 S_base)`` and ``D_i = d_i S_i / (2 pi f_0 S_base)`` from the inertia
   constant ``H_i`` (s) and the damping ``d_i`` (p.u. power per p.u. speed) on the machine's rating
   ``S_i`` (documented defaults: pandapower's cases carry no dynamic data; for case39 the published
   ``H`` and ``x'_d`` of :data:`PUBLISHED_MACHINES` on request, ``machine_data="published"``).

pandapower is an optional dependency (``pip install ph-kuramoto[grid]``); importing this module does
not import it, :func:`load_grid` does.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import networkx as nx
import numpy as np
import torch

from .choices import MACHINE_DATA

__all__ = [
    "GRID_CASES",
    "GRID_PARAMS",
    "PUBLISHED_MACHINES",
    "MACHINE_DATA",
    "GridModel",
    "load_grid",
    "grid_from_pandapower",
    "bundled_reduction",
    "write_bundled",
    "BUNDLED_FILE",
    "check_grid_params",
    "transfer_conductances",
]

GRID_CASES = {"case9": 3, "case39": 10, "case118": 54}
"""The bundled pandapower cases the loader accepts, with their number of generator buses (agents)."""

GRID_PARAMS: dict[str, Any] = {
    "inertia_h": 5.0,
    "damping_d": 2.0,
    "xd_prime": 0.3,
    "comm_threshold": 0.0,
    "machine_data": "uniform",
}
"""Loader parameters (``KuramotoConfig.grid_params``) and their defaults: the inertia constant ``H``
(s) and damping ``d`` (p.u. power per p.u. speed) of every machine, and its transient reactance
``x'_d`` (p.u.), all on the machine's own rating; ``comm_threshold``: the communication graph keeps
the couplings ``K_ij >= comm_threshold * max K`` (0: every coupling) and a maximum spanning tree;
``machine_data``: ``"uniform"`` (``inertia_h`` and ``xd_prime`` for every machine) or
``"published"`` (each machine's own ``H`` and ``x'_d`` from :data:`PUBLISHED_MACHINES`, where a
case has them; ``damping_d`` still applies)."""


PUBLISHED_MACHINES = {
    "case39": {
        30: (42.0, 0.031),
        31: (30.3, 0.0697),
        32: (35.8, 0.0531),
        33: (28.6, 0.0436),
        34: (26.0, 0.132),
        35: (34.8, 0.05),
        36: (26.4, 0.049),
        37: (24.3, 0.057),
        38: (34.5, 0.057),
        39: (500.0, 0.006),
    },
}
"""Published machine data by bus number: ``(H, x'_d)`` on the system base (100 MVA; s, p.u.).

case39: the New England system's classical-machine data of Athay, Podmore and Virmani, "A
practical method for the direct analysis of transient stability", IEEE Trans. Power App. Syst.
PAS-98 (1979), as tabulated by M. A. Pai, "Energy Function Analysis for Power System Stability"
(Kluwer, 1989); the same values, as ``M = 2H`` and ``x'_d`` on 1000 MVA, are in the IEEE 39-bus
case of the PSAT and ANDES simulators. The bus-39 machine stands for the rest of the US-Canada
interconnection (hence ``H = 500 s``). These sources give no damping (``D = 0``)."""


@dataclass(frozen=True, eq=False)
class GridModel:
    """The swing-equation constants of a grid reduced to its ``N`` generator buses.

    Per-unit quantities are on the system base ``base_mva``; arrays are float64, shape ``(N,)``
    unless stated.

    Attributes:
        name: the case's name.
        gen_bus: pandapower bus index of each node.
        inertia: ``M_i`` (p.u. s^2/rad).
        damping: ``D_i`` (p.u. s/rad).
        power: ``P_i`` (p.u.), the injections that balance the network at ``theta_star``.
        theta_star: the operating point (rad), the internal EMF angles of the power flow.
        coupling: ``(N, N)`` symmetric ``K_ij`` (p.u.), zero diagonal.
        conductance: ``(N, N)`` symmetric transfer conductances ``G'_ij = |E_i| |E_j| G_ij``
            (p.u., ``G = Re Y_red``), zero diagonal; the lossless model leaves them out
            (:func:`transfer_conductances` puts them back).
        emf: ``|E_i|`` (p.u.).
        machine_power: ``P_g,i`` of the power flow (p.u.).
        rating_mva: the machine rating ``S_i`` (MVA) that scales ``H``, ``d`` and ``x'_d``.
        conductance_ratio: ``max |G_ij / B_ij|`` over the couplings: how much the lossless
            approximation neglects.
        base_mva: system base power (MVA).
        f_hz: nominal frequency (Hz).
        params: the loader parameters used (:data:`GRID_PARAMS`).
    """

    name: str
    gen_bus: np.ndarray
    inertia: np.ndarray
    damping: np.ndarray
    power: np.ndarray
    theta_star: np.ndarray
    coupling: np.ndarray
    conductance: np.ndarray
    emf: np.ndarray
    machine_power: np.ndarray
    rating_mva: np.ndarray
    conductance_ratio: float
    base_mva: float
    f_hz: float
    params: dict[str, float]

    def __post_init__(self) -> None:
        for value in vars(self).values():  # shared through load_grid's cache: read-only arrays
            if isinstance(value, np.ndarray):
                value.setflags(write=False)

    @property
    def n_nodes(self) -> int:
        """Number of generator buses ``N``."""
        return int(self.gen_bus.shape[0])

    def graph(self) -> nx.Graph:
        """The coupling graph: nodes ``0..N-1``, an edge of weight ``K_ij`` for every ``K_ij > 0``."""
        return _graph_of(self.coupling, self.coupling > 0)

    def comm_graph(self, threshold: float | None = None) -> nx.Graph:
        """The communication graph: couplings ``K_ij >= threshold * max K`` and a maximum spanning tree.

        ``threshold`` defaults to ``params["comm_threshold"]``; 0 gives the coupling graph. The
        spanning tree (of the coupling graph, by ``K``) keeps every agent in touch with another.
        """
        threshold = self.params["comm_threshold"] if threshold is None else float(threshold)
        keep = self.coupling >= threshold * self.coupling.max()
        keep &= self.coupling > 0
        graph = _graph_of(self.coupling, keep)
        graph.add_edges_from(nx.maximum_spanning_tree(self.graph()).edges(data=True))
        return graph

    def equilibrium_residual(self) -> float:
        """``max_i |P_i - sum_j K_ij sin(theta*_i - theta*_j)|`` (0 up to rounding)."""
        d = self.theta_star[:, None] - self.theta_star[None, :]
        return float(np.abs(self.power - (self.coupling * np.sin(d)).sum(1)).max())

    def summary(self) -> dict[str, Any]:
        """A few numbers of the model (sizes, ranges, the operating point) as plain types."""
        k = self.coupling[self.coupling > 0]
        d = self.theta_star[:, None] - self.theta_star[None, :]
        return {
            "name": self.name,
            "generators": self.n_nodes,
            "edges": int(k.size // 2),
            "K_min": float(k.min()),
            "K_max": float(k.max()),
            "max_angle_difference": float(np.abs(d).max()),
            "P_min": float(self.power.min()),
            "P_max": float(self.power.max()),
            "M_min": float(self.inertia.min()),
            "M_max": float(self.inertia.max()),
            "conductance_ratio": self.conductance_ratio,
            "equilibrium_residual": self.equilibrium_residual(),
        }


def _graph_of(coupling: np.ndarray, keep: np.ndarray) -> nx.Graph:
    n = coupling.shape[0]
    graph = nx.Graph()
    graph.add_nodes_from(range(n))
    i, j = np.nonzero(np.triu(keep, 1))
    graph.add_weighted_edges_from(
        (int(a), int(b), float(coupling[a, b])) for a, b in zip(i, j, strict=True)
    )
    return graph


def check_grid_params(params: dict[str, Any]) -> dict[str, float]:
    """:data:`GRID_PARAMS` updated by ``params``, checked (``ValueError`` on a bad key or value)."""
    unknown = sorted(set(params) - set(GRID_PARAMS))
    if unknown:
        raise ValueError(
            f"unknown grid parameter(s) {unknown}; valid parameters are {sorted(GRID_PARAMS)}"
        )
    out = {**GRID_PARAMS, **params}
    if out["machine_data"] not in MACHINE_DATA:
        raise ValueError(
            f"grid parameter machine_data must be {' or '.join(map(repr, MACHINE_DATA))}, "
            f"got {out['machine_data']!r}"
        )
    if out["machine_data"] == "published":
        for name in ("inertia_h", "xd_prime"):
            if name in params and params[name] != GRID_PARAMS[name]:
                raise ValueError(
                    f"grid parameter {name} cannot be combined with machine_data='published' "
                    "(the published data give every machine's H and x'_d)"
                )
    for name, value in out.items():
        if name == "machine_data":
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"grid parameter {name} must be a number, got {value!r}")
        value = float(value)
        lower_ok = value >= 0 if name in ("damping_d", "comm_threshold") else value > 0
        if not (math.isfinite(value) and lower_ok):
            bound = ">= 0" if name in ("damping_d", "comm_threshold") else "> 0"
            raise ValueError(
                f"grid parameter {name} must be a finite number {bound}, got {value!r}"
            )
        out[name] = value
    if out["comm_threshold"] > 1:
        raise ValueError(f"grid parameter comm_threshold must be <= 1, got {out['comm_threshold']}")
    return out


def _import_pandapower():
    try:
        import pandapower
        import pandapower.networks
    except ImportError:
        raise ImportError(
            "the power-grid cases need pandapower: pip install 'ph-kuramoto[grid]'"
        ) from None
    return pandapower


def load_grid(case: str, source: str = "auto", **params: float) -> GridModel:
    """The :class:`GridModel` of a pandapower test case (cached per case, source and parameters).

    The reduced networks of :data:`GRID_CASES` at the default ``xd_prime`` ship with the package
    (the package data file :data:`BUNDLED_FILE`, written by ``python -m
    kuramoto_env.make_grid_data`` from pandapower and checked against it by the tests), so those
    need no pandapower.

    Args:
        case: one of :data:`GRID_CASES` (``"case9"``, ``"case39"``: the IEEE 39-bus New England
            system, ``"case118"``: the IEEE 118-bus system).
        source: ``"auto"`` (the bundled reduction where it applies, else pandapower),
            ``"bundled"`` or ``"pandapower"`` (power flow and reduction run now).
        **params: loader parameters, :data:`GRID_PARAMS`.

    Raises:
        ValueError: an unknown case, source or parameter, or a bad parameter value.
        ImportError: pandapower is needed and not installed.
    """
    if case not in GRID_CASES:
        raise ValueError(f"unknown grid {case!r}; choose one of {tuple(GRID_CASES)}")
    if source not in ("auto", "bundled", "pandapower"):
        raise ValueError(f"source must be 'auto', 'bundled' or 'pandapower', got {source!r}")
    checked = check_grid_params(params)
    _published(case, checked)  # a clear error before any bundled lookup
    default_xd = checked["xd_prime"] == GRID_PARAMS["xd_prime"]
    if source == "bundled" and not default_xd:
        raise ValueError(
            f"the bundled reductions are at xd_prime={GRID_PARAMS['xd_prime']}; use source='pandapower'"
        )
    if source == "auto":
        source = "bundled" if default_xd else "pandapower"
    return _load_cached(case, source, tuple(sorted(checked.items())))


@functools.lru_cache(maxsize=16)
def _load_cached(case: str, source: str, params: tuple[tuple[str, float], ...]) -> GridModel:
    par = dict(params)
    if source == "bundled":
        key = case if par["machine_data"] == "uniform" else f"{case}:published"
        return _model(case, bundled_reduction(key), par)
    pandapower = _import_pandapower()
    net = getattr(pandapower.networks, case)()
    model = grid_from_pandapower(net, name=case, **par)
    if model.n_nodes != GRID_CASES[case]:  # the table above is what configs check against
        raise RuntimeError(
            f"{case}: pandapower gives {model.n_nodes} generator buses, expected {GRID_CASES[case]}"
        )
    return model


def grid_from_pandapower(net: Any, name: str = "grid", **params: float) -> GridModel:
    """The :class:`GridModel` of a pandapower network (its power flow is run here).

    The steps of the module docstring. Uses pandapower's internal admittance matrix
    (``net._ppc["internal"]["Ybus"]`` and the bus lookup ``net._pd2ppc_lookups["bus"]``), the one
    its power flow solved with.

    Args:
        net: a ``pandapowerNet`` with at least two in-service machines (``gen`` or ``ext_grid``).
        name: the model's name.
        **params: loader parameters, :data:`GRID_PARAMS`.
    """
    par = check_grid_params(params)
    published = _published(name, par)
    return _model(name, reduce_network(net, par["xd_prime"], name, published), par)


def _published(name: str, par: dict) -> dict | None:
    """The published machine table of ``name`` when ``machine_data='published'`` (else ``None``)."""
    if par["machine_data"] != "published":
        return None
    if name not in PUBLISHED_MACHINES:
        raise ValueError(
            f"no published machine data for {name!r}; cases with them: {tuple(PUBLISHED_MACHINES)}"
        )
    return PUBLISHED_MACHINES[name]


def reduce_network(
    net: Any, xd_prime: float, name: str = "grid", published: dict | None = None
) -> dict[str, Any]:
    """Steps 1 to 4 of the module docstring: the reduced network of ``net`` at ``x'_d = xd_prime``.

    ``published``: a table of :data:`PUBLISHED_MACHINES` (bus number -> ``(H, x'_d)``, system base),
    whose reactances then replace ``xd_prime``; every machine's bus must be in it.

    Returns plain arrays: ``gen_bus``, ``bus_number`` (the case's own numbering, pandapower's bus
    ``name``), ``rating_mva``, ``emf`` (``|E|``), ``theta_star``, ``machine_power``, ``coupling``
    and ``conductance`` (``(N, N)``), ``y_red`` (the reduced admittance matrix, complex, ``(N, N)``),
    and ``conductance_ratio``, ``base_mva``, ``f_hz``.
    """
    pandapower = _import_pandapower()
    pandapower.runpp(net, numba=False)
    try:
        lookup = np.asarray(net._pd2ppc_lookups["bus"])
        y_bus = net._ppc["internal"]["Ybus"].toarray()
    except (AttributeError, KeyError, TypeError) as err:  # pandapower's internals moved
        raise RuntimeError(f"cannot read pandapower's admittance matrix: {err!r}") from None
    s_base, f_hz = float(net.sn_mva), float(net.f_hz)
    n_bus = y_bus.shape[0]

    bus_ids = net.bus.index.to_numpy()
    volt = np.zeros(n_bus, dtype=complex)
    res_bus = net.res_bus.loc[bus_ids]
    volt[lookup[bus_ids]] = res_bus.vm_pu.to_numpy() * np.exp(
        1j * np.deg2rad(res_bus.va_degree.to_numpy())
    )

    # loads (and static generators, injecting) as constant admittances of the operating point
    s_load = np.zeros(n_bus, dtype=complex)
    for table, result, sign in (
        (net.load, net.res_load, 1.0),
        (net.sgen, net.res_sgen, -1.0),
    ):
        on = table.index[table.in_service.to_numpy(bool)]
        if len(on):
            res = result.loc[on]
            value = (res.p_mw.to_numpy() + 1j * res.q_mvar.to_numpy()) / s_base
            np.add.at(s_load, lookup[table.bus.loc[on].to_numpy()], sign * value)
    y_load = np.conj(s_load) / np.abs(volt) ** 2

    # machines, merged per bus
    machines: dict[int, list[float]] = {}
    for table, result in ((net.ext_grid, net.res_ext_grid), (net.gen, net.res_gen)):
        for idx in table.index[table.in_service.to_numpy(bool)]:
            b = int(lookup[table.bus[idx]])
            s = (float(result.p_mw[idx]), float(result.q_mvar[idx]))
            entry = machines.setdefault(b, [0.0, 0.0, 0.0, int(table.bus[idx])])
            entry[0] += s[0] / s_base
            entry[1] += s[1] / s_base
            entry[2] += _rating(table, idx, s, s_base)
    if len(machines) < 2:
        raise ValueError(f"{name}: needs at least two generator buses, got {len(machines)}")
    buses = sorted(machines)
    n = len(buses)
    s_gen = np.array([machines[b][0] + 1j * machines[b][1] for b in buses])
    rating = np.array([machines[b][2] for b in buses])
    gen_bus = np.array([machines[b][3] for b in buses], dtype=np.int64)

    bus_number = np.array([_bus_number(net, b) for b in gen_bus], dtype=np.int64)
    v_gen = volt[buses]
    if published is None:
        xd = xd_prime * s_base / rating  # machine base -> system base
    else:
        missing = sorted(set(bus_number.tolist()) - set(published))
        if missing:
            raise ValueError(f"{name}: no published data for the machines at buses {missing}")
        xd = np.array([published[int(b)][1] for b in bus_number])  # already on the system base
    emf = v_gen + 1j * xd * np.conj(s_gen / v_gen)
    inc = np.zeros((n_bus, n))
    inc[buses, np.arange(n)] = 1.0
    y_d = 1.0 / (1j * xd)
    y_bb = y_bus + np.diag(y_load) + inc @ np.diag(y_d) @ inc.T
    y_red = np.diag(y_d) - (y_d[:, None] * inc.T) @ np.linalg.solve(y_bb, inc * y_d[None, :])

    off = ~np.eye(n, dtype=bool)
    b_red, g_red = y_red.imag, y_red.real
    mag = np.abs(emf)
    coupling = np.where(off, mag[:, None] * mag[None, :] * b_red, 0.0)
    coupling = 0.5 * (coupling + coupling.T)
    conductance = np.where(off, mag[:, None] * mag[None, :] * g_red, 0.0)
    conductance = 0.5 * (conductance + conductance.T)
    if np.any(coupling[off] < 0):
        raise ValueError(f"{name}: the reduced network has negative couplings (capacitive)")
    nz = off & (b_red != 0)
    return {
        "gen_bus": gen_bus,
        "bus_number": bus_number,
        "rating_mva": rating,
        "emf": mag,
        "theta_star": np.angle(emf),
        "machine_power": s_gen.real,
        "coupling": coupling,
        "conductance": conductance,
        "y_red": y_red,
        "conductance_ratio": float(np.abs(g_red[nz] / b_red[nz]).max()) if nz.any() else 0.0,
        "base_mva": s_base,
        "f_hz": f_hz,
    }


def _model(name: str, red: dict[str, Any], par: dict[str, float]) -> GridModel:
    """Step 4's injections and step 5's machine constants on a reduced network.

    With ``machine_data='published'`` every machine's ``H`` (system base) comes from
    :data:`PUBLISHED_MACHINES`: ``M_i = 2 H_i / (2 pi f_0)``.
    """
    theta_star, coupling = red["theta_star"], red["coupling"]
    power = (coupling * np.sin(theta_star[:, None] - theta_star[None, :])).sum(1)
    scale = red["rating_mva"] / (2.0 * math.pi * red["f_hz"] * red["base_mva"])
    published = _published(name, par)
    if published is None:
        inertia = 2.0 * par["inertia_h"] * scale
    else:
        h_system = np.array([published[int(b)][0] for b in red["bus_number"]])
        inertia = 2.0 * h_system / (2.0 * math.pi * red["f_hz"])
    return GridModel(
        name=name,
        gen_bus=red["gen_bus"],
        inertia=inertia,
        damping=par["damping_d"] * scale,
        power=power,
        theta_star=theta_star,
        coupling=coupling,
        conductance=red["conductance"],
        emf=red["emf"],
        machine_power=red["machine_power"],
        rating_mva=red["rating_mva"],
        conductance_ratio=red["conductance_ratio"],
        base_mva=red["base_mva"],
        f_hz=red["f_hz"],
        params=par,
    )


def _bus_number(net: Any, bus: int) -> int:
    """The case's own number of pandapower bus ``bus`` (its ``name``; the index + 1 without one)."""
    try:
        return int(net.bus.at[bus, "name"])
    except (KeyError, TypeError, ValueError):
        return int(bus) + 1


def _rating(table: Any, idx: Any, s: tuple[float, float], s_base: float) -> float:
    """A machine's rating (MVA): ``sn_mva``, else ``max_p_mw``, else its power-flow ``|S|``, else the base."""
    for col in ("sn_mva", "max_p_mw"):
        if col in table.columns:
            value = float(table.at[idx, col])
            if math.isfinite(value) and value > 0:
                return value
    apparent = math.hypot(*s)
    return apparent if apparent > 0 else s_base


_ARRAYS = ("gen_bus", "bus_number", "rating_mva", "emf", "theta_star", "machine_power")


BUNDLED_FILE = "data/grids.npz"
"""The bundled reductions: package data of :mod:`kuramoto_env`, written by
``python -m kuramoto_env.make_grid_data``."""


def _bundle_keys() -> list[tuple[str, str, dict | None]]:
    keys: list[tuple[str, str, dict | None]] = [(case, case, None) for case in GRID_CASES]
    keys += [(f"{case}:published", case, table) for case, table in PUBLISHED_MACHINES.items()]
    return keys


def bundled_reduction(key: str) -> dict:
    """The bundled reduced network ``key`` (``case`` or ``case:published``).

    The keys of :func:`reduce_network`, exactly as written (float64 and int64 arrays).
    """
    from importlib.resources import files

    with files("kuramoto_env").joinpath(BUNDLED_FILE).open("rb") as fh:
        archive = np.load(fh, allow_pickle=False)
        prefix = key.replace(":", "_") + "."
        data = {k[len(prefix) :]: archive[k] for k in archive.files if k.startswith(prefix)}
    if not data:
        raise ValueError(f"no bundled reduction {key!r}")
    n = data["gen_bus"].shape[0]
    for name in ("coupling", "conductance"):
        full = np.zeros((n, n))
        full[np.triu_indices(n, 1)] = data.pop(f"{name}_upper")
        data[name] = full + full.T
    for name in ("conductance_ratio", "base_mva", "f_hz"):
        data[name] = float(data[name])
    return data


def write_bundled(path: str) -> None:
    """Write the reduced networks of :data:`GRID_CASES` (default ``xd_prime``) to ``path`` (npz).

    Every array exactly (float64, int64); the upper triangles of ``K`` and ``G'``; the published-machine
    variants as ``<case>_published``.
    """
    pandapower = _import_pandapower()
    arrays: dict[str, Any] = {}  # name -> array (Any: savez_compressed's keywords)
    for key, case, table in _bundle_keys():
        net = getattr(pandapower.networks, case)()
        red = reduce_network(net, GRID_PARAMS["xd_prime"], case, table)
        name = key.replace(":", "_")
        for field in _ARRAYS:
            kind = np.int64 if field in ("gen_bus", "bus_number") else np.float64
            arrays[f"{name}.{field}"] = np.asarray(red[field], dtype=kind)
        for field in ("coupling", "conductance"):
            upper = red[field][np.triu_indices(len(red["gen_bus"]), 1)]
            arrays[f"{name}.{field}_upper"] = np.asarray(upper, dtype=np.float64)
        for field in ("conductance_ratio", "base_mva", "f_hz"):
            arrays[f"{name}.{field}"] = np.asarray(float(red[field]))
    np.savez_compressed(path, **arrays)


def transfer_conductances(model: GridModel, edges, device=None, dtype=torch.float64):
    """The lossy plant's conductance term of ``model`` on the coupling graph's ``edges``.

    A :class:`~kuramoto_env.physics.TransferConductances` for the swing plant
    (:class:`~kuramoto_env.plant.Plant` ``losses=``): ``G'_ij`` and ``cos(theta*_i - theta*_j)``
    on every directed edge of ``edges`` (the coupling graph of :meth:`GridModel.graph`).

    Raises:
        ValueError: a pair of machines has a transfer conductance but no coupling edge.
    """
    from .physics import TransferConductances

    src, dst = edges.src.cpu().numpy(), edges.dst.cpu().numpy()
    on_edges = np.zeros(model.conductance.shape, dtype=bool)
    on_edges[dst, src] = True
    outside = np.abs(model.conductance[~on_edges & ~np.eye(model.n_nodes, dtype=bool)])
    if outside.size and float(outside.max()) > 0:
        raise ValueError(
            f"{model.name}: transfer conductances between machines the coupling graph does not join"
        )
    weight = model.conductance[dst, src]
    cos_star = np.cos(model.theta_star[dst] - model.theta_star[src])
    return TransferConductances(
        torch.as_tensor(weight, dtype=dtype, device=device),
        torch.as_tensor(cos_star, dtype=dtype, device=device),
    )

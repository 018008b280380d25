"""The convex lap-time problems as SOCPs in CVXPY, built from small composable blocks.

The equations themselves are stated once in ``core.models`` (vehicle, motor, transmission,
thermal, battery, scenario); a block turns them into CVXPY variables and constraints, and
chooses the conic form of each relaxation (rotated cones for (2), (3), (15), (21), (24), a
factorised cone for (16)).

Discretisation: N nodes s_i on the closed lap (node N is node 0), cell i of length ds_i from
node i to node i+1 (uniform, or any grid: ``Track.on_grid``). States and inputs live on the
nodes; the kinetic and battery energies are integrated with forward Euler,
E_kin[i+1] - E_kin[i] = ds_i * (F_p[i] - F_d[i]), the thermal network with the trapezoidal rule
(appendix D) and each cell's heat of ``models.thermal``; the lap closes by construction (8).
The objective (1) is sum_i ds_i dt/ds[i].

==============================  ============================================================
block                           thesis equations
==============================  ============================================================
``lethargy``                    (1), (2)           dt/ds * v >= 1
``kinetics``                    (3), (4), (5), (7), (8)
``drivetrain``                  (6), (11)          F_p <= min(eta F_m, F_m / eta)
``ratio``                       (10)               the transmission's (``models.transmission``)
``motor_limits``                (12), (13), (14)
``motor_losses``                (15)               speed-independent quadratic losses
``battery``                     (20), (21)         F_b = F_dc + P_aux dt/ds; quadratic losses
``energy_budget``               (25), (26)         sum ds_i F_i <= E_b0 (E_b(S) >= 0)
``node_losses``                 (9), (16)          P_i >= x_i^T Q_i x_i at vbar (Problem 3)
``thermal_network(initial)``    (17), (18), (19)   trapezoidal network at vbar (Problem 3)
``horizon_network(horizon)``    (17), (18)         the same from a measured state (planner)
``battery_soe``                 (20), (23)-(26)    SoE-dependent battery at vbar (Problem 3)
==============================  ============================================================

Problem 2 is ``problem2_blocks``; Problem 3 (``problem3_blocks``) swaps (15), (21) for the node
losses, the network and the SoE battery. The thesis writes (26) as E_b(S) = 0; we use
E_b(S) >= 0, the same at the optimum whenever energy binds. (21) is written with
alpha_b * F_b^2, the force form of P_i = P_b + alpha_b P_b^2.

Scaling (``models.scale``): the solver sees dt/ds in s per 100 m, v in 10 m/s, energies in
MJ, forces in kN, temperatures in 100 degC, losses in kW and P_oc in MW, so that every
coefficient is O(1e-2 .. 1e3).

Each block reads the quantities it needs from ``Builder.q`` and adds its own; the variant of a
problem is chosen once, by listing blocks, never by flags inside blocks.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
from scipy import sparse

from lap_planner.core import conic
from lap_planner.core.errors import InfeasibleError, SolveError
from lap_planner.core.models import battery as bt
from lap_planner.core.models import motor as mt
from lap_planner.core.models import thermal as tn
from lap_planner.core.models import vehicle as vh
from lap_planner.core.models.algebra import CVXPY
from lap_planner.core.models.scale import (BALANCE, ENERGY, FORCE, KINETIC_PRICE, LETHARGY,
                                           LOSS, SPEED, THETA)
from lap_planner.core.models.scenario import ThermalScenario, scenario
from lap_planner.core.models.transmission import transmission
from lap_planner.core.params import NODE_NAMES, Config
from lap_planner.core.signals import Sensitivities
from lap_planner.core.track import Track


@dataclass(frozen=True)
class Entry:
    """A grid that is not a closed lap (8) but a stretch from the line: entered at ``v0_mps``
    and left no faster than ``v_end_max_mps`` [m/s] (a stint re-planned from a lap's start)."""

    v0_mps: float
    v_end_max_mps: float


@dataclass(frozen=True)
class Layout:
    """What a grid of several laps (a stint) needs beyond its track: the battery's budgets
    along it (``Allotment``; default one lap's), and how its ends meet (``Entry``; default
    closed: node N is node 0)."""

    allotment: bt.Allotment | None = None
    entry: Entry | None = None


@dataclass
class Builder:
    """Collects variables, quantities and constraints of one SOCP.

    ``q`` maps a quantity name to a CVXPY expression in scaled units (see module docstring).
    """

    track: Track
    cfg: Config
    v_max_mps: np.ndarray
    vbar_mps: np.ndarray | None = None       # the given speed of Problem 3, shape (N,)
    averaged: np.ndarray | None = None       # the cells the network averages (N,), if given
    gammabar: np.ndarray | None = None       # the ratio the loss table is read at (N,), if given
    thetabar: np.ndarray | None = None       # temperatures a temperature factor is read at
                                             # (6, N) [degC], if given (default: the limits)
    dtds_bar_param: cp.Parameter | None = None   # 1 / vbar as a DPP Parameter (see bench)
    layout: Layout | None = None             # budgets and ends of a stint (default: a lap)
    q: dict = field(default_factory=dict)
    constraints: list = field(default_factory=list)
    objective_terms: list = field(default_factory=list)
    # the constraints whose duals price a bound of the problem (``Sensitivities``): "energy"
    # (the lap's budget, or a horizon's energy at its start, MJ), "limit" (the thermal limits
    # (18) [100 degC]), "power" (the rows of (13), a list), "vmax" (7); what the energy bound
    # leaves unused is ``q["energy_slack"]`` [MJ] (one per budget priced; 0 where it binds)
    priced: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return self.track.n_points

    @property
    def cell(self) -> np.ndarray:
        """The cell from each node [m], (N,)."""
        return self.track.cell_m

    @property
    def mass(self) -> float:
        return self.cfg.mass_kg

    @property
    def allot(self) -> bt.Allotment:
        allot = None if self.layout is None else self.layout.allotment
        return allot or bt.Allotment.lap(self.cfg)

    @property
    def dtds_bar(self):
        """1 / vbar [s/m], shape (N,): where Problem 3 fixes the speed (an array, or a
        Parameter when the problem is built once for DPP re-solves)."""
        if self.dtds_bar_param is not None:
            return self.dtds_bar_param
        if self.vbar_mps is None:
            raise ValueError("this block needs the speed profile vbar (Problem 3)")
        return 1.0 / self.vbar_mps


def rotated_cone(x, y, z) -> cp.Constraint:
    """Element-wise x * y >= z^2 with x, y >= 0, as one vectorised second-order cone."""
    return cp.SOC(x + y, cp.vstack([2 * z, x - y]), axis=0)


# --------------------------------------------------------------------------------------------
# Blocks
# --------------------------------------------------------------------------------------------

def lethargy(b: Builder) -> None:
    """(1), (2): lethargy dt/ds [LETHARGY] and speed v [SPEED] with dt/ds * v >= 1 (in SI)."""
    d = cp.Variable(b.n, name="dtds")          # d, u >= 0 follow from the cone
    u = cp.Variable(b.n, name="v")
    b.q.update(dtds=d, v=u)
    b.constraints.append(rotated_cone(d, u, np.full(b.n, np.sqrt(vh.lethargy_product()))))
    b.objective_terms.append(vh.lap_time(b.cell, LETHARGY * d, CVXPY))


def kinetics(b: Builder) -> None:
    """(3)-(5), (7), (8): kinetic energy e [MJ]; provides the propulsion force F_p [kN]. A
    grid with an ``Entry`` (``Layout``) starts at its speed and ends no faster than its
    bound instead of closing (8)."""
    entry = None if b.layout is None else b.layout.entry
    if entry is None:
        _kinetics(b, lambda e: e[:1])                         # (8): node N is node 0
        return
    _kinetics(b, _open_end(b, entry.v_end_max_mps))
    b.constraints.append(b.q["E_kin"][0] == vh.kinetic_cap(b.mass, entry.v0_mps))


def _open_end(b: Builder, v_end_max_mps: float) -> Callable:
    def end(e):
        e_end = cp.Variable(1, name="E_kin_end")
        b.constraints += [e_end >= 0, e_end <= vh.kinetic_cap(b.mass, v_end_max_mps)]
        return e_end
    return end


def open_kinetics(v_end_max_mps: float) -> Block:
    """(3)-(5), (7) on an open horizon (planner node): instead of closing the lap (8), the
    speed after the last node may not exceed ``v_end_max_mps`` (the reference plan's there)."""
    def block(b: Builder) -> None:
        _kinetics(b, _open_end(b, v_end_max_mps))
    block.__name__ = "open_kinetics"
    return block


def _kinetics(b: Builder, after_last: Callable) -> None:
    e = cp.Variable(b.n, name="E_kin")         # e >= 0 follows from the cone (3)
    u = b.q["v"]
    k = vh.kinetic_coefficient(b.mass)                       # e >= k u^2
    b.priced["vmax"] = e <= vh.kinetic_cap(b.mass, b.v_max_mps)               # (7)
    b.constraints += [
        b.priced["vmax"],
        cp.SOC(e + 1, cp.vstack([2 * np.sqrt(k) * u, e - 1]), axis=0),   # (3)
    ]
    res = vh.resistance(b.cfg, b.mass, b.track.grade_rad)
    f_p = vh.propulsion_force(res, b.cell, e, cp.hstack([e[1:], after_last(e)]), CVXPY)  # (4)
    b.q.update(E_kin=e, F_p=f_p)
    # Where the motor-speed limit (14) pins dt/ds, E_kin and v are otherwise free in a slab;
    # a vanishing price on E_kin [s per MJ per node] pins them to m v^2 / 2 = m / (2 dt/ds^2)
    # and keeps Problem 3 well conditioned (about 1e-4 s on a 13.6 km lap).
    b.objective_terms.append(KINETIC_PRICE * cp.sum(e))


def drivetrain(b: Builder) -> None:
    """(6), (11) with one EM-to-wheel efficiency eta = eta_gb * eta_fd."""
    b.constraints += [row >= 0 for row in vh.drivetrain_rows(b.cfg.drivetrain_efficiency,
                                                             b.q["F_p"], b.q["F_m"])]


def ratio(b: Builder) -> None:
    """(10): the configured transmission's ratio (``models.transmission``)."""
    transmission(b.cfg).ocp_block(b)


def motor_limits(b: Builder) -> None:
    """(12)-(14) for ``motor.count`` motors; provides the motor force F_m [kN]."""
    f_m = cp.Variable(b.n, name="F_m")
    lim = mt.limits(b.cfg)
    rows = [row >= 0 for row in mt.limit_rows(lim, f_m, b.q["gamma"], b.q["dtds"])]
    b.constraints += rows
    b.priced["power"] = rows[mt.power_rows(lim)]
    b.q["F_m"] = f_m


def _quadratic_loss(b: Builder, name: str, base, alpha_perW: float):
    """F_out = base + alpha * F^2 * v in force form: dt/ds * (F_out - base) >= alpha * F^2,
    with F = ``base`` (the power being converted). Returns the new variable [kN]."""
    out = cp.Variable(b.n, name=name)
    if alpha_perW > 0:
        z = np.sqrt(alpha_perW * FORCE / LETHARGY) * base
        b.constraints.append(rotated_cone(b.q["dtds"], out - base, z))
    else:
        b.constraints.append(out >= base)
    return out


def motor_losses(b: Builder) -> None:
    """(15): speed-independent motor losses; provides the DC force F_dc [kN]."""
    b.q["F_dc"] = _quadratic_loss(b, "F_dc", b.q["F_m"], mt.dc_loss_alpha_perW(b.cfg))


def battery(b: Builder) -> None:
    """(20), (21): terminal force F_b and internal force F_i [kN]."""
    bat = b.cfg.battery
    f_b = bt.terminal_force(bat, b.q["F_dc"], b.q["dtds"])                    # (20)
    b.q["F_b"] = f_b
    b.q["F_i"] = _quadratic_loss(b, "F_i", f_b, bat.loss_alpha_perW)          # (21)


def energy_budget(b: Builder) -> None:
    """(25), (26): the energy drawn over the lap (over each stretch of the ``Allotment``)
    does not exceed its budget E_b0."""
    allot = b.allot
    per_node = cp.multiply(FORCE / ENERGY * b.cell, b.q["F_i"])
    seg = allot.segment_of(b.n)
    member = sparse.csr_matrix((np.ones(b.n), (seg, np.arange(b.n))),
                               shape=(len(allot.starts), b.n))
    used = member @ per_node
    budgets = np.asarray(allot.budgets_J) / ENERGY
    b.priced["energy"] = used <= budgets
    b.q["energy_slack"] = budgets - used
    b.constraints.append(b.priced["energy"])
    _price_energy(b, cp.sum(used))


def _price_energy(b: Builder, used_mj) -> None:
    """A tiny price on energy [s/MJ] makes the loss relaxations tight where energy does not
    bind (otherwise the optimum is a face and the solver returns its centre, with meaningless
    forces); it changes the lap time by far less than the solver tolerance."""
    b.q["energy_used"] = used_mj
    b.objective_terms.append(b.cfg.solver.energy_weight_s_per_MJ * used_mj)


# --------------------------------------------------------------------------------------------
# Blocks of Problem 3 (speed-dependent, thermal; vbar given)
# --------------------------------------------------------------------------------------------

def averaged_along(track: Track, cfg: Config, vbar_mps: np.ndarray) -> np.ndarray:
    """The cells the network of Problem 3 averages at the speed profile ``vbar_mps`` (N,):
    where the propulsion force that speed needs swings (``models.thermal.averaged_cells``)."""
    e_bar = vh.kinetic_coefficient(cfg.mass_kg) * (np.asarray(vbar_mps) / SPEED) ** 2
    force = vh.propulsion_force(vh.resistance(cfg, cfg.mass_kg, track.grade_rad),
                                track.cell_m, e_bar, np.roll(e_bar, -1))
    return tn.averaged_cells(force, cfg.thermal.averaged_force_fraction)


def _power_epigraphs(b: Builder, p) -> list | None:
    """Bounds of (16)'s power terms (``models.motor.power_terms``) at the powers ``p`` per
    motor [W] (rows), one variable each per row, shared by every node's cones: u_h >= h(p)
    (one cone) and r >= p^2 (one cone; each node's cone holds c r^2 >= c p^4 in its square
    norm); ``None`` where no node has power terms. Tight where a node's loss is (the
    coefficients are >= 0)."""
    if not b.cfg.thermal.losses.power_shaped:
        return None
    pn = p / mt.POWER_REF_W
    size, delta = pn.shape[0], mt.HYPERBOLA_DELTA
    u_h, r = cp.Variable(size), cp.Variable(size)
    b.constraints += [cp.SOC(u_h + delta, cp.vstack([pn, delta * np.ones(size)]), axis=0),
                      cp.SOC(r + 1, cp.vstack([2 * pn, r - 1]), axis=0)]
    return [u_h, r]


def _data(row, n: int) -> np.ndarray | None:
    """A row of features as numbers (N,) where it is data when the SOCP is built (the
    constant feature; the motor speed where the ratio is fixed), else None."""
    if isinstance(row, cp.Expression):
        if not row.is_constant():
            return None
        row = row.value
    return np.broadcast_to(np.asarray(row, dtype=float), (n,))


def _completed_square(q: np.ndarray, x: list):
    """x^T q x over the rows (q (N, k, k) PSD, x k rows) with the rows of x that are data
    completed out of the square: x^T q x = |F (y - y0)|^2 + s over the unknown rows y, where
    F^T F = q_yy, y0 = -q_yy^+ q_yc c and s = c^T (q_cc - q_cy q_yy^+ q_yc) c >= 0 with c the
    known rows' values, where a row beside the constant one is data (the constant alone
    stays in the square: completed, Algorithm 1 with a free ratio took 1.22x the wall time,
    as the split of 2026-12-19 had). Returns F (N, a, |y|) (directions that vanish on every
    row dropped), y, F y0 (N, a) and s (N,). A node's cone then holds only the unknowns, one
    to three rows instead of two to four (measured on Le Mans replans with the identified
    model: 6.5 -> 5.1 ms per Clarabel iteration, the replan 0.30-0.34 -> 0.24 s)."""
    n = q.shape[0]
    values = [_data(row, n) for row in x]
    c_idx = [j for j, v in enumerate(values) if v is not None]
    if len(c_idx) < 2:
        c_idx = []
    y_idx = [j for j in range(len(x)) if j not in c_idx]
    c = np.stack([values[j] for j in c_idx], axis=1) if c_idx else np.zeros((n, 0))
    q_yy, q_yc = q[:, y_idx][:, :, y_idx], q[:, y_idx][:, :, c_idx]
    s = np.einsum("na,nab,nb->n", c, q[:, c_idx][:, :, c_idx], c)
    if not y_idx:
        return np.zeros((n, 0, 0)), [], np.zeros((n, 0)), np.maximum(s, 0.0)
    lam, vec = np.linalg.eigh(q_yy)
    big = lam > 1e-12 * np.maximum(1.0, np.abs(q).max(axis=(1, 2)))[:, None]
    inv = np.where(big, 1.0 / np.where(big, lam, 1.0), 0.0)
    g = np.einsum("nab,nb->na", q_yc, c)                            # q_yc c
    y0 = -np.einsum("nab,nb,ncb,nc->na", vec, inv, vec, g)         # -q_yy^+ q_yc c
    s = s + np.einsum("na,na->n", g, y0)
    factor = (np.sqrt(np.where(big, lam, 0.0))[:, :, None] * np.swapaxes(vec, 1, 2))
    factor = factor[:, big.any(axis=0)]
    return factor, [x[j] for j in y_idx], np.einsum("nab,nb->na", factor, y0), \
        np.maximum(s, 0.0)


def _loss_cones(b: Builder, node: str, loss, omega, p, theta, omega_bar, scale=None,
                terms=None) -> None:
    """(16) relaxed, loss >= x^T Q(omega_bar) x + the power terms for one node at the
    operating points given (rows): loss - s - c_h u_h >= |z|^2 with x^T Q x = |z|^2 + s
    (``_completed_square``) and the power terms' bounds (``_power_epigraphs``: sqrt(c_q) r
    in z); the loss table and the power terms' weights are read at the motor speeds
    ``omega_bar`` [rad/s], and all of it is multiplied by ``scale`` (N,) (the temperature
    factor at thetabar; data) if given."""
    th = b.cfg.thermal
    rest, extra = loss, []
    q = mt.loss_matrices_at(th, node, omega_bar)
    if scale is not None:
        q = q * np.asarray(scale)[:, None, None]
    if terms is not None:
        coef = mt.power_coefficients_at(th, node, omega_bar)                  # (N, terms)
        if scale is not None:
            coef = coef * np.asarray(scale)[:, None]
        if np.any(coef[:, 0]):
            rest = rest - cp.multiply(coef[:, 0], terms[0])
        if np.any(coef[:, 1]):
            extra = [cp.multiply(np.sqrt(coef[:, 1]), terms[1])]
    x = mt.loss_features(node, np.ones(loss.shape[0]), omega, p, THETA * theta)
    factor, y, offset, s = _completed_square(q, x)
    rest = rest - s
    z = [sum(cp.multiply(factor[:, a, c], y[c]) for c in range(len(y))) - offset[:, a]
         for a in range(factor.shape[1])] + extra
    if not z:
        b.constraints.append(rest >= 0)
        return
    z = cp.vstack(z)
    b.constraints.append(cp.SOC(rest + 1, cp.vstack([2 * z, rest - 1]), axis=0))


def node_losses(b: Builder) -> None:
    """(9), (16) at v = vbar: node losses P_i >= x_i^T Q_i x_i of each motor [kW] (a loss
    table read at vbar's motor speed at the ratio ``Builder.gammabar``, by default the
    transmission's default ratio; a temperature factor read at ``Builder.thetabar``, by
    default the planning limits), and the DC force F_dc = F_m + n sum_i P_i / vbar (the node
    losses replace (15)); and in the cells
    the network averages (``models.thermal.averaged_cells`` of the propulsion force along
    vbar) the losses at the cell's midpoint inputs, P_mid [kW], (6, N), zero elsewhere.
    Creates the node temperatures theta [100 degC], shape (6, N+1), used by x_wd, x_ew."""
    mot, cfg = b.cfg.motor, b.cfg
    n, vbar = b.n, b.vbar_mps
    theta = cp.Variable((6, n + 1), name="theta")
    loss = cp.Variable((6, n), name="P_loss")
    omega = cp.multiply(b.q["gamma"], mt.wheel_ratio(cfg) * vbar)           # (9) [rad/s]
    g_bar = transmission(cfg).default_ratio(cfg) if b.gammabar is None else b.gammabar
    w_bar = mt.wheel_ratio(cfg, g_bar) * vbar
    p = cp.multiply(b.q["F_m"], FORCE * vbar / mot.count)                  # P_m per motor [W]
    average = averaged_along(b.track, cfg, vbar) if b.averaged is None else b.averaged
    cells = np.flatnonzero(average)
    pick = sparse.csr_matrix((np.ones(cells.size), (cells, np.arange(cells.size))),
                             shape=(n, cells.size))             # cell k of the averaged ones
    after = (cells + 1) % n
    mid = cp.Variable((6, cells.size), name="P_mid") if cells.size else None
    t_bar = (tn.planning_limits_degC(cfg.thermal)[:, None] * np.ones((6, n))
             if b.thetabar is None else np.asarray(b.thetabar, dtype=float))
    p_mid = 0.5 * (p[cells] + p[after])
    terms = _power_epigraphs(b, p)
    terms_mid = _power_epigraphs(b, p_mid) if mid is not None else None
    for i, node in enumerate(NODE_NAMES):
        scale = (mt.temperature_factor(cfg.thermal, node, t_bar[i])
                 if mt.temperature_coefficient(cfg.thermal, node) > 0 else None)
        _loss_cones(b, node, loss[i], omega, p, theta[i, :n], w_bar, scale, terms)
        if mid is not None:
            _loss_cones(b, node, mid[i], 0.5 * (omega[cells] + omega[after]), p_mid,
                        0.5 * (theta[i, cells] + theta[i, cells + 1]),
                        0.5 * (w_bar[cells] + w_bar[after]),
                        None if scale is None else 0.5 * (scale[cells] + scale[after]),
                        terms_mid)
    total = cp.sum(loss, axis=0)
    b.q.update(theta=theta, P_loss=loss, average=average,
               P_mid=None if mid is None else mid @ pick.T,
               F_dc=mt.dc_force(mot.count, b.q["F_m"], total, b.dtds_bar, CVXPY))


@dataclass(frozen=True)
class Horizon:
    """Problem 3 from a measured state over a receding horizon (the planner node).

    Node 0 is the first grid node ahead of the car. The network starts at the measured
    ``theta0_degC`` (6,) and ends no hotter than ``theta_end_max_degC`` (6,) (the long-run
    condition: a state from which the periodic lap is sustainable); the limits (18) hold from
    node 1 on. The battery starts at ``energy0_J`` (what is left of this lap's allocation); at
    ``line_node`` (None if the horizon does not reach the line) the next lap's allocation
    ``battery.energy_budget_J`` begins, and the horizon ends with at least ``energy_end_min_J``.
    With one budget for the race (``whole_budget_J``, ``models.battery.RaceEnergy``) the
    battery runs through the line, ``energy0_J`` what is left of that budget, and no node
    below ``energy_floor_J``.
    """

    theta0_degC: np.ndarray
    theta_end_max_degC: np.ndarray
    energy0_J: float
    energy_end_min_J: float
    line_node: int | None = None
    whole_budget_J: float | None = None
    v0_max_mps: float | None = None     # the first node's speed at most (what the car can
                                        # reach there; None: free)
    energy_floor_J: float = 0.0         # one budget: what every node keeps (``Allotment``)

    def allotment(self, cfg: Config, n: int) -> bt.Allotment:
        """The battery over the horizon's ``n`` nodes: ``energy0_J`` from node 0, and from the
        line (if the horizon reaches it) the next lap's allocation, or what is left of the
        race's one budget throughout."""
        if self.whole_budget_J is not None:
            return bt.Allotment.total(cfg, self.energy0_J, self.whole_budget_J,
                                      self.energy_floor_J)
        j = self.line_node
        if j is not None and 0 < j < n:
            return bt.Allotment((0, j), (self.energy0_J, cfg.battery.energy_budget_J))
        return bt.Allotment((0,), (self.energy0_J,))


def _network(b: Builder):
    """(17): the trapezoidal space-domain network at vbar; returns theta [100 degC], (6, N+1),
    and the limits (18) [100 degC], (6, 1)."""
    net = tn.network(b.cfg.thermal)
    theta, loss, n, mid = b.q["theta"], b.q["P_loss"], b.n, b.q["P_mid"]
    h, h_next = tn.step_times(b.cell, b.dtds_bar, CVXPY.shift(b.dtds_bar), CVXPY)  # at vbar [s]
    heat = tn.cell_heat_J(theta[:, :n], LOSS * loss, CVXPY.shift(LOSS * loss), h, h_next,
                          b.q["average"], None if mid is None else LOSS * mid, CVXPY)
    balance = tn.network_residual(net, THETA * theta[:, :n], THETA * theta[:, 1:], heat, h,
                                  h_next, CVXPY)
    b.constraints.append(balance / BALANCE == 0)                                     # (17)
    # a small price on the motors' heat [s/MJ] keeps the losses P_i, P_mid >= x^T Q x tight
    # where no limit binds
    b.objective_terms.append(b.cfg.solver.loss_weight_s_per_MJ * b.cfg.motor.count / ENERGY
                             * cp.sum(heat))
    return theta, net.limit_degC[:, None] / THETA


def thermal_network(initial: ThermalScenario) -> Block:
    """(17)-(19): the network, the limits of Table I, and the scenario's initial condition
    (``models.scenario``: cold start theta(0) = theta_inf, long run theta(0) = theta(S))."""
    if not initial.constrained:
        raise ValueError(f"thermal scenario {initial} has no thermal network")

    def block(b: Builder) -> None:
        theta, limit = _network(b)
        b.priced["limit"] = theta <= np.tile(limit, (1, b.n + 1))                   # (18)
        b.constraints.append(b.priced["limit"])
        b.constraints += initial.initial_rows(                                      # (19)
            theta, b.cfg.thermal.coolant_temperature_degC / THETA)
    block.__name__ = f"thermal_network_{initial.name.replace('-', '_')}"
    return block


def horizon_network(horizon: Horizon) -> Block:
    """(17), (18) from a measured state (see ``Horizon``): the limits from node 1 on (a state
    measured above a limit is taken at the limit), the long-run condition at the end."""
    def block(b: Builder) -> None:
        theta, limit = _network(b)
        n = b.n
        start = np.minimum(horizon.theta0_degC, limit[:, 0] * THETA)
        b.priced["limit"] = theta[:, 1:] <= np.tile(limit, (1, n))                 # (18)
        b.constraints += [b.priced["limit"],
                          theta[:, 0] == start / THETA,
                          theta[:, n] <= np.maximum(horizon.theta_end_max_degC, start) / THETA]
    block.__name__ = "horizon_network"
    return block


def battery_soe(b: Builder) -> None:
    """(20), (23)-(26) over one lap (or each stretch of the ``Allotment``): E_b from E_b0 to
    E_b(S) >= 0."""
    _battery_soe(b, b.allot, 0.0, priced=len(b.allot.starts))


def horizon_battery(horizon: Horizon) -> Block:
    """(20), (23)-(25) over a receding horizon (see ``Horizon``): at the line (if the horizon
    reaches it) >= 0 is left of this lap and the next lap's allocation begins; what this lap
    has left is priced."""
    def block(b: Builder) -> None:
        _battery_soe(b, horizon.allotment(b.cfg, b.n), horizon.energy_end_min_J, priced=1)
    block.__name__ = "horizon_battery"
    return block


def _battery_soe(b: Builder, allot: bt.Allotment, end_min_J: float, priced: int) -> None:
    """The terminal force, the SoE-dependent open-circuit power P_oc <= a_k E_b + c_k [MW],
    the internal force F_i from (24) at vbar, and the battery energy chain E_b [MJ], (N+1,),
    starting again at each start of ``allot`` (the stretch before it left >= 0) and ending
    with at least ``end_min_J``; the budgets of the first ``priced`` stretches are priced."""
    bat, n = b.cfg.battery, b.n
    f_b = bt.terminal_force(bat, b.q["F_dc"], b.q["dtds"])                    # (20)
    f_i = cp.Variable(n, name="F_i")
    e_b = cp.Variable(n + 1, name="E_b")
    poc = cp.Variable(n, name="P_oc")
    step = bt.energy_step(b.cell, e_b[:n], e_b[1:], f_i, CVXPY)                # (25) == 0
    starts, budgets = np.asarray(allot.starts), np.asarray(allot.budgets_J) / ENERGY
    ends = starts[1:] - 1                    # the last cell of every stretch but the last
    keep = np.ones(n)
    keep[ends] = 0.0
    left = [-bt.energy_step(b.cell[ends], e_b[ends], 0.0, f_i[ends], CVXPY)] if ends.size \
        else []
    left = cp.hstack(left + [e_b[n:] - end_min_J / ENERGY])   # what each stretch leaves [MJ]
    b.priced["energy"] = e_b[starts[:priced]] == budgets[:priced]              # (26)
    b.q["energy_slack"] = left[:priced]
    b.constraints += [b.priced["energy"], cp.multiply(keep, step) == 0, left >= 0]
    if priced < starts.size:
        b.constraints.append(e_b[starts[priced:]] == budgets[priced:])
    if allot.floor_J is not None:                    # a battery never refilled: on the way
        b.constraints.append(e_b[1:] >= allot.floor_J / ENERGY)
    b.constraints.append(rotated_cone(*bt.internal_cone(f_i, f_b,                       # (24)
                                                        cp.multiply(b.dtds_bar, poc))))
    b.constraints += [row >= 0 for row in bt.open_circuit_rows(bat, e_b[:n], poc,  # (23)
                                                               allot.soe_scale)]
    b.q.update(F_b=f_b, F_i=f_i, E_b=e_b)
    _price_energy(b, bt.energy_used(b.cell, f_i, CVXPY))


Block = Callable[[Builder], None]


def problem2_blocks() -> tuple[Block, ...]:
    """Problem 2: the order is the order of dependencies between blocks."""
    return (lethargy, kinetics, ratio, motor_limits, drivetrain, motor_losses, battery,
            energy_budget)


def problem3_blocks(initial: ThermalScenario | str) -> tuple[Block, ...]:
    """Problem 3: Problem 2 with the node losses, the thermal network and the SoE battery in
    place of (15) and (21)."""
    return (lethargy, kinetics, ratio, motor_limits, drivetrain, node_losses,
            thermal_network(scenario(initial)), battery_soe)


# --------------------------------------------------------------------------------------------
# Solving and results
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Profile:
    """A solution along the grid, SI units, every array of shape (N,).

    ``cell_m`` is the cell from each node [m]. ``v_mps`` is 1 / (dt/ds): the speed consistent
    with the lap time (where the motor speed limit binds the relaxed E_kin may exceed
    m v^2 / 2). ``E_b_J`` is the battery energy at each node before the step from it.
    """

    s_m: np.ndarray
    cell_m: np.ndarray
    dtds_spm: np.ndarray
    v_mps: np.ndarray
    v_max_mps: np.ndarray
    E_kin_J: np.ndarray
    F_m_N: np.ndarray
    gamma: np.ndarray
    omega_m_radps: np.ndarray
    F_dc_N: np.ndarray
    F_b_N: np.ndarray
    F_i_N: np.ndarray
    E_b_J: np.ndarray
    theta_degC: np.ndarray | None = None       # (6, N+1) planner's node temperatures
    node_losses_W: np.ndarray | None = None    # (6, N) per motor
    averaged: np.ndarray | None = None         # (N,) 1 where the network averages the cell
    midpoint_losses_W: np.ndarray | None = None  # (6, N) per motor, there (0 elsewhere)

    @property
    def t_s(self) -> np.ndarray:
        """Time at each node [s] (0 at the line)."""
        return np.concatenate([[0.0], np.cumsum(self.dt_s[:-1])])

    @property
    def dt_s(self) -> np.ndarray:
        """Time over each cell at the node's speed [s] (the lap time (1) is their sum)."""
        return self.dtds_spm * self.cell_m

    @property
    def P_m_W(self) -> np.ndarray:
        return self.F_m_N * self.v_mps

    @property
    def P_b_W(self) -> np.ndarray:
        return self.F_b_N * self.v_mps


@dataclass(frozen=True)
class SolveStats:
    status: str
    iterations: int
    build_time_s: float      # building the CVXPY expressions
    compile_time_s: float    # CVXPY canonicalisation to the solver's conic form
    solver_time_s: float     # inside Clarabel
    wall_time_s: float       # whole call, including unpacking the result


@dataclass(frozen=True)
class OCPSolution:
    lap_time_s: float
    design_ratio: float       # gamma_1 (FGT) or gamma_max (CVT)
    energy_used_J: float
    profile: Profile
    stats: SolveStats
    sensitivities: Sensitivities | None = None


BINDS_FRACTION = 1e-6    # the energy bound binds when it leaves this fraction of the budget
BINDS_K = 1e-3           # a node's limit binds where the node comes within this of it [K]


def sensitivities_of(cfg: Config, cell_m: np.ndarray, v_max_mps: np.ndarray, *,
                     energy: float, unused_J: float, limit: np.ndarray,
                     hottest_degC: np.ndarray | None, power: np.ndarray | None,
                     dtds: np.ndarray, cap: np.ndarray | None) -> Sensitivities:
    """``Sensitivities`` from the derivatives of the objective with respect to each bound in
    the optimiser's units, whichever solver's multipliers they come from: the energy bound
    [per MJ], the limits (6,) [per 100 degC], the slack of the rows of (13) summed per node
    (N,) [per FORCE], the kinetic cap (7) (N,) [per MJ]; ``dtds`` [LETHARGY units].
    Complementary slackness made exact: a bound that does not bind is worth 0 (an
    interior-point method leaves about 1e-6 of a dual there); ``unused_J``: what the energy
    bound leaves over, ``hottest_degC`` (6,) each node's highest temperature (None: no
    network)."""
    if unused_J > cfg.battery.energy_budget_J * BINDS_FRACTION:
        energy = 0.0
    limits = np.zeros(6)
    if hottest_degC is not None:
        binds = hottest_degC >= tn.planning_limits_degC(cfg.thermal) - BINDS_K
        limits = np.where(binds, np.asarray(limit) / THETA, 0.0)
    return Sensitivities(
        energy_s_per_MJ=float(energy), limit_s_per_K=limits,
        power_s_per_kWm=(None if power is None
                         else power * mt.power_row_gain(dtds) * 1e3 / cell_m),
        vmax_s_per_mpsm=(None if cap is None
                         else cap * vh.kinetic_cap_slope(cfg.mass_kg, v_max_mps) / cell_m))


def _priced_constraints(b: Builder) -> list:
    """The constraints whose duals ``_sensitivities`` reads (mapping them back takes under
    1 ms at 454 nodes); none without an energy bound."""
    if "energy" not in b.priced:
        return []
    return [c for v in b.priced.values() for c in (v if isinstance(v, list) else [v])]


def _sensitivities(b: Builder, duals: dict) -> Sensitivities | None:
    """From the duals (constraint id -> dual): for a bound on the right of <= or ==,
    d objective / d bound = -(the dual)."""
    if "energy" not in b.priced or not duals:
        return None
    price = {name: -np.sum([duals[c.id] for c in (v if isinstance(v, list) else [v])], axis=0)
             for name, v in b.priced.items()}
    theta, slack = b.q.get("theta"), b.q.get("energy_slack")
    return sensitivities_of(
        b.cfg, b.cell, b.v_max_mps, energy=float(np.sum(price["energy"])),
        unused_J=0.0 if slack is None else float(np.min(slack.value)) * ENERGY,
        limit=np.sum(price["limit"], axis=1) if "limit" in price else np.zeros(6),
        hottest_degC=None if theta is None else np.max(theta.value, axis=1) * THETA,
        power=price.get("power"), dtds=np.asarray(b.q["dtds"].value, dtype=float),
        cap=price.get("vmax"))


FAR_RESIDUAL = 1e-2     # a stopped solve this far from its rows (scaled) found no point near
                        # feasibility: the 70 degC long run of tests/test_thermal.py, 0.97


def solve_blocks(track: Track, cfg: Config, blocks: Sequence[Block],
                 v_max_mps: np.ndarray | None = None, vbar_mps: np.ndarray | None = None,
                 averaged: np.ndarray | None = None, gammabar: np.ndarray | None = None,
                 thetabar: np.ndarray | None = None,
                 layout: Layout | None = None) -> OCPSolution:
    """Build the SOCP from ``blocks`` and solve it with Clarabel (see ``conic``); the
    network averages the cells ``averaged`` (N,), by default those of ``averaged_along``;
    the loss table is read at the ratio ``gammabar`` (N,) and a temperature factor at the
    temperatures ``thetabar`` (6, N) [degC] (see ``node_losses``); a stint's ``layout``
    (its battery budgets and ends; default: one lap's)."""
    t0 = time.perf_counter()
    if v_max_mps is None:
        v_max_mps = track.v_max_mps(cfg.vehicle, cfg.mass_kg)
    b = Builder(track=track, cfg=cfg, v_max_mps=v_max_mps, vbar_mps=vbar_mps,
                averaged=averaged, gammabar=gammabar, thetabar=thetabar, layout=layout)
    for block in blocks:
        block(b)
    problem = cp.Problem(cp.Minimize(cp.sum(b.objective_terms)), b.constraints)
    t1 = time.perf_counter()
    s = cfg.solver
    res = conic.solve(problem, max_iter=s.max_iterations, tol=s.tolerance,
                      iterative_refinement=s.iterative_refinement, verbose=s.verbose,
                      duals=_priced_constraints(b))
    if res.status == "infeasible":
        raise InfeasibleError(
            f"no feasible lap on {track.name} with {cfg.transmission.type.upper()}: the energy "
            f"budget of {cfg.battery.energy_budget_J / 1e6:g} MJ (battery.energy_budget_J / "
            "--energy-mj), the thermal limits or another limit cannot be met; raise the "
            "budget or relax the limits")
    if res.status.startswith("failed"):
        far = res.max_residual > FAR_RESIDUAL
        raise SolveError(f"Clarabel stopped with status {res.clarabel_status} after "
                         f"{res.iterations} iterations on {track.name} (residual "
                         f"{res.max_residual:.1e}, gap {res.rel_gap:.1e}); " + (
                             "so far from every constraint that the scenario is probably "
                             "infeasible (Clarabel did not certify it): relax the thermal "
                             "limits or the energy budget, or start colder" if far else
                             "raise solver.max_iterations or loosen solver.tolerance"))
    solution = _extract(b, v_max_mps)
    return OCPSolution(
        lap_time_s=solution[0], design_ratio=solution[1], energy_used_J=solution[2],
        profile=solution[3], sensitivities=_sensitivities(b, res.duals),
        stats=SolveStats(status=res.status, iterations=res.iterations, build_time_s=t1 - t0,
                         compile_time_s=res.compile_time_s, solver_time_s=res.solver_time_s,
                         wall_time_s=time.perf_counter() - t0))


def _extract(b: Builder, v_max_mps: np.ndarray):
    def val(name):
        return np.asarray(b.q[name].value, dtype=float)

    n, cfg = b.n, b.cfg
    dtds = val("dtds") * LETHARGY
    v = 1.0 / dtds
    gamma = np.broadcast_to(val("gamma"), (n,)).astype(float)
    # report the battery with its exact model along the plan (relaxation slack removed)
    f_b = val("F_b") * FORCE
    p_i, e_b_all = bt.discharge(cfg, f_b * v, dtds * b.cell, soe_dependent="E_b" in b.q,
                                allotment=b.allot)
    f_i, e_b = p_i / v, e_b_all[:n]
    thermal = {}
    if "theta" in b.q:
        mid = b.q["P_mid"]
        thermal = dict(theta_degC=val("theta") * THETA, node_losses_W=val("P_loss") * LOSS,
                       averaged=b.q["average"],
                       midpoint_losses_W=np.zeros((6, n)) if mid is None else val("P_mid") * LOSS)
    profile = Profile(
        s_m=b.track.s_m.copy(), cell_m=b.cell, dtds_spm=dtds,
        v_mps=v, v_max_mps=np.asarray(v_max_mps),
        E_kin_J=val("E_kin") * ENERGY, F_m_N=val("F_m") * FORCE, gamma=gamma,
        omega_m_radps=mt.wheel_ratio(cfg, gamma) * v, F_dc_N=val("F_dc") * FORCE, F_b_N=f_b,
        F_i_N=f_i, E_b_J=e_b, **thermal)
    lap_time = float(vh.lap_time(b.cell, dtds))  # (1); the objective also holds the energy price
    used = float(np.sum(p_i * dtds * b.cell))
    return (lap_time, float(val("design_ratio")), used, profile)


def solve_problem2(track: Track, cfg: Config, layout: Layout | None = None) -> OCPSolution:
    """Problem 2 (speed-independent, no thermal network) for the configured transmission."""
    return solve_blocks(track, cfg, problem2_blocks(), layout=layout)


def solve_problem3(track: Track, cfg: Config, initial: ThermalScenario | str,
                   vbar_mps: np.ndarray, v_max_mps: np.ndarray | None = None,
                   averaged: np.ndarray | None = None, gammabar: np.ndarray | None = None,
                   thetabar: np.ndarray | None = None,
                   layout: Layout | None = None) -> OCPSolution:
    """Problem 3 at the speed profile ``vbar_mps`` [m/s], shape (N,) (``averaged``,
    ``gammabar``, ``thetabar`` and ``layout``: see ``solve_blocks``)."""
    return solve_blocks(track, cfg, problem3_blocks(initial), v_max_mps=v_max_mps,
                        vbar_mps=np.asarray(vbar_mps, dtype=float), averaged=averaged,
                        gammabar=gammabar, thetabar=thetabar, layout=layout)


def horizon_blocks(horizon: Horizon, closed: bool,
                   v_end_max_mps: float = 0.0) -> tuple[Block, ...]:
    """Problem 3 from a measured state: the lap closes for a one-lap horizon (``closed``),
    otherwise the speed at the end is bounded by ``v_end_max_mps``."""
    return (lethargy, kinetics if closed else open_kinetics(v_end_max_mps),
            horizon_start(horizon), ratio, motor_limits, drivetrain, node_losses,
            horizon_network(horizon), horizon_battery(horizon))


def horizon_start(horizon: Horizon) -> Block:
    """The first node's speed at most ``horizon.v0_max_mps`` (what the car can reach there
    from its measured state); free without it."""
    def block(b: Builder) -> None:
        if horizon.v0_max_mps is not None:
            b.constraints.append(b.q["E_kin"][0] <= vh.kinetic_cap(b.mass, horizon.v0_max_mps))
    block.__name__ = "horizon_start"
    return block

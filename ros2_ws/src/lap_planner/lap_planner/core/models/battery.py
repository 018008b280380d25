"""The battery (thesis II-E), eqs. (20)-(26), each written once.

- (20) terminal power   P_b = P_dc + P_aux             (force form: F_b = F_dc + P_aux dt/ds)
- (21) quadratic model  P_i = P_b + alpha_b P_b^2
- (22) SoE model        P_i^2 - P_oc P_i + P_oc P_b = 0 (internal power of a cell with an
                        open-circuit power P_oc = U_oc^2 / R)
- (23) concave P_oc     P_oc(E_b) = min_k (a_k E_b + c_k)
- (24) relaxed (22)     (F_i - F_b) * P_oc / v >= F_i^2, a rotated cone at a given v
- (25) energy chain     E_b[i+1] = E_b[i] - ds_i F_i[i]
- (26) budget           E_b(0) = E_b0, E_b(S) >= 0

Row builders take the scaled variables of ``models.scale`` (forces in FORCE, energies in
ENERGY, P_oc in POWER) and dt/ds in SI; a row is an expression that must be >= 0 unless its
name says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lap_planner.core.models.algebra import NUMPY
from lap_planner.core.models.scale import ENERGY, FORCE, LETHARGY, POWER
from lap_planner.core.params import BatteryParams, Config


@dataclass(frozen=True)
class RaceEnergy:
    """What the car's battery holds over a race: a lap's allocation ``battery.energy_budget_J``,
    refilled at every line (the thesis' rule: each lap is its own problem), or one budget
    ``battery.stint_budget_J`` for the whole race, never refilled. ``capacity_J``: what a
    full battery holds (what the battery topic's percentage is of); the plant reads its state
    of energy against it, as the planner's model reads a lap's allocation."""

    capacity_J: float
    refilled_at_line: bool

    @staticmethod
    def of(cfg: Config) -> RaceEnergy:
        b = cfg.battery
        if b.stint_budget_J > 0:
            return RaceEnergy(b.stint_budget_J, refilled_at_line=False)
        return RaceEnergy(b.energy_budget_J, refilled_at_line=True)


def terminal_force(bat: BatteryParams, f_dc, dtds):
    """(20) scaled: F_b = F_dc + P_aux dt/ds, dt/ds in LETHARGY units."""
    return f_dc + bat.aux_power_W * LETHARGY / FORCE * dtds


@dataclass(frozen=True)
class Allotment:
    """The energy a grid of one or more laps may draw (25), (26): the battery's chain starts
    at node ``starts[k]`` with ``budgets_J[k]`` [J] (a lap's allocation, or a stint's budget),
    and the stretch before each start must leave >= 0 of its own. P_oc (23) is read at
    ``soe_scale * E_b``: the state of energy of the pack of one lap's model that a share of a
    larger budget stands for (1 for per-lap allocations). ``floor_J`` [J]: a battery that is
    never refilled keeps at least this at every node, not only at its end (None: the ends
    alone, as (26) asks of a lap's allocation).
    Without the floor a race's last lap on one budget planned to dip below what it had to
    leave at the flag and win it back by braking with the motors just before the line (the
    car's kinetic energy is worth nothing past the flag): the short track's third lap on
    24 MJ planned 0.24 MJ at the last node before the line for a 0.36 MJ reserve, and the car,
    drawing a little more than the plan, came within 0.12 MJ of empty."""

    starts: tuple[int, ...]
    budgets_J: tuple[float, ...]
    soe_scale: float = 1.0
    floor_J: float | None = None

    def __post_init__(self) -> None:
        if (not self.starts or self.starts[0] != 0 or len(self.starts) != len(self.budgets_J)
                or any(b <= a for a, b in zip(self.starts, self.starts[1:]))):
            raise ValueError(f"allotment starts {self.starts}: allowed: increasing from node "
                             "0, one budget each")

    @staticmethod
    def lap(cfg: Config) -> Allotment:
        """One lap: ``battery.energy_budget_J`` from node 0 (the thesis' (26))."""
        return Allotment((0,), (cfg.battery.energy_budget_J,))

    @staticmethod
    def per_lap(cfg: Config, lap_starts) -> Allotment:
        """``battery.energy_budget_J`` for each lap from its first node."""
        starts = tuple(int(j) for j in lap_starts)
        return Allotment(starts, (cfg.battery.energy_budget_J,) * len(starts))

    @staticmethod
    def total(cfg: Config, budget_J: float, full_J: float | None = None,
              floor_J: float = 0.0) -> Allotment:
        """One budget for the whole grid, P_oc read at the same state of energy as one lap's
        model at the same fraction of its budget (of ``full_J``, the stint's whole budget,
        when ``budget_J`` is what is left of it), never below ``floor_J`` on the way."""
        return Allotment((0,), (float(budget_J),),
                         cfg.battery.energy_budget_J / (full_J or budget_J), float(floor_J))

    def segment_of(self, n: int) -> np.ndarray:
        """The allotment each of ``n`` nodes draws from (n,)."""
        return np.searchsorted(np.asarray(self.starts), np.arange(n), side="right") - 1


def open_circuit_rows(bat: BatteryParams, e_b, p_oc, soe_scale: float = 1.0) -> list:
    """(23) relaxed: P_oc <= a_k E_b + c_k for every piece k (E_b in ENERGY, P_oc in POWER),
    read at ``soe_scale * E_b`` (``Allotment``)."""
    return [a_k * soe_scale * ENERGY / POWER * e_b + c_k / POWER - p_oc
            for a_k, c_k in zip(bat.soe.poc_slope_WpJ, bat.soe.poc_intercept_W)]


def internal_cone(f_i, f_b, p_oc_over_v):
    """(24) as x * y >= z^2 with x, y >= 0: returns (x, y, z) for F_i, F_b in FORCE and
    ``p_oc_over_v`` = P_oc dt/ds with P_oc in POWER and dt/ds in SI."""
    return f_i - f_b, POWER / FORCE * p_oc_over_v, f_i


def energy_step(cell_m, e_b, e_b_next, f_i, ops=NUMPY):
    """(25) scaled, == 0: E_b[i+1] - E_b[i] + ds_i F_i[i] (E_b in ENERGY, F_i in FORCE, ds_i
    the cell [m], a number or one per node)."""
    return e_b_next - e_b + ops.mul(FORCE / ENERGY * np.asarray(cell_m, dtype=float), f_i)


def energy_used(cell_m, f_i, ops):
    """The left side of (25)-(26) summed over the grid [ENERGY]: sum ds_i F_i."""
    return FORCE / ENERGY * ops.total(ops.mul(cell_m, f_i))


def internal_power_W(bat: BatteryParams, p_b_W):
    """(21): internal power drawn from the cells [W]."""
    p = np.asarray(p_b_W)
    return p + bat.loss_alpha_perW * p ** 2


def open_circuit_power_W(cfg: Config, e_b_J, soe_scale: float = 1.0):
    """(23) at equality: P_oc(E_b) = min_k (a_k E_b + c_k) [W], read at ``soe_scale * E_b``."""
    soe = cfg.battery.soe
    e = soe_scale * np.asarray(e_b_J, dtype=float)
    return np.min([a * e + c for a, c in zip(soe.poc_slope_WpJ, soe.poc_intercept_W)], axis=0)


def discharge(cfg: Config, p_b_W, dt_s, soe_dependent: bool,
              allotment: Allotment | None = None):
    """Internal power P_i [W], (N,), and battery energy E_b [J], (N+1,), along terminal
    power P_b and step durations dt, with the exact battery model: (21), or (22) with P_oc(E_b)
    of (23) (the physical, smaller root), E_b starting again at each start of the
    ``allotment`` (default: one lap's). Used to report energy without the relaxations'
    slack."""
    p_b = np.asarray(p_b_W, dtype=float)
    dt = np.asarray(dt_s, dtype=float)
    allot = allotment or Allotment.lap(cfg)
    restart = dict(zip(allot.starts, allot.budgets_J))
    e = np.empty(p_b.size + 1)
    p_i = np.empty_like(p_b)
    for k in range(p_b.size):
        if k in restart:
            e[k] = restart[k]
        if soe_dependent:
            poc = float(open_circuit_power_W(cfg, e[k], allot.soe_scale))
            disc = max(0.0, 1.0 - 4.0 * p_b[k] / poc)
            p_i[k] = 0.5 * poc * (1.0 - np.sqrt(disc))
        else:
            p_i[k] = internal_power_W(cfg.battery, p_b[k])
        e[k + 1] = e[k] - p_i[k] * dt[k]
    return p_i, e

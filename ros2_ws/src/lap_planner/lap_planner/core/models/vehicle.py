"""The vehicle in the space domain (thesis II-A), eqs. (1)-(8), each written once.

- (1)  lap time          T = sum_i ds_i dt/ds[i]   (ds_i the cell from node i, uniform or not)
- (2)  lethargy          dt/ds * v >= 1
- (3)  kinetic energy    E_kin >= m v^2 / 2
- (4)  dynamics          dE_kin/ds = F_p - F_d (forward Euler between nodes)
- (5)  resistance        F_d = rho c_d A / m * E_kin + m g (sin a + c_r cos a)
- (6), (11) drivetrain   F_p <= eta F_m and F_p <= F_m / eta
- (7)  speed cap         E_kin <= m v_max(s)^2 / 2
- (8)  closed lap        node N is node 0

Functions that build rows take an algebra (``models.algebra``) and the scaled variables of
``models.scale``: lethargy dt/ds [LETHARGY], speed [SPEED], energies [ENERGY], forces [FORCE].
A row is an expression that must be >= 0 (or == 0 where the name says so).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lap_planner.core.models.algebra import NUMPY
from lap_planner.core.models.scale import ENERGY, FORCE, LETHARGY, SPEED
from lap_planner.core.params import GRAVITY_MPS2, Config


@dataclass(frozen=True)
class Resistance:
    """(5) as F_d = per_kinetic_1pm * E_kin + static_N: aerodynamic drag per joule of kinetic
    energy [1/m] and the grade plus rolling resistance at each node [N], (N,)."""

    per_kinetic_1pm: float
    static_N: np.ndarray


def resistance(cfg: Config, mass_kg: float, grade_rad) -> Resistance:
    """The coefficients of (5) for a car of ``mass_kg`` on grades ``grade_rad`` [rad]."""
    veh = cfg.vehicle
    a = np.asarray(grade_rad, dtype=float)
    return Resistance(
        per_kinetic_1pm=veh.drag_coefficient * veh.frontal_area_m2 * veh.air_density_kgpm3
        / mass_kg,
        static_N=mass_kg * GRAVITY_MPS2 * (np.sin(a) + veh.rolling_resistance * np.cos(a)))


def drag_force_N(cfg: Config, mass_kg: float, v_mps, grade_rad):
    """(5) at speed ``v_mps`` [N] (the plant, the forward-backward pass)."""
    r = resistance(cfg, mass_kg, grade_rad)
    return r.per_kinetic_1pm * 0.5 * mass_kg * np.asarray(v_mps) ** 2 + r.static_N


def lap_time(cell_m, dtds, ops=NUMPY):
    """(1): the lap time [s] of dt/ds [s/m] over cells of ``cell_m`` [m] (a number or one per
    node), SI in, SI out."""
    return ops.total(ops.mul(cell_m, dtds))


def lethargy_product() -> float:
    """(2) scaled: dt/ds * v >= this, with dt/ds in LETHARGY and v in SPEED units."""
    return 1.0 / (LETHARGY * SPEED)


def kinetic_coefficient(mass_kg: float) -> float:
    """(3) scaled: E_kin >= k v^2 with E_kin in ENERGY and v in SPEED units."""
    return 0.5 * mass_kg * SPEED ** 2 / ENERGY


def kinetic_cap(mass_kg: float, v_max_mps):
    """(7) scaled: the largest E_kin [ENERGY] at each node."""
    return 0.5 * mass_kg * np.asarray(v_max_mps) ** 2 / ENERGY


def kinetic_cap_slope(mass_kg: float, v_max_mps):
    """d ``kinetic_cap`` / d v_max [ENERGY per m/s]: what one more m/s of v_max allows."""
    return mass_kg * np.asarray(v_max_mps) / ENERGY


def propulsion_force(res: Resistance, cell_m, e_kin, e_kin_next, ops=NUMPY):
    """(4) with (5), scaled: F_p [FORCE] = (E_kin+ - E_kin) / ds + F_d, E_kin in ENERGY, ds
    the cell from each node [m] (a number or one per node)."""
    drag = res.per_kinetic_1pm * ENERGY / FORCE * e_kin + res.static_N / FORCE
    return ops.mul(ENERGY / FORCE / np.asarray(cell_m, dtype=float), e_kin_next - e_kin) + drag


def drivetrain_rows(efficiency: float, f_p, f_m) -> list:
    """(6), (11): F_p <= eta F_m and F_p <= F_m / eta (motoring and regenerating)."""
    return [efficiency * f_m - f_p, f_m / efficiency - f_p]


def wheel_force_N(efficiency: float, f_m_N: float) -> float:
    """(6), (11) at equality, one value [N] (the plant): the force at the wheels."""
    return efficiency * f_m_N if f_m_N >= 0 else f_m_N / efficiency

"""Powertrain relations of the thesis in plain numpy, SI units, for the whole car
(``motor.count`` identical motors lumped into one).

- (9)  motor speed   omega_m = gamma * gamma_fd / r_w * v
- (12) torque limit  |F_m| <= n * gamma * gamma_fd * T_max / r_w
- (13) power limit   |F_m| <= n * (c_m1 * gamma * gamma_fd / r_w + c_m2 / v)
- (14) speed limit   v <= omega_max * r_w / (gamma * gamma_fd)
- (15) losses        P_dc = P_m + (alpha_m / n) * P_m^2   (n motors sharing P_m equally)

The thesis writes (12) and (13) without gamma_fd; with gamma_fd = 1 (our default) they agree,
and with another final drive the force at the wheel stays consistent with (9).
F_m is the motor force referred to the wheels, before drivetrain losses.
"""

from __future__ import annotations

import numpy as np

from lap_planner.core.params import GRAVITY_MPS2, Config


def wheel_ratio(cfg: Config, gamma):
    """Total ratio gamma * gamma_fd / r_w [1/m]: omega_m = wheel_ratio * v."""
    return np.asarray(gamma) * cfg.vehicle.final_drive_ratio / cfg.vehicle.wheel_radius_m


def motor_speed_radps(cfg: Config, gamma, v_mps):
    """Eq. (9): motor speed [rad/s]."""
    return wheel_ratio(cfg, gamma) * np.asarray(v_mps)


def max_motor_force_N(cfg: Config, gamma, v_mps):
    """Largest |F_m| [N] at speed v from (12) and (13); (14) is checked separately."""
    m, g = cfg.motor, wheel_ratio(cfg, gamma)
    v = np.maximum(np.asarray(v_mps, dtype=float), 1e-9)
    torque = m.count * m.max_torque_Nm * g
    power = m.count * (m.power_limit_c1_Nm * g + m.power_limit_c2_W / v)
    return np.minimum(torque, power)


def max_motor_speed_mps(cfg: Config, gamma):
    """Eq. (14): vehicle speed at the motor's maximum speed [m/s]."""
    return cfg.motor.max_speed_radps / wheel_ratio(cfg, gamma)


def dc_power_W(cfg: Config, p_m_W):
    """Speed-independent loss model (15) for the whole car: DC power [W]."""
    p = np.asarray(p_m_W)
    return p + cfg.motor.loss_alpha_perW / cfg.motor.count * p ** 2


def battery_internal_power_W(cfg: Config, p_b_W):
    """Quadratic battery model of (21): internal power drawn from the cells [W]."""
    p = np.asarray(p_b_W)
    return p + cfg.battery.loss_alpha_perW * p ** 2


def drag_force_N(cfg: Config, mass_kg: float, v_mps, grade_rad):
    """Eq. (5): aerodynamic drag plus grade and rolling resistance [N]."""
    veh = cfg.vehicle
    aero = 0.5 * veh.drag_coefficient * veh.frontal_area_m2 * veh.air_density_kgpm3 \
        * np.asarray(v_mps) ** 2
    a = np.asarray(grade_rad)
    return aero + mass_kg * GRAVITY_MPS2 * (np.sin(a) + veh.rolling_resistance * np.cos(a))


def open_circuit_power_W(cfg: Config, e_b_J):
    """Eq. (23) at equality: P_oc(E_b) = min_k (a_k E_b + c_k) [W]."""
    soe = cfg.battery.soe
    e = np.asarray(e_b_J, dtype=float)
    return np.min([a * e + c for a, c in zip(soe.poc_slope_WpJ, soe.poc_intercept_W)], axis=0)


def battery_discharge(cfg: Config, p_b_W, dt_s, soe_dependent: bool):
    """Internal power P_i [W], (N,), and battery energy E_b [J], (N+1,), along terminal
    power P_b and step durations dt, with the exact battery model: the quadratic model of
    (21), or (22) with P_oc(E_b) of (23) (the physical, smaller root of
    P_i^2 - P_oc P_i + P_oc P_b = 0). Used to report energy without the relaxations' slack."""
    p_b = np.asarray(p_b_W, dtype=float)
    dt = np.asarray(dt_s, dtype=float)
    e = np.empty(p_b.size + 1)
    e[0] = cfg.battery.energy_budget_J
    p_i = np.empty_like(p_b)
    for k in range(p_b.size):
        if soe_dependent:
            poc = float(open_circuit_power_W(cfg, e[k]))
            disc = max(0.0, 1.0 - 4.0 * p_b[k] / poc)
            p_i[k] = 0.5 * poc * (1.0 - np.sqrt(disc))
        else:
            p_i[k] = battery_internal_power_W(cfg, p_b[k])
        e[k + 1] = e[k] - p_i[k] * dt[k]
    return p_i, e

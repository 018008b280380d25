"""An independent forward-backward lap-time pass, to check the SOCP's optimality.

With abundant energy and free mechanical braking, the time-optimal speed profile of the
model of Problem 2 is the point-wise largest one the car can reach: accelerate as hard as the
torque (12) and power (13) limits allow, never above v_max(s) or the motor-speed limit (14).
The braking side is already inside v_max(s) (its braking envelope), so the backward pass is
the cap by v_max. The pass uses the same discretisation as ``ocp``: forward Euler on the
kinetic energy with drag at the node, lap time = sum ds / v_i, and a closed lap (it starts at
the slowest point of the cap, which the optimum must touch).
"""

from __future__ import annotations

import numpy as np

from lap_planner.core.models.motor import max_motor_force_N, max_motor_speed_mps
from lap_planner.core.models.vehicle import drag_force_N
from lap_planner.core.params import Config
from lap_planner.core.track import Track


def forward_backward_speed(track: Track, cfg: Config, gear_ratio: float,
                           v_max_mps: np.ndarray | None = None) -> np.ndarray:
    """Speed at every node [m/s], shape (N,), for an FGT with ratio ``gear_ratio``."""
    mass, cell, eta = cfg.mass_kg, track.cell_m, cfg.drivetrain_efficiency
    if v_max_mps is None:
        v_max_mps = track.v_max_mps(cfg.vehicle, mass)
    cap = np.minimum(v_max_mps, max_motor_speed_mps(cfg, gear_ratio))
    e_cap = 0.5 * mass * cap ** 2
    n = cap.size
    start = int(np.argmin(e_cap))
    e = e_cap.copy()
    for k in range(n):
        i = (start + k) % n
        j = (i + 1) % n
        v = np.sqrt(2.0 * e[i] / mass)
        push = eta * max_motor_force_N(cfg, gear_ratio, v) - drag_force_N(
            cfg, mass, v, track.grade_rad[i])
        e[j] = min(e_cap[j], e[i] + cell[i] * push)
    return np.sqrt(2.0 * e / mass)


def forward_backward_lap_time(track: Track, cfg: Config, gear_ratio: float) -> float:
    """Lap time [s] of :func:`forward_backward_speed`."""
    return float(np.sum(track.cell_m / forward_backward_speed(track, cfg, gear_ratio)))

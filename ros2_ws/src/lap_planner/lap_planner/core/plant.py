"""The time-domain reference plant: our stand-in for the thesis' Motor-CAD (appendices A-C).

It is more detailed than the planner's model and shares none of its loss equations:

Motor (per motor, d-q model of an interior permanent magnet machine; p pole pairs,
magnet flux psi_m, inductances L_d < L_q, peak phase current I_max, DC link U_dc):

- torque            T = 3/2 p (psi_m i_q + (L_d - L_q) i_d i_q)
- voltage limit     omega_e |psi| <= U_dc / sqrt(3), |psi|^2 = (psi_m + L_d i_d)^2 + (L_q i_q)^2
- current limit     i_d^2 + i_q^2 <= I_max^2
- operating point   the feasible (i_d <= 0, i_q) with the least current for the torque asked
  (MTPA below base speed, field weakening above); the torque envelope is the largest torque
  with a feasible point.
- copper            P_cu = 3/2 R(theta) k_ac(omega) |i|^2, R(theta) = R_20 (1 + alpha (theta - 20)),
                    k_ac = 1 + (k_ac,max - 1) (omega / omega_max)^2, split between the slot
                    windings (wd, at theta_wd) and the end-windings (ew, at theta_ew);
- stator iron       P_st = (k_h f + k_e f^2) (|psi| / psi_m)^2, f = p omega / 2 pi;
- rotor iron        P_rt = rotor fraction * P_st;
- magnet eddy       P_pm = k_pm f^2 (1 + (|i| / I_max)^2);
- shaft             P_sf = T_fric omega + k_w omega^3 (bearings and windage).

Thermal: the six-node network of ``models.thermal`` in time, with the plant's own capacities
and conductances (and ``plant.loss_scale`` on its node losses: a model error the
identification, which runs the motor model alone, never sees), optionally a stator-to-coolant
conductance rising with the stator temperature. Battery: open-circuit voltage U_oc(SoE) from a
table, internal resistance R: P_b = U_oc I - R I^2, internal power U_oc I. Vehicle:
longitudinal dynamics in time with the drag of eq. (5) and a driver that applies the commanded
force, brakes to the commanded target speed where the command does not drive (its force is
<= 0: braking, coasting, a speed cap), and brakes so as never to exceed v_max(s). Where the
command drives, its target speed is no limit: a driver does not brake against its own motor
(one that did took 10 MJ of the motors' drive over the main job's three laps and 1.3 % of
their time, README "The driver").

Magnitudes (config/default.yaml ``plant``): typical of 100 kW-class IPM traction motors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lap_planner.core.models import thermal as tn
from lap_planner.core.models.battery import RaceEnergy
from lap_planner.core.models.motor import wheel_ratio
from lap_planner.core.models.vehicle import drag_force_N, wheel_force_N
from lap_planner.core.params import Config, PlantMotorParams
from lap_planner.core.track import periodic_interp

N_ID_GRID = 401


@dataclass(frozen=True)
class MotorPoint:
    """Operating points, arrays of one shape: currents [A], flux [Wb], torque [N*m],
    node losses [W] (6, ...), ``feasible`` where the torque could be delivered."""

    i_d: np.ndarray
    i_q: np.ndarray
    flux_Wb: np.ndarray
    torque_Nm: np.ndarray
    losses_W: np.ndarray
    feasible: np.ndarray


class Motor:
    """The IPM reference motor (one of ``motor.count`` identical ones)."""

    def __init__(self, m: PlantMotorParams, max_speed_radps: float):
        self.m, self.omega_max = m, max_speed_radps
        self.v_max = m.dc_voltage_V / np.sqrt(3.0)
        self._id_grid = np.linspace(-m.max_current_A, 0.0, N_ID_GRID)
        self._kt = self._torque_per_iq(self._id_grid)[None, :]     # per unit i_q, (1, grid)

    def _iq_limit(self, i_d, omega):
        """Largest |i_q| allowed by the current and voltage limits at i_d, speed omega."""
        m = self.m
        cur = np.sqrt(np.maximum(m.max_current_A ** 2 - i_d ** 2, 0.0))
        omega_e = np.maximum(m.pole_pairs * np.abs(omega), 1e-9)
        psi_allowed = self.v_max / omega_e
        psi_d = m.flux_linkage_Wb + m.inductance_d_H * i_d
        volt = np.sqrt(np.maximum(psi_allowed ** 2 - psi_d ** 2, 0.0)) / m.inductance_q_H
        ok = np.abs(psi_d) <= psi_allowed
        return np.where(ok, np.minimum(cur, volt), -1.0)

    def _torque_per_iq(self, i_d):
        m = self.m
        return 1.5 * m.pole_pairs * (m.flux_linkage_Wb
                                     + (m.inductance_d_H - m.inductance_q_H) * i_d)

    def max_torque_Nm(self, omega_radps) -> np.ndarray:
        """Torque envelope [N*m] at motor speed omega (same shape)."""
        w = np.atleast_1d(np.asarray(omega_radps, dtype=float))
        lim = self._iq_limit(self._id_grid[None, :], w[:, None])
        return self._envelope(lim).reshape(np.shape(omega_radps))

    def _envelope(self, iq_limit) -> np.ndarray:
        """The largest torque over the i_d grid, given the |i_q| limits there, (N, grid)."""
        t = np.where(iq_limit >= 0, self._kt * iq_limit, 0.0)
        return t.max(axis=1)

    def operate(self, torque_Nm, omega_radps, theta_wd_degC=20.0, theta_ew_degC=20.0
                ) -> MotorPoint:
        """The least-current operating point delivering ``torque_Nm`` (clipped to the
        envelope, ``feasible`` False where clipped), and its node losses."""
        m = self.m
        t_req = np.atleast_1d(np.asarray(torque_Nm, dtype=float))
        w = np.broadcast_to(np.atleast_1d(np.asarray(omega_radps, dtype=float)), t_req.shape)
        i_d = self._id_grid[None, :]
        lim = self._iq_limit(i_d, w[:, None])
        t_max = self._envelope(lim)
        feasible = np.abs(t_req) <= t_max * (1 + 1e-9)
        t = np.clip(t_req, -t_max, t_max)
        i_q_abs = np.abs(t)[:, None] / self._kt
        ok = i_q_abs <= lim * (1 + 1e-9) + 1e-9
        current = np.where(ok, i_d ** 2 + i_q_abs ** 2, np.inf)
        k = np.argmin(current, axis=1)
        idx = np.arange(t.size)
        i_d_best = self._id_grid[k]
        i_q_best = np.sign(t) * i_q_abs[idx, k]
        psi = np.hypot(m.flux_linkage_Wb + m.inductance_d_H * i_d_best,
                       m.inductance_q_H * i_q_best)
        losses = self.losses_W(w, i_d_best, i_q_best, psi, theta_wd_degC, theta_ew_degC)
        shape = np.shape(torque_Nm) or (1,)
        return MotorPoint(i_d=i_d_best.reshape(shape), i_q=i_q_best.reshape(shape),
                          flux_Wb=psi.reshape(shape), torque_Nm=t.reshape(shape),
                          losses_W=losses.reshape((6,) + shape),
                          feasible=feasible.reshape(shape))

    def losses_W(self, omega, i_d, i_q, psi, theta_wd, theta_ew) -> np.ndarray:
        """Node losses [W], (6, ...), in the order sf, rt, pm, st, wd, ew."""
        m = self.m
        w = np.abs(np.asarray(omega, dtype=float))
        i2 = np.asarray(i_d) ** 2 + np.asarray(i_q) ** 2
        k_ac = 1.0 + (m.ac_factor_at_max_speed - 1.0) * (w / self.omega_max) ** 2
        r = lambda th: m.resistance_20C_Ohm * (1.0 + m.copper_temperature_coeff_perK  # noqa
                                               * (np.asarray(th) - 20.0))
        copper = 1.5 * k_ac * i2
        f = m.pole_pairs * w / (2 * np.pi)
        flux = (np.asarray(psi) / m.flux_linkage_Wb) ** 2
        p_st = (m.stator_hysteresis_WpHz * f + m.stator_eddy_WpHz2 * f ** 2) * flux
        p_rt = m.rotor_iron_fraction * p_st
        p_pm = m.magnet_eddy_WpHz2 * f ** 2 * (1.0 + i2 / m.max_current_A ** 2)
        p_sf = m.bearing_friction_Nm * w + m.windage_Ws3 * w ** 3
        fe = m.end_winding_copper_fraction
        p_wd = (1.0 - fe) * copper * r(theta_wd)
        p_ew = fe * copper * r(theta_ew)
        return np.array(np.broadcast_arrays(p_sf, p_rt, p_pm, p_st, p_wd, p_ew))


class Battery:
    """Open-circuit voltage over state of energy and an internal resistance."""

    def __init__(self, cfg: Config):
        b = cfg.plant.battery
        self.b = b
        self._soe = np.linspace(0.0, 1.0, len(b.cell_ocv_V))
        self._ocv = np.asarray(b.cell_ocv_V) * b.cells_in_series
        # a race on one budget for all its laps: the pack that holds it, the lap's pack
        # scaled (its state of energy read as the planner's model reads it)
        self.capacity_J = (b.capacity_J * RaceEnergy.of(cfg).capacity_J
                           / cfg.battery.energy_budget_J)

    def ocv_V(self, energy_J):
        return np.interp(np.asarray(energy_J) / self.capacity_J, self._soe, self._ocv)

    def open_circuit_power_W(self, energy_J):
        """U_oc^2 / R [W]: the quantity the planner's (22)-(23) approximate."""
        return self.ocv_V(energy_J) ** 2 / self.b.internal_resistance_Ohm

    def current_A(self, p_terminal_W, energy_J):
        """Cell current [A] for a terminal power P_b: P_b = U_oc I - R I^2, the smaller root."""
        u, r = self.ocv_V(energy_J), self.b.internal_resistance_Ohm
        disc = np.maximum(u ** 2 - 4.0 * r * np.asarray(p_terminal_W), 0.0)
        return (u - np.sqrt(disc)) / (2.0 * r)

    def internal_power_W(self, p_terminal_W, energy_J):
        """Power drawn from the cells [W] for a terminal power P_b."""
        return self.ocv_V(energy_J) * self.current_A(p_terminal_W, energy_J)

    def after_J(self, energy_J: float, p_terminal_W: float, dt_s: float) -> float:
        """The energy left [J] after drawing a terminal power P_b for ``dt_s`` (one step)."""
        return energy_J - float(self.internal_power_W(p_terminal_W, energy_J)) * dt_s


def terminal_power_W(cfg: Config, drive_W, losses_W):
    """P_b [W]: the motors' mechanical power ``drive_W`` (all motors), their node losses
    ``losses_W`` (6, ...) per motor and the auxiliaries."""
    return drive_W + cfg.motor.count * np.sum(losses_W, axis=0) + cfg.battery.aux_power_W


class ThermalPlant:
    """The six-node network in time with the plant's coefficients [degC]."""

    def __init__(self, cfg: Config):
        th = cfg.plant.thermal
        self.th = th
        self.c = tn.capacities(th)
        self.k = tn.conductance_matrix(th)
        self.b = tn.coolant_vector(th)
        self.conv = cfg.plant.coolant_convection_coeff_perK
        self.k_inf = th.conductance_WpK.st_inf
        lam = np.linalg.eigvals(self.k / self.c[:, None])
        self._stable_step_s = float(2.0 / np.max(np.abs(lam)))

    def derivative(self, theta, losses_W):
        """dtheta/dt [K/s] for temperatures (6,) and node losses (6,)."""
        extra = 0.0
        if self.conv:
            rise = theta[3] - self.th.coolant_temperature_degC
            extra = self.k_inf * self.conv * rise * rise          # added jacket heat flow
        d = losses_W - self.k @ theta + self.b
        d[3] -= extra
        return d / self.c

    def max_stable_step_s(self) -> float:
        """Largest explicit step with all eigenvalues of the map inside the unit disk (the
        network's matrices are constant: computed once)."""
        return self._stable_step_s


@dataclass(frozen=True)
class PlantRun:
    """A lap driven on the plant; arrays over time steps (K,), temperatures (6, K)."""

    t_s: np.ndarray
    s_m: np.ndarray
    v_mps: np.ndarray
    torque_Nm: np.ndarray          # per motor, delivered
    omega_m_radps: np.ndarray
    P_b_W: np.ndarray              # battery terminal power
    E_b_J: np.ndarray
    theta_degC: np.ndarray
    losses_W: np.ndarray           # per motor, (6, K)
    work_J: float                  # work of all longitudinal forces (for the energy check)
    envelope_clipped: int          # steps where the motor could not give the torque asked

    @property
    def lap_time_s(self) -> float:
        return float(self.t_s[-1])


@dataclass
class PlantState:
    """The plant's state: time [s], distance driven [m] (grows over laps), speed [m/s], node
    temperatures [degC] (6,), battery energy [J], work of the longitudinal forces [J]."""

    t_s: float
    s_m: float
    v_mps: float
    theta_degC: np.ndarray
    energy_J: float
    work_J: float = 0.0


@dataclass(frozen=True)
class StepOutput:
    """What one step did: torque per motor [N*m], motor speed [rad/s], battery terminal
    power [W], node losses per motor [W] (6,), whether the torque asked was available, the
    power the mechanical brakes took [W] and the motors' mechanical power, all of them [W]."""

    torque_Nm: float
    omega_m_radps: float
    P_b_W: float
    losses_W: np.ndarray
    feasible: bool
    brake_W: float = 0.0
    drive_W: float = 0.0

    @property
    def drive_into_brakes_W(self) -> float:
        """The motors' drive the brakes take at once: the lesser of the two powers while both
        act [W]."""
        return min(self.brake_W, max(self.drive_W, 0.0))


class Plant:
    """Vehicle, motors, transmission, battery and thermal network in the time domain."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.motor = Motor(cfg.plant.motor, cfg.motor.max_speed_radps)
        self.battery = Battery(cfg)
        self.thermal = ThermalPlant(cfg)
        # ``plant.loss_scale``: the plant's own losses scaled, model error the identification
        # (which runs the motor model directly) never sees
        self.loss_scale = np.array(cfg.plant.loss_scale.as_tuple())

    def step(self, state: PlantState, force_N: float, gamma: float, v_ref_mps: float,
             v_max_at, grade_rad: float, dt_s: float, brake_gain_ps: float = 5.0
             ) -> StepOutput:
        """Advance ``state`` by ``dt_s`` (in place). The motor force at the wheels ``force_N``
        (all motors, before drivetrain losses) and the ratio ``gamma`` are applied as far as
        the motors can; where ``force_N`` <= 0 the driver brakes mechanically when faster than
        ``v_ref_mps``, and it never exceeds v_max (``v_max_at(s)`` [m/s] at distance s).
        Semi-implicit Euler: v+ = v + a dt, s+ = s + v+ dt; the network takes explicit
        sub-steps within its stability limit."""
        cfg = self.cfg
        mass, eta, n = cfg.mass_kg, cfg.drivetrain_efficiency, cfg.motor.count
        s, v = state.s_m, state.v_mps
        ratio = float(wheel_ratio(cfg, gamma))
        omega = ratio * v
        point = self.motor.operate(force_N / (n * ratio), omega, state.theta_degC[4],
                                   state.theta_degC[5])
        torque = float(point.torque_Nm[0])
        loss = point.losses_W[:, 0] * self.loss_scale
        f_motor = n * torque * ratio
        f_wheel = wheel_force_N(eta, f_motor)
        f_drag = float(drag_force_N(cfg, mass, v, grade_rad))
        v_ref = min(v_ref_mps if force_N <= 0.0 else math.inf, v_max_at(s))
        f_brake = max(0.0, brake_gain_ps * mass * (v - v_ref))
        v_next = v + dt_s * (f_wheel - f_drag - f_brake) / mass
        limit = v_max_at(s + max(v_next, 0.0) * dt_s)
        if v_next > limit:                                # never above v_max(s)
            f_brake += mass * (v_next - limit) / dt_s
            v_next = limit
        v_next = max(v_next, 0.1)
        state.work_J += (f_wheel - f_drag - f_brake) * 0.5 * (v + v_next) * dt_s
        drive = n * torque * omega
        p_b = float(terminal_power_W(cfg, drive, loss))
        state.energy_J = self.battery.after_J(state.energy_J, p_b, dt_s)
        sub = max(1, int(np.ceil(dt_s / (0.5 * self.thermal.max_stable_step_s()))))
        theta = state.theta_degC
        for _ in range(sub):
            theta = theta + (dt_s / sub) * self.thermal.derivative(theta, loss)
        state.theta_degC = theta
        state.v_mps = v_next
        state.s_m = s + v_next * dt_s
        state.t_s += dt_s
        return StepOutput(torque_Nm=torque, omega_m_radps=omega, P_b_W=p_b, losses_W=loss,
                          feasible=bool(point.feasible[0]),
                          brake_W=f_brake * 0.5 * (v + state.v_mps), drive_W=drive)

    def drive(self, track, v_max_mps, plan_s_m, plan_force_N, plan_gamma, plan_v_mps,
              dt_s: float, theta0_degC, energy0_J: float, brake_gain_ps: float = 5.0
              ) -> PlantRun:
        """Drive one lap following a plan over s (see ``step``): the plan's force and ratio
        are fed forward, its speed is the driver's braking reference."""
        length = track.length_m

        def at(arr, s):                       # periodic linear interpolation over the lap
            return periodic_interp(plan_s_m, length, arr, s)

        state = PlantState(t_s=0.0, s_m=0.0, v_mps=float(plan_v_mps[0]),
                           theta_degC=np.array(theta0_degC, dtype=float),
                           energy_J=float(energy0_J))
        rows = []
        clipped = 0
        while state.s_m < length:
            s, v, t = state.s_m, state.v_mps, state.t_s
            out = self.step(state, at(plan_force_N, s), at(plan_gamma, s), at(plan_v_mps, s),
                            lambda x: at(v_max_mps, x), at(track.grade_rad, s), dt_s,
                            brake_gain_ps)
            clipped += int(not out.feasible)
            rows.append((t, s, v, out.torque_Nm, out.omega_m_radps, out.P_b_W,
                         state.energy_J, *state.theta_degC, *out.losses_W))
        # the step that crossed the line: time to the line by linear interpolation
        over = (state.s_m - length) / max(state.v_mps, 1e-9)
        rows.append((state.t_s - over, length, state.v_mps, *rows[-1][3:]))
        a = np.array(rows)
        return PlantRun(t_s=a[:, 0], s_m=a[:, 1], v_mps=a[:, 2], torque_Nm=a[:, 3],
                        omega_m_radps=a[:, 4], P_b_W=a[:, 5], E_b_J=a[:, 6],
                        theta_degC=a[:, 7:13].T, losses_W=a[:, 13:19].T, work_J=state.work_J,
                        envelope_clipped=clipped)

"""The closed-loop vehicle simulation behind the ``simulator`` node (pure core, no ROS).

The reference plant (``core.plant``) is stepped at ``simulator.step_s``; its sensors are
sampled at their own rates (optionally with seeded Gaussian noise): track position and speed,
battery, and each motor node's temperature. The latest setpoint's force and ratio are applied
and its target speed is the driver's braking reference; when no setpoint is younger than
``simulator.setpoint_timeout_s`` a safe driver takes over (a fraction of v_max as target, a
fraction of the torque envelope, the last ratio).

Energy per lap: as in the thesis, ``battery.energy_budget_J`` is the energy allowed for one
lap; the battery's energy is set back to it at every crossing of the line (the lap's
allocation of a larger pack), so each lap is the thesis' problem and the battery topic reports
what is left of this lap's allocation; with one budget for the race
(``battery.stint_budget_J``, ``models.battery.RaceEnergy``) it starts with that and is never
refilled. A fault schedule (``core.faults``) injects sensor
faults at given times; a race control schedule (``core.race_control``) says which speed cap
is in force (``speed_cap``), and for each neutralisation the run records what the car did
under it (``NeutralisationRecord``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lap_planner.core.faults import FaultSchedule
from lap_planner.core.models.battery import RaceEnergy
from lap_planner.core.models.motor import wheel_ratio
from lap_planner.core.params import NODE_NAMES, Config
from lap_planner.core.plant import Plant, PlantState
from lap_planner.core.race_control import RaceControlSchedule, SpeedCap
from lap_planner.core.signals import (BatteryReading, Command, NodeTemperature, TrackPosition,
                                      default_ratio)
from lap_planner.core.track import Track


@dataclass(frozen=True)
class Lap:
    """A completed lap: time [s], peak node temperatures [degC], energy used [J]."""

    number: int
    lap_time_s: float
    max_temperature_degC: dict
    energy_used_J: float


@dataclass
class NeutralisationRecord:
    """What the plant did under one neutralisation: from ``at_s`` to ``until_s`` at
    ``cap_mps``; ``settle_s`` after its start the car was first at or under the cap where it
    applies (None: never), and from then on its speed limiter held it there; the highest
    speed where the cap applied after that [m/s]; the node temperatures at its start and end
    [degC] and the battery's energy [J]."""

    at_s: float
    until_s: float
    cap_mps: float
    settle_s: float | None
    max_speed_mps: float
    start_temperature_degC: list
    end_temperature_degC: list
    start_energy_J: float
    end_energy_J: float


@dataclass
class Outputs:
    """Sensor samples due after a step."""

    position: TrackPosition | None = None
    battery: BatteryReading | None = None
    temperatures: list = field(default_factory=list)
    clock: bool = False


class _Schedule:
    """Samples at ``rate`` [Hz] on a time axis advanced in steps (no drift)."""

    def __init__(self, rate_hz: float):
        self.period = 1.0 / rate_hz
        self.next = 0.0

    def due(self, t: float) -> bool:
        if t + 1e-9 >= self.next:
            self.next += self.period * max(1, math.floor((t + 1e-9 - self.next) / self.period) + 1)
            return True
        return False


class Simulation:
    def __init__(self, cfg: Config, track: Track, faults: FaultSchedule | None = None,
                 race_control: RaceControlSchedule | None = None):
        self.cfg, self.track = cfg, track
        self.faults = faults or FaultSchedule()
        self.race_control = race_control or RaceControlSchedule()
        self.neutralisations: dict[int, NeutralisationRecord] = {}
        sim = cfg.simulator
        self.plant = Plant(cfg)
        self.v_max = track.v_max_mps(cfg.vehicle, cfg.mass_kg)
        self.state = PlantState(t_s=0.0, s_m=0.0,
                                v_mps=min(sim.start_speed_mps, self.v_max_at(0.0)),
                                theta_degC=np.full(6, cfg.plant.thermal.coolant_temperature_degC
                                                   + sim.start_temperature_rise_K),
                                energy_J=RaceEnergy.of(cfg).capacity_J)
        self.rng = np.random.default_rng(sim.noise_seed)
        self.schedules = {"clock": _Schedule(sim.clock_rate_hz),
                          "position": _Schedule(sim.position_rate_hz),
                          "battery": _Schedule(sim.battery_rate_hz),
                          "temperature": _Schedule(sim.temperature_rate_hz)}
        self.laps: list[Lap] = []
        self._lap_start_t = 0.0
        self._lap_start_energy_J = self.state.energy_J
        self.energy = RaceEnergy.of(cfg)
        self.energy_min_J = self.state.energy_J      # the least the battery has held
        self._lap_max = self.state.theta_degC.copy()
        self.plant_max_degC = self.state.theta_degC.copy()   # over the whole run
        self.gamma = None
        self.fallback_steps = 0
        self.fallback_starts_s: list[float] = []     # when the safe driver took over
        self._last_fallback_t = -1.0
        self.last_power_W = 0.0
        self.brake_J = self.brake_driving_J = 0.0  # mechanical brakes' work [J]
        bat = self.plant.battery
        self.nominal_voltage_V = float(bat.ocv_V(0.5 * bat.capacity_J))

    # -- geometry -------------------------------------------------------------------------------
    def v_max_at(self, s: float) -> float:
        return float(self.track.at(self.v_max, s))

    @property
    def lap_position_m(self) -> float:
        return self.state.s_m % self.track.length_m

    @property
    def completed_laps(self) -> int:
        return len(self.laps)

    # -- stepping -------------------------------------------------------------------------------
    def safe_command(self) -> tuple[float, float, float]:
        """(force [N], ratio, target speed [m/s]) of the safe driver."""
        sim, st = self.cfg.simulator, self.state
        gamma = self.gamma if self.gamma is not None else default_ratio(self.cfg)
        v_ref = sim.fallback_speed_fraction * self.v_max_at(st.s_m)
        ratio = float(wheel_ratio(self.cfg, gamma))
        torque = float(self.plant.motor.max_torque_Nm(np.array([ratio * st.v_mps]))[0])
        force = self.cfg.motor.count * sim.fallback_torque_fraction * torque * ratio
        return (force if st.v_mps < v_ref else 0.0), gamma, v_ref

    def step(self, command: Command | None) -> Outputs:
        """Advance one step under ``command`` (None: the safe driver)."""
        st, dt = self.state, self.cfg.simulator.step_s
        if command is None:
            force, gamma, v_ref = self.safe_command()
            if not self.fallback_steps or self._last_fallback_t < st.t_s - 1.5 * dt:
                self.fallback_starts_s.append(st.t_s)
            self._last_fallback_t = st.t_s
            self.fallback_steps += 1
        else:
            force, gamma, v_ref = command.F_m_N, command.gamma, command.v_mps
            self.gamma = gamma
        s_before, t_before = st.s_m, st.t_s
        cap = self.speed_cap()
        if cap is not None and cap.covers(self.lap_position_m):   # the driver obeys race
            v_ref = min(v_ref, cap.cap_mps)                         # control: brakes to the
            if st.v_mps > cap.cap_mps:                              # cap, no drive above it
                force = min(force, 0.0)
        v_max_at, cap = self.v_max_at, self._engaged_cap()
        if cap is not None:          # the car's speed limiter, once down to race control's cap
            v_max_at = lambda s: min(self.v_max_at(s), float(cap.on(s % self.track.length_m)))  # noqa: E731
        out = self.plant.step(st, force, gamma, v_ref, v_max_at,
                              float(self.track.at(self.track.grade_rad, st.s_m)), dt)
        self.last_power_W = out.P_b_W
        self.brake_J += out.brake_W * dt          # where the energy goes: the brakes, and
        self.brake_driving_J += out.drive_into_brakes_W * dt     # the drive they took
        self._lap_max = np.maximum(self._lap_max, st.theta_degC)
        self.plant_max_degC = np.maximum(self.plant_max_degC, st.theta_degC)
        self._record_neutralisations()
        self.energy_min_J = min(self.energy_min_J, st.energy_J)
        length = self.track.length_m
        if math.floor(st.s_m / length) > math.floor(s_before / length):
            frac = (math.floor(st.s_m / length) * length - s_before) / max(st.s_m - s_before, 1e-9)
            t_line = t_before + frac * dt
            used = self._lap_start_energy_J - st.energy_J
            self.laps.append(Lap(number=len(self.laps) + 1, lap_time_s=t_line - self._lap_start_t,
                                 max_temperature_degC={n: float(x) for n, x in
                                                       zip(NODE_NAMES, self._lap_max)},
                                 energy_used_J=float(used)))
            self._lap_start_t = t_line
            self._lap_max = st.theta_degC.copy()
            if self.energy.refilled_at_line:
                st.energy_J = self.cfg.battery.energy_budget_J   # the next lap's allocation
            self._lap_start_energy_J = st.energy_J
        return self.sample()

    def speed_cap(self) -> SpeedCap | None:
        """Race control's cap in force now (None: none)."""
        return self.race_control.cap_at(self.state.t_s)

    def _engaged_cap(self) -> SpeedCap | None:
        """The cap the car's limiter holds (once the car has come down to it)."""
        for i, n in enumerate(self.race_control.neutralisations):
            rec = self.neutralisations.get(i)
            if n.at_s <= self.state.t_s < n.until_s and rec is not None \
                    and rec.settle_s is not None:
                return n.cap
        return None

    def _record_neutralisations(self) -> None:
        st = self.state
        for i, n in enumerate(self.race_control.neutralisations):
            if not n.at_s <= st.t_s < n.until_s:
                continue
            rec = self.neutralisations.get(i)
            if rec is None:
                rec = self.neutralisations[i] = NeutralisationRecord(
                    at_s=n.at_s, until_s=n.until_s, cap_mps=n.cap.cap_mps, settle_s=None,
                    max_speed_mps=0.0, start_temperature_degC=st.theta_degC.tolist(),
                    end_temperature_degC=[], start_energy_J=float(st.energy_J),
                    end_energy_J=float(st.energy_J))
            inside = bool(n.cap.covers(self.lap_position_m))
            if rec.settle_s is None and inside and st.v_mps <= n.cap.cap_mps:
                rec.settle_s = st.t_s - n.at_s
            if rec.settle_s is not None and inside:
                rec.max_speed_mps = max(rec.max_speed_mps, float(st.v_mps))
            rec.end_temperature_degC = st.theta_degC.tolist()
            rec.end_energy_J = float(st.energy_J)

    # -- sensors --------------------------------------------------------------------------------
    def sample(self) -> Outputs:
        sim, st, t = self.cfg.simulator, self.state, self.state.t_s
        out = Outputs(clock=self.schedules["clock"].due(t))
        if self.schedules["position"].due(t):
            s = self.lap_position_m + sim.position_noise_m * self.rng.standard_normal()
            jump = self.faults.active("position_jump", t)
            if jump is not None:
                s -= jump.jump_m
            v = max(0.0, st.v_mps + sim.speed_noise_mps * self.rng.standard_normal())
            out.position = TrackPosition(stamp_s=t, s_m=float(s % self.track.length_m),
                                         v_mps=float(v), variance_m2=sim.position_noise_m ** 2)
        if self.schedules["battery"].due(t) and not self.faults.active("battery_stale", t):
            out.battery = self.battery_reading()
        if self.schedules["temperature"].due(t):
            nan_pm = self.faults.active("nan_temperature", t) is not None
            for i, node in enumerate(NODE_NAMES):
                value = st.theta_degC[i] + sim.temperature_noise_degC * self.rng.standard_normal()
                if nan_pm and node == "pm":
                    value = math.nan
                out.temperatures.append(NodeTemperature(
                    stamp_s=t, node=node, degC=float(value),
                    variance_degC2=sim.temperature_noise_degC ** 2))
        return out

    def battery_reading(self) -> BatteryReading:
        bat, st = self.plant.battery, self.state
        current = float(bat.current_A(self.last_power_W, st.energy_J))
        resistance = self.cfg.plant.battery.internal_resistance_Ohm
        voltage = float(bat.ocv_V(st.energy_J)) - resistance * current
        return BatteryReading(stamp_s=st.t_s, energy_J=float(st.energy_J), voltage_V=voltage,
                              current_A=current)

"""What the nodes exchange, as plain core types (``ros.convert`` maps them to ROS messages):
sensor readings, the planner's measured state, plans, setpoints and status.

Stamps are ROS time in seconds (simulated time when ``use_sim_time`` is on). Units are SI,
temperatures in degC. Nothing here needs the optimiser: the simulator, the recorder and the
message conversions import only numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lap_planner.core.models.motor import wheel_ratio
from lap_planner.core.models.transmission import transmission
from lap_planner.core.params import Config
from lap_planner.core.track import periodic_interp


@dataclass(frozen=True)
class TrackPosition:
    """Distance along the centreline from the start line [m], in [0, lap length), and the
    speed along it [m/s]; ``variance_m2`` of the position (0 = unknown)."""

    stamp_s: float
    s_m: float
    v_mps: float
    variance_m2: float = 0.0


@dataclass(frozen=True)
class BatteryReading:
    """Battery energy left of this lap's allocation [J] (thesis E_b), terminal voltage [V]
    and current [A, positive when discharging]."""

    stamp_s: float
    energy_J: float
    voltage_V: float
    current_A: float


@dataclass(frozen=True)
class NodeTemperature:
    """One motor node's temperature [degC] (``node`` in NODE_NAMES); ``variance_degC2``
    of the sensor (0 = unknown)."""

    stamp_s: float
    node: str
    degC: float
    variance_degC2: float = 0.0


LEVELS = ("ok", "warn", "error", "stale")


@dataclass(frozen=True)
class Status:
    """A node's health: ``level`` in LEVELS, a one-line ``message``, and named values."""

    stamp_s: float
    name: str
    level: str
    message: str
    values: dict = field(default_factory=dict)


@dataclass(frozen=True)
class VehicleState:
    """What the planner measured: lap position [m] in [0, L), speed [m/s], node temperatures
    [degC] (6,) in NODE_NAMES order, battery energy left of this lap's allocation [J]."""

    s_m: float
    v_mps: float
    theta_degC: np.ndarray
    energy_J: float
    loss_scale: tuple | None = None     # the estimator's per-node loss scales, if any
    margin_degC: tuple | None = None    # the thermal margins to plan with, if not the config's


@dataclass(frozen=True)
class Plan:
    """A plan over a stretch of the lap starting at ``start_m``; arrays over its M nodes:
    distance from the start ``d_m`` (M,), predicted time ``t_s``, speed, motor force at the
    wheels (all motors) ``F_m_N``, ratio ``gamma``, battery energy ``E_b_J`` (M,) and node
    temperatures ``theta_degC`` (6, M). ``closed``: a one-lap plan, periodic in s."""

    start_m: float
    lap_length_m: float
    d_m: np.ndarray
    t_s: np.ndarray
    v_mps: np.ndarray
    F_m_N: np.ndarray
    gamma: np.ndarray
    E_b_J: np.ndarray
    theta_degC: np.ndarray
    closed: bool
    source: str                     # "reference" or "replan"
    solve_time_s: float = 0.0
    iterations: int = 0
    status: str = "optimal"
    dv_inf_mps: float | None = None
    lap_time_s: float = 0.0         # predicted time over the whole horizon
    E_end_J: float = 0.0            # battery energy after the last node
    design_ratio: float = 0.0       # gamma_1 (FGT) or gamma_max (CVT) of the plan
    # what the replan's bounds are worth over its horizon (Problem 3's duals, vbar held):
    # one more MJ in the battery now [s/MJ], one more K of each node's limit [s/K] (6,)
    energy_s_per_MJ: float | None = None
    limit_s_per_K: tuple | None = None

    @property
    def s_m(self) -> np.ndarray:
        """Lap position of each node [m], in [0, L)."""
        return (self.start_m + self.d_m) % self.lap_length_m

    @property
    def periodic(self) -> bool:
        """The reference lap repeats (its end is its start again). Every other plan starts at
        the node ahead of the state it was made from, so the car is often still behind that
        start when the plan arrives (on a 30 m grid at 15 m/s, for two seconds): there it
        reads the start, planned from its own state, never the plan's end one lap on (race
        speed braking into the next corner, which held a crawling car crawling)."""
        return self.source == "reference"

    def _distance(self, s_m) -> np.ndarray:
        d = np.mod(np.asarray(s_m, dtype=float) - self.start_m, self.lap_length_m)
        if not self.periodic:   # behind the start: the start, not the plan's end a lap on
            behind = self.d_m[-1] if self.closed else 0.5 * (self.lap_length_m + self.d_m[-1])
            d = np.where(d > behind, 0.0, d)
        return d

    def _interp(self, values: np.ndarray, d: np.ndarray) -> np.ndarray:
        if self.closed:                 # node M is node 0 again, one lap on
            return periodic_interp(self.d_m, self.lap_length_m, values, d)
        return np.interp(d, self.d_m, values)

    def sample(self, s_m) -> dict[str, np.ndarray]:
        """The plan at lap position(s) ``s_m`` [m]: v_mps, F_m_N, gamma, E_b_J, theta_degC
        ((6,) + shape of s)."""
        d = self._distance(s_m)
        out = {k: self._interp(getattr(self, k), d) for k in ("v_mps", "F_m_N", "gamma",
                                                             "E_b_J")}
        out["theta_degC"] = np.array([self._interp(row, d) for row in self.theta_degC])
        return out


@dataclass(frozen=True)
class Command:
    """One setpoint: motor force at the wheels of all motors [N], torque per motor [N*m],
    transmission ratio, target speed [m/s], target motor speed [rad/s], at lap position s."""

    s_m: float
    F_m_N: float
    torque_Nm: float
    gamma: float
    v_mps: float
    omega_m_radps: float


def command_at(cfg: Config, plan: Plan, s_m: float) -> Command:
    """The setpoint of ``plan`` at lap position ``s_m``."""
    p = plan.sample(s_m)
    gamma = float(p["gamma"])
    ratio = float(wheel_ratio(cfg, gamma))              # omega_m / v [rad/m]
    force = float(p["F_m_N"])
    return Command(s_m=float(s_m), F_m_N=force, torque_Nm=force / (cfg.motor.count * ratio),
                   gamma=gamma, v_mps=float(p["v_mps"]), omega_m_radps=ratio * float(p["v_mps"]))


def safe_command(cfg: Config, v_max_mps: float, s_m: float, gamma: float) -> Command:
    """Before any plan exists: no motor force, a target speed of ``safe_speed_fraction`` of
    v_max (the vehicle's speed loop brakes to it), the given ratio."""
    v = cfg.planner.safe_speed_fraction * v_max_mps
    ratio = float(wheel_ratio(cfg, gamma))
    return Command(s_m=float(s_m), F_m_N=0.0, torque_Nm=0.0, gamma=gamma, v_mps=v,
                   omega_m_radps=ratio * v)


def default_ratio(cfg: Config) -> float:
    """The ratio to hold before a plan exists (see ``Transmission.default_ratio``)."""
    return transmission(cfg).default_ratio(cfg)

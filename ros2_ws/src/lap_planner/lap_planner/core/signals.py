"""What the nodes exchange, as plain core types (``ros.convert`` maps them to ROS messages):
sensor readings, the planner's measured state, plans, setpoints and status.

Stamps are ROS time in seconds (simulated time when ``use_sim_time`` is on). Units are SI,
temperatures in degC. Nothing here needs the optimiser: the simulator, the recorder and the
message conversions import only numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from lap_planner.core.models.motor import wheel_ratio
from lap_planner.core.models.transmission import transmission
from lap_planner.core.params import Config
from lap_planner.core.race_control import SpeedCap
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
    lap: int = 0                        # laps completed since the planner started
    speed_cap: SpeedCap | None = None   # race control's neutralisation in force, if any
    energy_scale: float = 1.0           # the car draws this many times what plans predict


@dataclass(frozen=True)
class Sensitivities:
    """What a bound of a problem is worth, from the duals of its constraints at the optimum
    (``core.ocp``, ``core.nlp``; first order, the other bounds and, in Problem 3, vbar held):
    the lap time's derivative [s per unit of the bound]. A plan carries its own (a replan's
    over its horizon), and the plan message with it. The objective's tie-break prices
    (``solver.energy_weight_s_per_MJ``, ``loss_weight_s_per_MJ``, 1e-3 s/MJ) are in it too,
    below 1e-3 s/MJ."""

    energy_s_per_MJ: float                 # d lap time / d energy budget (<= 0; 0: not binding)
    limit_s_per_K: np.ndarray              # d lap time / d node limit (6,) (<= 0)
    # per node, per metre of its cell (N,): d lap time / d the motors' power limit there
    # [s/kW per m] and / d v_max(s) there [s per m/s per m] (<= 0)
    power_s_per_kWm: np.ndarray | None = None
    vmax_s_per_mpsm: np.ndarray | None = None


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
    # what the plan's bounds are worth over its horizon (Problem 3's duals, vbar held):
    # one more MJ in the battery now, one more K of each node's limit, and per node (M,) the
    # motors' power limit and v_max there, per metre of its cell; None: not priced
    prices: Sensitivities | None = None
    speed_cap: SpeedCap | None = None   # race control's cap the plan keeps (its state's)
    # the car's draw per unit of the model's it was planned with (``energy_scale`` of its
    # state, a race on one budget): E_b_J is the battery's, the model's drop times this
    energy_scale: float = 1.0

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

    def _behind(self) -> float:
        """Distances from the start beyond this are behind it (not the plan's end a lap on)."""
        return self.d_m[-1] if self.closed else 0.5 * (self.lap_length_m + self.d_m[-1])

    def _distance(self, s_m) -> np.ndarray:
        d = np.mod(np.asarray(s_m, dtype=float) - self.start_m, self.lap_length_m)
        if not self.periodic:   # behind the start: the start, not the plan's end a lap on
            d = np.where(d > self._behind(), 0.0, d)
        return d

    def covers(self, s_m: float) -> bool:
        """Whether lap position ``s_m`` is on the plan (not behind its start)."""
        d = float(np.mod(float(s_m) - self.start_m, self.lap_length_m))
        return self.periodic or d <= self._behind()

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
class PeriodicTargets:
    """What a replan's horizon ends on (``core.receding``) by the long-run rule: the
    reference lap, the same every lap (``lap`` is ignored)."""

    reference: Plan

    def sample(self, lap: int, s_m: float) -> dict[str, np.ndarray]:
        return self.reference.sample(s_m)

    def E_end_J(self, lap: int) -> float:
        return self.reference.E_end_J

    def end_temperature_degC(self, end_lap: int, end: dict, start: dict, theta_now,
                             sustainable) -> np.ndarray:
        """The temperatures a horizon may end with: the reference's there (6,),
        ``sustainable`` (``end``'s own)."""
        return np.asarray(sustainable, dtype=float)


@dataclass(frozen=True)
class StintTargets:
    """What a stint plan asks of each lap (race strategy issue, item 4): for lap ``lap``
    (laps completed since the start, from ``first_lap`` on) at lap position s, the planned
    node temperatures, the energy left of the lap's allocation and the speed; past the
    plan's last lap, the stint is over: the limits, an empty battery.

    Arrays per lap over the lap's grid ``s_m`` (n,) and its end: ``theta_degC`` (laps, 6,
    n+1), ``E_b_J`` (laps, n+1), ``v_mps`` (laps, n+1); ``lap_times_s`` and ``energy_J``
    (laps,) the plan's; ``limits_degC`` (6,) the planning limits; ``binds`` (laps, 6)
    whether the plan takes the node to its limit in that lap or a later one; ``solve_time_s``
    its solve.
    """

    first_lap: int
    lap_length_m: float
    s_m: np.ndarray
    theta_degC: np.ndarray
    E_b_J: np.ndarray
    v_mps: np.ndarray
    lap_times_s: tuple
    energy_J: tuple
    limits_degC: np.ndarray
    binds: np.ndarray
    solve_time_s: float = 0.0

    @property
    def laps(self) -> int:
        return len(self.lap_times_s)

    def is_last(self, lap: int) -> bool:
        """Whether lap ``lap`` (laps completed before it) is the plan's last, to the flag."""
        return lap - self.first_lap == self.laps - 1

    def sample(self, lap: int, s_m: float) -> dict[str, np.ndarray]:
        k = lap - self.first_lap
        if k >= self.laps:                          # after the flag: nothing to keep
            return {"theta_degC": self.limits_degC.copy(), "E_b_J": np.float64(0.0),
                    "v_mps": np.float64(self.v_mps[-1, -1])}
        k = max(k, 0)
        grid = np.append(self.s_m, self.lap_length_m)
        d = min(max(float(s_m), 0.0), self.lap_length_m)
        return {"theta_degC": np.array([np.interp(d, grid, row) for row in self.theta_degC[k]]),
                "E_b_J": np.float64(np.interp(d, grid, self.E_b_J[k])),
                "v_mps": np.float64(np.interp(d, grid, self.v_mps[k]))}

    def E_end_J(self, lap: int) -> float:
        k = lap - self.first_lap
        return 0.0 if k >= self.laps else float(self.E_b_J[max(k, 0), -1])

    def end_temperature_degC(self, end_lap: int, end: dict, start: dict, theta_now,
                             sustainable) -> np.ndarray:
        """The temperatures a horizon ending in lap ``end_lap`` may end with (6,): never
        less than ``sustainable`` (the long run's there: the rule without a stint, from
        which the car can lap for ever), and for a node the plan takes to its limit from
        that lap on, the plan's there if hotter, raised by as much as the car is hotter
        than the plan now (the next line's re-solve plans from where the car is). A node
        the plan never takes to its limit again keeps the long run's bound: left free, heat
        would be worth nothing to a replan, which then brakes with the motor wherever the
        speed is pinned, and the car, between the plan's nodes, brakes early (measured: 1.4
        s a lap slower on the short track)."""
        k = end_lap - self.first_lap
        base = np.asarray(sustainable, dtype=float)
        if k >= self.laps:
            return base
        ahead = np.maximum(np.asarray(theta_now, dtype=float) - start["theta_degC"], 0.0)
        held = np.minimum(end["theta_degC"] + ahead, self.limits_degC)
        return np.where(self.binds[max(k, 0)], np.maximum(held, base), base)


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

    def with_force(self, force_N: float) -> Command:
        """The command with another force, its torque in proportion (the same ratio)."""
        k = force_N / self.F_m_N if self.F_m_N else 1.0
        return replace(self, F_m_N=force_N, torque_Nm=self.torque_Nm * k)

    def with_speed(self, v_mps: float) -> Command:
        """The command with another target speed, its motor speed in proportion."""
        k = v_mps / self.v_mps if self.v_mps > 0 else 0.0
        return replace(self, v_mps=v_mps, omega_m_radps=self.omega_m_radps * k)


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

"""to_msg / from_msg between lap_planner core types (``core.signals``) and standard ROS 2
messages.

The only code of the workspace that knows message field names (``lap_msgs_py`` holds the
topic names, QoS profiles and schemas, and depends on nothing of ours). Conventions (also in the
README's topic table):

- Track position, ``nav_msgs/Odometry``: ``header.frame_id = "track"``, a frame whose x axis
  runs along the centreline from the start line; ``pose.pose.position.x`` = s [m] in
  [0, lap length), ``twist.twist.linear.x`` = speed along the track [m/s]; position variance
  in ``pose.covariance[0]`` [m^2]; ``child_frame_id = "base_link"``.
- Battery, ``sensor_msgs/BatteryState``: ``voltage`` terminal [V], ``current`` [A, negative
  when discharging, as the message defines], ``percentage`` = energy left of this lap's
  allocation / the allocation (``battery.energy_budget_J``), ``charge`` and ``capacity``
  [Ah] the same two energies at the pack's nominal voltage; ``temperature`` NaN (not
  measured, the message's own convention).
- Motor node temperature, ``sensor_msgs/Temperature``: one topic per node,
  ``header.frame_id = "motor/<node>"``, ``temperature`` [degC], ``variance`` [degC^2].
- Setpoint, ``sensor_msgs/JointState`` with three joints: ``motor`` (velocity = target motor
  speed [rad/s], effort = torque per motor [N*m]), ``transmission`` (position = ratio
  gamma), ``vehicle`` (position = s where it was taken [m], velocity = target speed [m/s],
  effort = motor force at the wheels of all motors [N]); unused entries are 0.
- Plan, ``trajectory_msgs/JointTrajectory``: ``joint_names`` are the quantities with their
  units (``PLAN_FIELDS``), each point's ``positions`` their values at one grid node and
  ``time_from_start`` the predicted time; ``header.stamp`` the time of the measured state it
  was planned from. After the trajectory come its prices (``PRICE_FIELDS``): per node what
  the motors' power limit and v_max there are worth per metre, then what the horizon's
  energy and each node's limit are worth, the same at every point; NaN where unpriced. A
  plan of a log from before the prices (the trajectory's joints only) is read too.
- Status, ``diagnostic_msgs/DiagnosticArray`` with one ``DiagnosticStatus`` per message
  (``hardware_id = "lap_planner"``), values as strings.
- Race control's speed cap, ``geometry_msgs/Vector3Stamped``: ``header.frame_id = "track"``,
  ``vector.x`` = the cap [m/s] (0: no neutralisation), ``vector.y`` and ``vector.z`` = where
  along the lap it starts and ends [m] (``inf``: at the line).
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3, Vector3Stamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import BatteryState, JointState, Temperature
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from lap_planner.core.params import NODE_NAMES
from lap_planner.core.race_control import SpeedCap
from lap_planner.core.signals import (LEVELS, BatteryReading, Command, NodeTemperature, Plan,
                                      Sensitivities, Status, TrackPosition)

TRACK_FRAME = "track"
SETPOINT_JOINTS = ("motor", "transmission", "vehicle")
TRAJECTORY_FIELDS = ("s_m", "v_mps", "F_m_N", "gamma", "E_b_J", "T_sf_degC", "T_rt_degC",
                     "T_pm_degC", "T_st_degC", "T_wd_degC", "T_ew_degC")
# the plan's prices: per node, and the horizon's own (the same at every point); NaN: unpriced
PRICE_FIELDS = ("dtdP_s_per_kWm", "dtdvmax_s_per_mpsm", "energy_s_per_MJ") \
    + tuple(f"limit_s_per_K_{n}" for n in NODE_NAMES)
PLAN_FIELDS = TRAJECTORY_FIELDS + PRICE_FIELDS
_PER_NODE = PRICE_FIELDS.index("energy_s_per_MJ")       # the per-node prices come first
_LEVEL_BYTES = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN,
                "error": DiagnosticStatus.ERROR, "stale": DiagnosticStatus.STALE}


# -- time -----------------------------------------------------------------------------------

def to_time(stamp_s: float) -> Time:
    ns = int(round(stamp_s * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def from_time(t) -> float:
    return t.sec + t.nanosec * 1e-9


def header(stamp_s: float, frame_id: str = "") -> Header:
    return Header(stamp=to_time(stamp_s), frame_id=frame_id)


def stamp_of(msg) -> float:
    """The stamp [s] of any message with a header (or a Clock)."""
    if hasattr(msg, "clock"):
        return from_time(msg.clock)
    return from_time(msg.header.stamp)


def clock_to_msg(stamp_s: float) -> Clock:
    return Clock(clock=to_time(stamp_s))


def clock_from_msg(msg) -> float:
    return from_time(msg.clock)


# -- track position -------------------------------------------------------------------------

def track_position_to_msg(p: TrackPosition) -> Odometry:
    msg = Odometry(header=header(p.stamp_s, TRACK_FRAME), child_frame_id="base_link")
    msg.pose.pose.position.x = float(p.s_m)
    msg.pose.pose.orientation.w = 1.0
    cov = [0.0] * 36
    cov[0] = float(p.variance_m2)
    msg.pose.covariance = cov
    msg.twist.twist.linear.x = float(p.v_mps)
    return msg


def track_position_from_msg(msg) -> TrackPosition:
    return TrackPosition(stamp_s=stamp_of(msg), s_m=float(msg.pose.pose.position.x),
                         v_mps=float(msg.twist.twist.linear.x),
                         variance_m2=float(msg.pose.covariance[0]))


# -- battery --------------------------------------------------------------------------------

def battery_to_msg(b: BatteryReading, allocation_J: float, nominal_voltage_V: float
                   ) -> BatteryState:
    to_ah = 1.0 / (3600.0 * nominal_voltage_V)
    return BatteryState(
        header=header(b.stamp_s, "battery"), voltage=float(b.voltage_V),
        current=-float(b.current_A), temperature=math.nan,
        charge=float(b.energy_J * to_ah), capacity=float(allocation_J * to_ah),
        design_capacity=float(allocation_J * to_ah),
        percentage=float(b.energy_J / allocation_J),
        power_supply_status=BatteryState.POWER_SUPPLY_STATUS_DISCHARGING,
        power_supply_health=BatteryState.POWER_SUPPLY_HEALTH_GOOD,
        power_supply_technology=BatteryState.POWER_SUPPLY_TECHNOLOGY_LION, present=True)


def battery_from_msg(msg, allocation_J: float) -> BatteryReading:
    return BatteryReading(stamp_s=stamp_of(msg), energy_J=float(msg.percentage) * allocation_J,
                          voltage_V=float(msg.voltage), current_A=-float(msg.current))


# -- race control ---------------------------------------------------------------------------

def speed_cap_to_msg(cap: SpeedCap | None, stamp_s: float) -> Vector3Stamped:
    c = cap or SpeedCap(0.0)
    return Vector3Stamped(header=header(stamp_s, "track"),
                          vector=Vector3(x=float(c.cap_mps), y=float(c.start_m),
                                         z=float(c.end_m)))


def speed_cap_from_msg(msg) -> SpeedCap | None:
    """The cap in force, None for none (a cap of 0); its values unchecked
    (``SpeedCap.problem``)."""
    v = msg.vector
    if float(v.x) == 0.0:
        return None
    return SpeedCap(cap_mps=float(v.x), start_m=float(v.y), end_m=float(v.z))


# -- temperatures ---------------------------------------------------------------------------

def temperature_to_msg(t: NodeTemperature) -> Temperature:
    return Temperature(header=header(t.stamp_s, f"motor/{t.node}"),
                       temperature=float(t.degC), variance=float(t.variance_degC2))


def temperature_from_msg(msg, node: str | None = None) -> NodeTemperature:
    """``node``: the motor node, known from the topic (a subscriber's frame names are its
    own); without it, taken from the frame ``motor/<node>``."""
    if node is None:
        frame = msg.header.frame_id
        node = frame.split("/", 1)[1] if frame.startswith("motor/") else frame
    return NodeTemperature(stamp_s=stamp_of(msg), node=node, degC=float(msg.temperature),
                           variance_degC2=float(msg.variance))


# -- setpoint -------------------------------------------------------------------------------

def setpoint_to_msg(c: Command, stamp_s: float) -> JointState:
    return JointState(
        header=header(stamp_s, TRACK_FRAME), name=list(SETPOINT_JOINTS),
        position=[0.0, float(c.gamma), float(c.s_m)],
        velocity=[float(c.omega_m_radps), 0.0, float(c.v_mps)],
        effort=[float(c.torque_Nm), 0.0, float(c.F_m_N)])


def setpoint_from_msg(msg) -> tuple[float, Command]:
    """(stamp [s], command); raises ValueError for a message of another layout."""
    if list(msg.name) != list(SETPOINT_JOINTS):
        raise ValueError(f"setpoint joints {list(msg.name)}, expected {list(SETPOINT_JOINTS)}")
    pos, vel, eff = msg.position, msg.velocity, msg.effort
    return stamp_of(msg), Command(s_m=float(pos[2]), F_m_N=float(eff[2]),
                                  torque_Nm=float(eff[0]), gamma=float(pos[1]),
                                  v_mps=float(vel[2]), omega_m_radps=float(vel[0]))


# -- plan -----------------------------------------------------------------------------------

def _price_rows(prices: Sensitivities | None, n: int) -> np.ndarray:
    """PRICE_FIELDS' rows (9, n) of a plan's prices, NaN where it has none."""
    rows = np.full((len(PRICE_FIELDS), n), np.nan)
    if prices is None:
        return rows
    if prices.power_s_per_kWm is not None:
        rows[0] = prices.power_s_per_kWm
    if prices.vmax_s_per_mpsm is not None:
        rows[1] = prices.vmax_s_per_mpsm
    rows[_PER_NODE] = prices.energy_s_per_MJ
    rows[_PER_NODE + 1:] = np.asarray(prices.limit_s_per_K, dtype=float)[:, None]
    return rows


def _prices(rows: np.ndarray) -> Sensitivities | None:
    """A plan's prices back from PRICE_FIELDS' rows (9, n) (None when unpriced)."""
    if not np.all(np.isfinite(rows[_PER_NODE:, 0])):
        return None
    power, vmax = (r.copy() if np.all(np.isfinite(r)) else None for r in rows[:_PER_NODE])
    return Sensitivities(energy_s_per_MJ=float(rows[_PER_NODE, 0]),
                         limit_s_per_K=rows[_PER_NODE + 1:, 0].copy(),
                         power_s_per_kWm=power, vmax_s_per_mpsm=vmax)


def plan_to_msg(plan: Plan, stamp_s: float) -> JointTrajectory:
    values = np.vstack([plan.s_m, plan.v_mps, plan.F_m_N, plan.gamma, plan.E_b_J,
                        plan.theta_degC, _price_rows(plan.prices, plan.d_m.size)]).T
    points = []
    for row, t in zip(values, plan.t_s):
        ns = int(round(float(t) * 1e9))
        points.append(JointTrajectoryPoint(
            positions=[float(x) for x in row],
            time_from_start=Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
    return JointTrajectory(header=header(stamp_s, TRACK_FRAME), joint_names=list(PLAN_FIELDS),
                           points=points)


def plan_from_msg(msg, lap_length_m: float) -> tuple[float, Plan]:
    """(stamp [s], plan) from a plan message; ``closed`` when it spans a whole lap (its
    last cell, to its start a lap on, no longer than its longest: the far cells of a replan
    are longer than its first ones)."""
    names = list(msg.joint_names)     # a log from before the prices has the trajectory only
    if names not in (list(PLAN_FIELDS), list(TRAJECTORY_FIELDS)) or not msg.points:
        raise ValueError("not a lap_planner plan (joint names or points)")
    if any(len(p.positions) != len(names) for p in msg.points):
        raise ValueError("not a lap_planner plan (a point's positions do not match its joints)")
    a = np.array([list(p.positions) for p in msg.points], dtype=float)
    prices = _prices(a[:, len(TRAJECTORY_FIELDS):].T) if len(names) > len(TRAJECTORY_FIELDS) \
        else None
    t = np.array([from_time(p.time_from_start) for p in msg.points])
    s = a[:, 0]
    d = np.mod(s - s[0], lap_length_m)
    d[0] = 0.0
    step = float(np.max(np.diff(d))) if len(d) > 1 else lap_length_m
    closed = 0.0 < lap_length_m - d[-1] <= step * (1 + 1e-6)
    return stamp_of(msg), Plan(start_m=float(s[0]), lap_length_m=lap_length_m, d_m=d, t_s=t,
                               v_mps=a[:, 1], F_m_N=a[:, 2], gamma=a[:, 3], E_b_J=a[:, 4],
                               theta_degC=a[:, 5:len(TRAJECTORY_FIELDS)].T,
                               closed=bool(closed), source="message", prices=prices,
                               lap_time_s=float(t[-1] + (t[-1] - t[-2] if len(t) > 1 else 0)))


# -- diagnostics ----------------------------------------------------------------------------

def status_to_msg(s: Status) -> DiagnosticArray:
    status = DiagnosticStatus(level=_LEVEL_BYTES[s.level], name=s.name, message=s.message,
                              hardware_id="lap_planner",
                              values=[KeyValue(key=str(k), value=str(v))
                                      for k, v in s.values.items()])
    return DiagnosticArray(header=header(s.stamp_s), status=[status])


def status_from_msg(msg) -> list[Status]:
    by_byte = {v: k for k, v in _LEVEL_BYTES.items()}
    out = []
    for st in msg.status:
        level = st.level if isinstance(st.level, bytes) else bytes([st.level])
        out.append(Status(stamp_s=stamp_of(msg), name=st.name, level=by_byte.get(level, "error"),
                          message=st.message, values={kv.key: kv.value for kv in st.values}))
    return out


assert set(_LEVEL_BYTES) == set(LEVELS)

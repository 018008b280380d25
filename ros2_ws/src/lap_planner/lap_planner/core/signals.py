"""What the nodes exchange, as plain core types (lap_msgs_py maps them to ROS messages).

Stamps are ROS time in seconds (simulated time when ``use_sim_time`` is on). Units are SI,
temperatures in degC. A setpoint is ``receding.Command``, a plan ``receding.Plan``.
"""

from __future__ import annotations

from dataclasses import dataclass, field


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

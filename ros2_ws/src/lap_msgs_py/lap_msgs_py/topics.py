"""Topic names, message types, nominal rates and QoS profiles of lap_planner.

Names are absolute, so remapping works as ROS integrators expect. ``TOPICS`` is the table the
README documents and the recorder records.
"""

from __future__ import annotations

from dataclasses import dataclass

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

NODE_NAMES = ("sf", "rt", "pm", "st", "wd", "ew")

SETPOINT = "/lap_planner/setpoint"
PLAN = "/lap_planner/plan"
TRACK_POSITION = "/vehicle/track_position"
BATTERY = "/vehicle/battery"
MOTOR_TEMPERATURE_PREFIX = "/vehicle/motor/temperature/"   # + sf, rt, pm, st, wd, ew
DIAGNOSTICS = "/diagnostics"
CLOCK = "/clock"
SPEED_CAP = "/race_control/speed_cap"


def temperature_topic(node: str) -> str:
    return MOTOR_TEMPERATURE_PREFIX + node


# Sensors and setpoints: reliable (loopback UDP loses nothing), a short queue
# (a late sample is worth less than a new one).
STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
# The plan: latched for late joiners (transient local, the last one kept).
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)


@dataclass(frozen=True)
class Topic:
    name: str
    type: str          # ROS interface name, pkg/msg/Type
    rate: str          # nominal rate, with the parameter that sets it
    unit: str
    qos: QoSProfile
    qos_doc: str


TOPICS: tuple[Topic, ...] = (
    Topic(SETPOINT, "sensor_msgs/msg/JointState", "planner.setpoint_rate_hz (50 Hz)",
          "N*m, rad/s, ratio, m, m/s, N (see conversions)", STREAM, "reliable, volatile, 10"),
    Topic(PLAN, "trajectory_msgs/msg/JointTrajectory", "after every replan",
          "names carry the unit", LATCHED, "reliable, transient local, 1"),
    Topic(DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray",
          "planner.diagnostics_rate_hz (2 Hz) and after every replan", "-", STREAM,
          "reliable, volatile, 10"),
    Topic(TRACK_POSITION, "nav_msgs/msg/Odometry", "simulator.position_rate_hz (50 Hz)",
          "m, m/s", STREAM, "reliable, volatile, 10"),
    Topic(BATTERY, "sensor_msgs/msg/BatteryState", "simulator.battery_rate_hz (10 Hz)",
          "V, A, fraction", STREAM, "reliable, volatile, 10"),
    *(Topic(temperature_topic(n), "sensor_msgs/msg/Temperature",
            "simulator.temperature_rate_hz (10 Hz)", "degC", STREAM, "reliable, volatile, 10")
      for n in NODE_NAMES),
    Topic(CLOCK, "rosgraph_msgs/msg/Clock", "simulator.clock_rate_hz (100 Hz, simulated)",
          "s", CLOCK_QOS, "reliable, volatile, 10"),
    Topic(SPEED_CAP, "geometry_msgs/msg/Vector3Stamped", "at the start and at every change",
          "m/s, m", LATCHED, "reliable, transient local, 1"),
)

BY_NAME = {t.name: t for t in TOPICS}

# A volatile publisher keeps more history than its readers do: a reliable reader that stalls
# for a moment (the recorder on a busy machine) is sent again what it has not acknowledged,
# where a writer history of 10 would drop it. 100 is two seconds at 50 Hz. A latched topic
# keeps depth 1: a late joiner gets the last plan only.
PUBLISHER_DEPTH = 100


def with_depth(qos: QoSProfile, depth: int) -> QoSProfile:
    """``qos`` with a history of at least ``depth`` (same reliability and durability)."""
    return QoSProfile(history=qos.history, depth=max(qos.depth, depth),
                      reliability=qos.reliability, durability=qos.durability)


def publisher_qos(qos: QoSProfile) -> QoSProfile:
    """What a publisher of a topic with reader QoS ``qos`` is created with."""
    if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL:
        return qos
    return with_depth(qos, PUBLISHER_DEPTH)


STREAM_PUBLISHER = publisher_qos(STREAM)
CLOCK_PUBLISHER = publisher_qos(CLOCK_QOS)

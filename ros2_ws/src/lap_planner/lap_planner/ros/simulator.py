"""The ``simulator`` node: the reference plant in time, the source of /clock.

Publishes /clock (rosgraph_msgs/Clock), /vehicle/track_position (nav_msgs/Odometry),
/vehicle/battery (sensor_msgs/BatteryState) and /vehicle/motor/temperature/<node>
(sensor_msgs/Temperature) at the ``simulator.*_rate_hz`` rates in simulated time; applies the
latest /lap_planner/setpoint (sensor_msgs/JointState). Pacing: ``simulator.real_time_factor``
(1 = real time, 5 = five times faster, 0 = as fast as possible); ``simulator.lockstep`` waits
at every setpoint period for the planner's setpoint of that instant (deterministic for a
given setpoint sequence; a missing one after 2 s of wall time is replaced by the safe
driver). Stops by itself after ``simulator.laps`` laps (0: runs until SIGINT/SIGTERM).
Parameters of this node only: ``summary_file`` (a JSON file with the plant's laps, written
at exit); ``fault_schedule`` (a YAML fault schedule, ``core.faults``; empty: none);
``race_control_schedule`` (a YAML schedule of neutralisations, ``core.race_control``: the cap
in force is published on /race_control/speed_cap (geometry_msgs/Vector3Stamped, latched) at
the start and at every change; empty: none, the topic says so once);
``wait_for_plan_s`` (hold the clock at 0 until the planner has published a plan, at most
this long) and ``min_subscribers`` (... and until each sensor topic has that many
subscribers, e.g. planner and recorder, and in lockstep until the setpoint topic has a
publisher, at most ``wait_for_subscribers_s``): nothing is lost to discovery.
The physics is ``core.simulation``; this file moves messages.
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import rclpy
from rclpy.node import Node
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import BatteryState, JointState, Temperature
from trajectory_msgs.msg import JointTrajectory

from lap_msgs_py import topics
from lap_planner.core.faults import FaultSchedule, load_faults
from lap_planner.core.params import NODE_NAMES
from lap_planner.core.race_control import RaceControlSchedule, load_race_control
from lap_planner.core.simulation import Simulation
from lap_planner.core.track import load_track
from lap_planner.ros import common, convert

LOCKSTEP_WAIT_S = 2.0
MAX_LAG_S = 0.02          # wall time the simulation may fall behind its pace before it slows


class SimulatorNode(Node):
    def __init__(self):
        super().__init__("simulator")
        common.declare_config(self)
        self.summary_file = common.node_parameter(self, "summary_file", "", "a path (or empty)")
        faults = common.node_parameter(self, "fault_schedule", "", "a path (or empty)")
        control = common.node_parameter(self, "race_control_schedule", "", "a path (or empty)")
        self.wait_for_plan_s = common.node_parameter(self, "wait_for_plan_s", 0.0, "a number "
                                                     "of seconds in [0, 3600]",
                                                     lambda v: 0 <= v <= 3600)
        self.subscribers = common.SubscriberGate(self)
        self.cfg = common.config_from_parameters(self)
        c = self.cfg
        track = load_track(c.track.name, c.track.ds_m, c.track.curvature_smoothing_m)
        self.sim = Simulation(c, track, load_faults(faults) if faults else FaultSchedule(),
                              load_race_control(control, c.vehicle.top_speed_mps)
                              if control else RaceControlSchedule())
        self.lock = threading.Lock()
        self.setpoint = None              # (received at sim time, Command, stamp)
        self.got_setpoint = threading.Condition(self.lock)
        out = topics.STREAM_PUBLISHER
        self.clock_pub = self.create_publisher(Clock, topics.CLOCK, topics.CLOCK_PUBLISHER)
        self.position_pub = self.create_publisher(Odometry, topics.TRACK_POSITION, out)
        self.battery_pub = self.create_publisher(BatteryState, topics.BATTERY, out)
        self.temperature_pubs = {n: self.create_publisher(Temperature, topics.temperature_topic(n),
                                                          out) for n in NODE_NAMES}
        self.speed_cap_pub = self.create_publisher(Vector3Stamped, topics.SPEED_CAP,
                                                   topics.LATCHED)
        self.speed_cap = self.sim.speed_cap()
        self.setpoint_sub = self.create_subscription(JointState, topics.SETPOINT,
                                                     self._on_setpoint, topics.STREAM)
        self.plan_seen = threading.Event()
        # raw: only "a plan exists" matters here, decoding a long plan would stall setpoints
        self.create_subscription(JointTrajectory, topics.PLAN, self._on_plan, topics.LATCHED,
                                 raw=True)
        self.invalid_setpoints = 0
        self.lockstep_timeouts = 0        # lockstep periods that went on without a setpoint
        self.lagged_s = 0.0
        self.get_logger().info(
            f"simulator: {track.name} {track.length_m:.0f} m, step {c.simulator.step_s:g} s, "
            f"real-time factor {c.simulator.real_time_factor:g}"
            + (", lockstep" if c.simulator.lockstep else ""))

    def _on_plan(self, msg) -> None:
        self.plan_seen.set()

    def wait_to_start(self, stop) -> None:
        """Hold the clock at 0 until the planner has published a plan (at most
        ``wait_for_plan_s`` of wall time; 0: do not wait for one), every topic of this node
        has ``min_subscribers`` subscribers and, in lockstep, the setpoint topic a matched
        publisher (at most ``wait_for_subscribers_s``): a setpoint sent before it matched
        would be lost and the lockstep would go on without it."""
        t0 = time.monotonic()
        pubs = [self.clock_pub, self.position_pub, self.battery_pub,
                *self.temperature_pubs.values()]
        while not stop():
            waited = time.monotonic() - t0
            need_plan = (self.wait_for_plan_s > 0 and not self.plan_seen.is_set()
                         and waited < self.wait_for_plan_s)
            need_source = (self.cfg.simulator.lockstep and waited < self.subscribers.wait_s
                           and self.setpoint_sub.get_publisher_count() == 0)
            if not need_plan and not need_source and self.subscribers.open(pubs):
                break
            self.clock_pub.publish(convert.clock_to_msg(0.0))
            time.sleep(0.05)
        if self.wait_for_plan_s > 0 and not self.plan_seen.is_set():
            self.get_logger().warning(f"no plan after {self.wait_for_plan_s:g} s: starting "
                                      "without")

    def _on_setpoint(self, msg: JointState) -> None:
        try:
            stamp, cmd = convert.setpoint_from_msg(msg)
        except (ValueError, IndexError):
            cmd = None
        values = () if cmd is None else (cmd.F_m_N, cmd.gamma, cmd.v_mps)
        if cmd is None or not all(math.isfinite(v) for v in values) or cmd.gamma <= 0:
            self.invalid_setpoints += 1
            self.get_logger().warning("invalid setpoint ignored", throttle_duration_sec=1.0)
            return
        with self.lock:
            self.setpoint = (self.sim.state.t_s, cmd, stamp)
            self.got_setpoint.notify_all()

    def _command(self):
        with self.lock:
            sp = self.setpoint
        if sp is None or self.sim.state.t_s - sp[0] > self.cfg.simulator.setpoint_timeout_s:
            return None
        return sp[1]

    def _wait_for_setpoint(self, t: float, stop) -> None:
        deadline = time.monotonic() + LOCKSTEP_WAIT_S
        with self.lock:
            while not stop() and (self.setpoint is None or self.setpoint[2] < t - 1e-6):
                left = deadline - time.monotonic()
                if left <= 0:
                    self.lockstep_timeouts += 1
                    return
                self.got_setpoint.wait(min(left, 0.05))
            if self.setpoint is not None:          # received "now" in simulated time
                self.setpoint = (t, *self.setpoint[1:])

    def publish(self, out) -> None:
        t = self.sim.state.t_s
        if out.clock:
            self.clock_pub.publish(convert.clock_to_msg(t))
        if out.position is not None:
            self.position_pub.publish(convert.track_position_to_msg(out.position))
        if out.battery is not None:
            self.battery_pub.publish(convert.battery_to_msg(
                out.battery, self.sim.energy.capacity_J, self.sim.nominal_voltage_V))
        for reading in out.temperatures:
            self.temperature_pubs[reading.node].publish(convert.temperature_to_msg(reading))
        cap = self.sim.speed_cap()
        if cap != self.speed_cap:                     # race control: only on a change
            self.speed_cap = cap
            self.speed_cap_pub.publish(convert.speed_cap_to_msg(cap, t))

    def run(self, stop) -> None:
        c = self.cfg.simulator
        self.speed_cap_pub.publish(convert.speed_cap_to_msg(self.speed_cap, 0.0))
        self.publish(self.sim.sample())                 # t = 0
        wall0 = time.monotonic()
        period = 1.0 / self.cfg.planner.setpoint_rate_hz
        next_setpoint_t = period
        laps_logged = 0
        while not stop():
            if c.lockstep and self.sim.state.t_s + 1e-9 >= next_setpoint_t:
                self._wait_for_setpoint(next_setpoint_t, stop)
                next_setpoint_t += period
            self.publish(self.sim.step(self._command()))
            while laps_logged < self.sim.completed_laps:
                lap = self.sim.laps[laps_logged]
                laps_logged += 1
                self.get_logger().info(
                    f"lap {lap.number}: {lap.lap_time_s:.3f} s, energy "
                    f"{lap.energy_used_J / 1e6:.2f} MJ, peak pm "
                    f"{lap.max_temperature_degC['pm']:.1f} degC")
            if c.laps and self.sim.completed_laps >= c.laps:
                break
            if c.real_time_factor > 0:
                ahead = wall0 + self.sim.state.t_s / c.real_time_factor - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
                elif ahead < -MAX_LAG_S:    # behind (a busy machine): slow down, never burst
                    wall0 -= ahead + MAX_LAG_S
                    self.lagged_s -= ahead + MAX_LAG_S

    def write_summary(self) -> None:
        path = self.summary_file
        if not path:
            return
        sim = self.sim
        data = {"laps": [vars(lap) for lap in sim.laps], "simulated_time_s": sim.state.t_s,
                "plant_max_temperature_degC": dict(zip(NODE_NAMES, map(float,
                                                                       sim.plant_max_degC))),
                "fallback_steps": sim.fallback_steps,
                "fallback_starts_s": sim.fallback_starts_s, "steps_s": self.cfg.simulator.step_s,
                "invalid_setpoints": self.invalid_setpoints,
                "lockstep_timeouts": self.lockstep_timeouts,
                "wall_time_lost_to_load_s": self.lagged_s,
                "neutralisations": [vars(r) for _, r in sorted(sim.neutralisations.items())],
                "battery": {"capacity_J": sim.energy.capacity_J,
                            "refilled_at_line": sim.energy.refilled_at_line,
                            "min_energy_J": sim.energy_min_J, "end_energy_J": sim.state.energy_J}}
        Path(path).write_text(json.dumps(data, indent=2))


def main(args=None) -> None:
    stopper, node = common.create(SimulatorNode, "simulator", args)
    finished = threading.Event()
    spinner = threading.Thread(target=common.spin_until_stopped, args=(node, stopper),
                               kwargs={"done": finished.is_set})
    spinner.start()
    try:
        node.wait_to_start(lambda: stopper.stop)
        node.run(lambda: stopper.stop or not rclpy.ok())
    finally:
        finished.set()
        spinner.join()
        node.write_summary()
        node.destroy_node()
        common.shutdown()


if __name__ == "__main__":
    main()

"""The ``planner`` node: receding-horizon Algorithm 1 on measured inputs, setpoints at 50 Hz.

Subscribes: /vehicle/track_position (nav_msgs/Odometry), /vehicle/battery
(sensor_msgs/BatteryState), /vehicle/motor/temperature/<node> (sensor_msgs/Temperature),
/race_control/speed_cap (geometry_msgs/Vector3Stamped, latched: a neutralisation; every
change starts a replan at once, and setpoints keep the cap whatever the plan).
Publishes: /lap_planner/setpoint (sensor_msgs/JointState) at ``planner.setpoint_rate_hz``,
/lap_planner/plan (trajectory_msgs/JointTrajectory, latched) after every replan,
/diagnostics (diagnostic_msgs/DiagnosticArray) at ``planner.diagnostics_rate_hz`` and after
every replan. All settings are the ROS parameters of ``config/default.yaml``; ``use_sim_time``
is honoured (timers run on ROS time). Parameters of this node only: ``fault_schedule`` (a
YAML fault schedule, ``core.faults``: ``solver_failure`` makes the replans that run during
its interval fail; empty: none), and two switches that may be set while it runs (``ros2
param set``): ``estimator_frozen`` (true: the loss estimator keeps its estimate) and
``estimator_reset`` (true: it forgets it; set it back to false to arm it again);
``min_subscribers`` (0) and ``wait_for_subscribers_s`` (30): the reference plan, on which a
simulator waiting for a plan starts, is held until setpoints and plan each have that many
subscribers (at most that long), so a recorder misses none of them.

Solves run in a worker process (``concurrent.futures``, spawn), so the executor thread only
moves messages: setpoints never wait for a solve. With ``planner.stint_laps`` > 0 (race
strategy) the race starts on a stint plan (``core.stint``, stacked) made before the start
from the grid state (``Replanner.grid_state``: at the line at ``planner.start_speed_mps``,
cold, full; the reference plan, which starts a waiting simulator, is published once it is
made), made again at once if the first measured state is not that one, and by a second
worker from the state at every line; each replan ends on that plan's targets for its lap
instead of the long run's state. Without a stint plan (the grid's failed) the replans keep
the long-run rule until one arrives, and a stint plan that fails leaves the last one in use.
The supervision logic is ``core.online.OnlinePlanner``; this file is ROS glue only.
"""

from __future__ import annotations

import multiprocessing
import time
import uuid
from concurrent.futures import Future, ProcessPoolExecutor

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import BatteryState, JointState, Temperature
from trajectory_msgs.msg import JointTrajectory

from lap_msgs_py import topics
from lap_planner.core.errors import SolveError, one_line
from lap_planner.core.faults import FaultSchedule, load_faults
from lap_planner.core.models.battery import RaceEnergy
from lap_planner.core.online import GRID_S, OnlinePlanner
from lap_planner.core.params import NODE_NAMES
from lap_planner.core.receding import Replanner
from lap_planner.core.signals import Plan
from lap_planner.processes import exit_now, stop_pool
from lap_planner.ros import common, convert, worker

REPLAN_POLL_S = 0.01     # wall time between checks for a finished solve and a replan due
LOCKSTEP_HOLD_S = 1.5    # wall time a lockstep setpoint waits at most for the replan due then
                         # (under the simulator's 2 s for a setpoint)


class PlannerNode(Node):
    def __init__(self):
        super().__init__("planner")
        common.declare_config(self)
        faults = common.node_parameter(self, "fault_schedule", "", "a path (or empty)")
        self.faults = load_faults(faults) if faults else FaultSchedule()
        frozen = common.node_parameter(self, "estimator_frozen", False, "true or false")
        common.node_parameter(self, "estimator_reset", False, "true or false")
        self.subscribers = common.SubscriberGate(self)
        self.cfg = common.config_from_parameters(self)
        c = self.cfg
        grid = Replanner(c)                    # the planner's grid (solves run in the worker)
        track = grid.track
        self.core = OnlinePlanner(cfg=c, lap_length_m=grid.lap_length_m, v_max_at=grid.v_max_at,
                                  track_v_max_at=grid.track_v_max_at)
        self.live_switches = {"estimator_frozen": self._freeze,
                              "estimator_reset": self._reset_estimator}
        self._freeze(frozen)
        self.session = uuid.uuid4().hex[:8]
        self.pool = self._new_pool()
        self.job: Future | None = None
        self.job_started_wall = 0.0
        self.last_replan_start = -1e18
        self.replan_now = False                # a neutralisation came: do not wait a period
        # lockstep (the plant waits for each setpoint): a replan is taken into use
        # replan_period_s of simulated time after its state, however long it took, and the
        # setpoint of that instant waits for it (at most LOCKSTEP_HOLD_S): the plans the car
        # drives do not depend on how busy the machine is
        self.lockstep = c.simulator.lockstep and self.get_parameter("use_sim_time").value
        self.held_t: float | None = None       # a setpoint instant waiting for its replan
        self.reference_job: Future | None = self.pool.submit(worker.reference)
        # the stint strategy's own worker (its solves take seconds; replans go on meanwhile)
        self.stint_pool = (self._new_pool(worker.STINT_NICENESS) if c.planner.stint_laps > 0
                           else None)
        self.stint_job: Future | None = None
        self.stint_lap = -1                    # the lap the last stint plan was asked from
        self.stint_planned_from = None         # ... and the time of its state
        # the race starts on a stint plan from the grid state (made after the reference,
        # in the replans' worker, idle until the start), checked against the first state
        self.grid = grid
        self.grid_job: Future | None = None
        self.held_reference: Plan | None = None
        self.grid_unchecked = False

        out = topics.STREAM_PUBLISHER
        self.setpoint_pub = self.create_publisher(JointState, topics.SETPOINT, out)
        self.plan_pub = self.create_publisher(JointTrajectory, topics.PLAN, topics.LATCHED)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, out)
        self.create_subscription(Odometry, topics.TRACK_POSITION, self._on_position,
                                 topics.STREAM)
        self.create_subscription(BatteryState, topics.BATTERY, self._on_battery, topics.STREAM)
        self.create_subscription(Vector3Stamped, topics.SPEED_CAP, self._on_speed_cap,
                                 topics.LATCHED)
        for node in NODE_NAMES:               # the topic names the node (the frame is free)
            self.create_subscription(Temperature, topics.temperature_topic(node),
                                     lambda msg, node=node: self._on_temperature(msg, node),
                                     topics.STREAM)
        # Setpoints at a fixed rate of ROS time. Under use_sim_time a timer misses ticks when
        # the clock arrives in bursts, so every /clock message publishes the setpoints of the
        # periods it completed (at most one per message: never a burst of stale ones).
        self.setpoint_period = 1.0 / c.planner.setpoint_rate_hz
        self.next_setpoint_t = 0.0
        if self.get_parameter("use_sim_time").value:
            self.create_subscription(ClockMsg, topics.CLOCK, self._on_clock, topics.CLOCK_QOS)
        else:
            self.create_timer(self.setpoint_period, self._publish_setpoint)
        self.create_timer(1.0 / c.planner.diagnostics_rate_hz, self._publish_status)
        # wall clock: the reference plan must be taken before the simulated clock starts;
        # a finished job is taken within REPLAN_POLL_S (rclpy's events executor has no guard
        # conditions to wake it from the pool's thread)
        self.create_timer(REPLAN_POLL_S, self._manage_replans, clock=Clock())
        self.get_logger().info(
            f"planner {self.session}: {track.name} {track.length_m:.0f} m at "
            f"{c.planner.ds_m:g} m, setpoints at {c.planner.setpoint_rate_hz:g} Hz; "
            "computing the reference plan")

    def _freeze(self, frozen: bool) -> None:
        if self.core.estimator is not None:
            self.core.estimator.frozen = frozen

    def _reset_estimator(self, reset: bool) -> None:
        if reset:
            self.core.reset_estimator()
            self.get_logger().info("loss estimator reset to the identified model")

    def _new_pool(self, niceness: int = worker.REPLAN_NICENESS) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=worker.init, initargs=(self.cfg, niceness))

    def now(self) -> float:
        """ROS time [s]; a backwards jump rebases the core's times and the replan period."""
        t = self.get_clock().now().nanoseconds * 1e-9
        jump = self.core.observe_time(t)
        self.last_replan_start += jump
        return t

    # -- inputs ---------------------------------------------------------------------------------
    def _report(self, fault: str | None) -> None:
        if fault:
            self.get_logger().warning(fault, throttle_duration_sec=1.0)

    def _on_position(self, msg: Odometry) -> None:
        self._report(self.core.on_position(convert.track_position_from_msg(msg), self.now()))

    def _on_battery(self, msg: BatteryState) -> None:
        reading = convert.battery_from_msg(msg, RaceEnergy.of(self.cfg).capacity_J)
        self._report(self.core.on_battery(reading, self.now()))

    def _on_temperature(self, msg: Temperature, node: str) -> None:
        self._report(self.core.on_temperature(convert.temperature_from_msg(msg, node),
                                              self.now()))

    def _on_speed_cap(self, msg: Vector3Stamped) -> None:
        if self.core.on_speed_cap(convert.speed_cap_from_msg(msg), self.now()):
            self.replan_now = True                 # re-plan now (or as the running one ends)
            self._publish_status()

    def callback_failed(self, exc: Exception) -> None:
        """A message that raised while being taken: rejected, reported, the node goes on."""
        self.core.report_fault(self.now(), f"message rejected ({one_line(exc, 200)})")

    # -- outputs --------------------------------------------------------------------------------
    def _on_clock(self, msg) -> None:
        t = convert.clock_from_msg(msg)
        if not t >= 0.0:                    # ROS time before 1970: no time to publish at
            self.core.report_fault(self.now(), f"/clock at {t:g} s rejected (before 1970)")
            return
        if t + 1e-9 >= self.next_setpoint_t:
            if self._must_wait(t):
                self.held_t = t                # published as the replan ends
                return
            self._setpoints_at(t)
        elif t < self.next_setpoint_t - 10 * self.setpoint_period:   # the clock went back
            self.next_setpoint_t = t

    def _replan_due(self, t: float) -> bool:
        """Lockstep: the running replan is due to be in use at simulated time ``t``."""
        return (self.lockstep and self.job is not None
                and t + 1e-9 >= self.last_replan_start + self.cfg.planner.replan_period_s)

    def _must_wait(self, t: float) -> bool:
        """Lockstep: the setpoint of ``t`` waits for the running replan due by then, at most
        LOCKSTEP_HOLD_S of wall time from its start."""
        return (self._replan_due(t) and not self.job.done()
                and time.perf_counter() - self.job_started_wall < LOCKSTEP_HOLD_S)

    def _setpoints_at(self, t: float) -> None:
        """The setpoint of the periods ``t`` completed (one), from the replan due by then."""
        if self._replan_due(t) and self.job.done():
            self._take_replan(t)
        self._publish_setpoint(t)
        periods = int((t + 1e-9 - self.next_setpoint_t) // self.setpoint_period) + 1
        self.next_setpoint_t += periods * self.setpoint_period

    def _publish_setpoint(self, now: float | None = None) -> None:
        now = self.now() if now is None else now
        self.setpoint_pub.publish(convert.setpoint_to_msg(self.core.setpoint(now), now))

    def _publish_status(self, now: float | None = None) -> None:
        status = self.core.status(self.now() if now is None else now)
        status.values["session"] = self.session
        self.diag_pub.publish(convert.status_to_msg(status))

    # -- replans --------------------------------------------------------------------------------
    def _manage_replans(self) -> None:
        now = self.now()
        if (self.reference_job is not None and self.reference_job.done()
                and self.subscribers.open([self.setpoint_pub, self.plan_pub])):
            self._take_reference(now)      # the race starts on this plan: nothing unheard
        if self.grid_job is not None and self.grid_job.done():
            self._take_grid_stint(now)
        if self.held_t is not None and not self._must_wait(self.held_t):
            t, self.held_t = self.held_t, None
            self._setpoints_at(t)
        if self.job is not None and self.job.done() and (not self.lockstep
                                                         or self._replan_due(now)):
            self._take_replan(now)
        core, p = self.core, self.cfg.planner
        if self.stint_pool is not None and core.reference is not None:
            self._manage_stint(now)
        if self.job is not None or core.reference is None or core.race_over():
            return
        if now - self.last_replan_start < p.replan_period_s and not self.replan_now:
            return
        state = core.state(now)
        if state is None:
            return
        fault = self.faults.active("solver_failure", now)
        previous = core.plan if core.plan is not None else core.reference
        self.last_replan_start = now         # also the plan's stamp: the state's time
        self.replan_now = False
        self.job_started_wall = time.perf_counter()
        self.job = self.pool.submit(worker.replan, state, previous, core.reference,
                                    f"fault_schedule at {fault.at_s:g} s" if fault else None,
                                    core.stint)

    def _manage_stint(self, now: float) -> None:
        """Take a finished stint plan; ask for one at every line (and at the first state if
        the grid's failed or the race did not start from it)."""
        core = self.core
        if self.stint_job is not None and self.stint_job.done():
            job, self.stint_job = self.stint_job, None
            try:
                core.accept_stint(job.result(), planned_from_s=self.stint_planned_from)
                self._log_stint(f"lap {core.stint.first_lap + 1}")
            except Exception as exc:
                core.report_fault(now, f"stint plan failed: {one_line(exc, 200)}")
                self.get_logger().warning(f"stint plan failed: {exc}")
                stop_pool(self.stint_pool)
                self.stint_pool = self._new_pool(worker.STINT_NICENESS)
            self._publish_status()
        state = core.state(now)
        if state is None:
            return
        if self.grid_unchecked:            # the first state: is it the one planned from?
            self.grid_unchecked = False
            off = self.grid.off_grid(state)
            if off:                        # the race did not start as planned: plan again
                self.stint_lap = -1
                self.get_logger().info(f"the race started off the grid state ({off}): "
                                       "the stint is planned again from it")
        laps_left = self.cfg.planner.stint_laps - core.laps_done
        if self.stint_job is not None or core.laps_done <= self.stint_lap or laps_left < 1:
            return
        self.stint_lap, self.stint_planned_from = state.lap, now
        self.stint_job = self.stint_pool.submit(worker.stint, state, laps_left, core.reference)

    def _take_reference(self, now: float) -> None:
        job, self.reference_job = self.reference_job, None
        try:
            ref = job.result()
        except Exception as exc:
            self.core.replan_failed(f"reference plan: {exc}", now)
            self.get_logger().error(f"reference plan failed: {exc}; retrying")
            self.pool = self._restart_pool_if_broken()
            self.reference_job = self.pool.submit(worker.reference)
            return
        self.get_logger().info(f"reference plan: lap {ref.lap_time_s:.3f} s, ratio "
                               f"{ref.design_ratio:.3f}, {ref.solve_time_s:.1f} s")
        if self.stint_pool is None:
            self._start_on(ref, now)
            return
        self.held_reference = ref
        self.grid_job = self.pool.submit(worker.stint, self.grid.grid_state(),
                                         self.cfg.planner.stint_laps, ref)

    def _take_grid_stint(self, now: float) -> None:
        """The stint plan from the grid state: the race starts on it (a failed one: on the
        long-run rule, a stint plan asked at the first state)."""
        job, self.grid_job = self.grid_job, None
        try:
            self.core.accept_stint(job.result(), planned_from_s=GRID_S)
            self.stint_lap, self.grid_unchecked = 0, True
            self._log_stint("the grid")
        except Exception as exc:
            self.core.report_fault(now, f"stint plan failed: {one_line(exc, 200)}")
            self.get_logger().warning(f"stint plan from the grid failed: {exc}")
            self.pool = self._restart_pool_if_broken()
        self._start_on(self.held_reference, now)
        self.held_reference = None

    def _log_stint(self, source: str) -> None:
        st = self.core.stint
        self.get_logger().info(f"stint plan from {source}: "
                               + ", ".join(f"{t:.2f}" for t in st.lap_times_s)
                               + f" s ({st.solve_time_s:.1f} s)")

    def _start_on(self, ref: Plan, now: float) -> None:
        """Take the reference plan into use and publish it: the simulator starts on it."""
        self.core.accept_reference(ref)
        self.plan_pub.publish(convert.plan_to_msg(ref, now))

    def _take_replan(self, now: float) -> None:
        job, self.job = self.job, None
        latency = time.perf_counter() - self.job_started_wall
        try:
            plan = job.result()
            # a solve that began before a solver_failure fails too if the fault came during it
            # (one that began in it failed in the worker)
            fault = self.faults.during("solver_failure", self.last_replan_start, now)
            if fault:
                raise SolveError(f"injected solver failure (fault_schedule at {fault.at_s:g} s,"
                                 " during the solve)")
        except Exception as exc:
            self.core.replan_failed(str(exc).splitlines()[0] if str(exc) else type(exc).__name__,
                                    now)
            self.get_logger().warning(f"replan failed: {exc}", throttle_duration_sec=1.0)
            self.pool = self._restart_pool_if_broken()
            self._publish_status()
            return
        if plan is None:                   # the horizon began past the flag: nothing to plan
            return
        self.core.accept_plan(plan, now, latency, planned_from_s=self.last_replan_start)
        self.plan_pub.publish(convert.plan_to_msg(plan, self.last_replan_start))
        self._publish_status(now)

    def _restart_pool_if_broken(self) -> ProcessPoolExecutor:
        from concurrent.futures.process import BrokenProcessPool
        try:
            self.pool.submit(int).result(timeout=5)
            return self.pool
        except (BrokenProcessPool, RuntimeError, TimeoutError):
            stop_pool(self.pool)
            return self._new_pool()

    def destroy_node(self) -> None:
        stop_pool(self.pool)
        if self.stint_pool is not None:
            stop_pool(self.stint_pool)
        super().destroy_node()


def main(args=None) -> None:
    stopper, node = common.create(PlannerNode, "planner", args)
    common.run(node, stopper)
    exit_now()              # its pools are stopped: skip CPython's join of their threads


if __name__ == "__main__":
    main()

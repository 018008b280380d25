"""The planner's supervision logic, without ROS: inputs, plan choice, safe setpoints, status.

``OnlinePlanner`` is what the ``planner`` node wraps (and what ``lap-planner replay
--compare`` runs on recorded inputs). Times are ROS times [s] (simulated under use_sim_time).

Inputs are checked as they arrive:
- a temperature or battery value that is not finite or outside a physical range is rejected
  (the last good value is kept and ages);
- a battery energy outside [-2 %, 102 %] of the lap's allocation (or the race's budget) is
  rejected (a state the plan could not start from); within it, the state is clamped to
  [0, allocation];
- a speed that is negative or above ``SPEED_MARGIN`` times the car's top speed is rejected;
- a track position more than ``planner.position_jump_m`` away from where the last good one,
  dead-reckoned, puts the car (either way, other than crossing the line) is rejected, and the
  position is dead-reckoned; if the jumped position persists for
  ``planner.relocalise_after_s`` it is accepted (so is any position once the last good one is
  older than that);
- dead reckoning goes at most ``planner.input_timeout_s`` ahead (then the position is stale),
  so a setpoint is never taken far from the car;
- ROS time going backwards (a replayed or restarted /clock) by more than ``CLOCK_JUMP_S``
  shifts every stored time by the jump, so ages, fault hold times and the replan period keep
  their meaning; the jump is reported as a fault;
- an input older than ``planner.input_timeout_s`` is stale.

Race control's speed cap (``on_speed_cap``: a neutralisation) is kept by every replan and,
whatever the plan, by the setpoints where it applies: a target speed ``CAP_MARGIN_MPS`` under
it and no drive above that. A cap that cannot be obeyed is rejected and reported.

A measurement's time is its stamp (``measured_at``: never later than ``now``), not the time a
busy node got round to it: a queue of messages taken late, after ROS time moved on, must not
make a rejected position "persist" or a fresh one look stale.

Setpoints come from, in order: the latest replan if it is younger than
``planner.plan_timeout_s`` and no input is stale; otherwise the reference plan (the offline
long-run optimum, thermally sustainable lap after lap: the *fallback*); before the reference
exists, a safe command (no force, a fraction of v_max). A command that is not finite, or
leaves the motor envelope, v_max or the motor's top speed by more than ``READING_TOLERANCE``,
is replaced by the safe command; within it, it is held to the bound it crosses. A plan keeps
its nodes inside the envelope, but its force read linearly between two nodes on the
power-limited part of it, where the envelope P / v is convex, lies above it (0.2 % between
nodes at 66 and 60 m/s): a plan regenerating at the envelope into a corner was replaced by the
safe command for 25 m there (target 60 % of v_max, the driver braking to it), 0.4 s lost.

Motor protection (``planner.thermal_derate``), below every plan: the setpoint's force (drive
and regeneration alike; the driver brakes mechanically for the rest) is scaled by

    k = min_i clip((limit_i - T_i - lookahead * max(dT_i/dt, 0)) / margin_i, 0, 1)

with T_i the latest good measurement of node i (of any age: a sensor that went silent hot
keeps the motor protected), dT_i/dt its rate between the last two (``derate_lookahead_s``),
limit_i its limit and margin_i its thermal margin (``thermal.margin_degC``, at least the
floor). A plan keeps every node at its limit less the margin, where k = 1; only a plant hotter
than the model (or a plan too old for it) meets the derate, and force is gone at the limit.

At v_max (``planner.vmax_hold_s`` = tau): where the car's measured speed v comes near the
track's v_max over the next tau of track, v_lim (``track_v_max_at``), drive is held to

    F <= (F_d(v) + m (v_lim - v) / tau) / eta

(``vehicle.drag_force_N`` on the flat: the drag at v, and what reaches v_lim in tau), so a
plan that drives where the car is already at v_max (its force read linearly between nodes
that both bind v_max, or a cell's drive in (6)'s slack) is not braked off by the driver:
the car applies what it is commanded, which the loss estimator reads.

A race on one energy budget (``models.battery.RaceEnergy``): the battery range is of the
race's budget, a consumption estimate (``core.estimation.ConsumptionEstimator``) goes into
every state, and a battery protection (``energy_factor``) scales drive down inside the
reserve the stint plans keep for the flag. A car short of a new plan's first node follows
the plan before it (``prior``); a battery reading from before the line stands for the new
lap's full allocation (per-lap allocations).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from lap_planner.core.estimation import ConsumptionEstimator, LossEstimator
from lap_planner.core.models.battery import RaceEnergy
from lap_planner.core.models.motor import max_motor_force_N, wheel_ratio
from lap_planner.core.models.thermal import limits_degC, margins_degC
from lap_planner.core.models import vehicle as vh
from lap_planner.core.params import NODE_NAMES, Config
from lap_planner.core.race_control import SpeedCap, cap_text
from lap_planner.core.signals import (BatteryReading, Command, NodeTemperature, Plan, Status,
                                      TrackPosition, VehicleState, command_at, default_ratio,
                                      safe_command)

TEMPERATURE_RANGE_DEGC = (-40.0, 400.0)
BATTERY_RANGE = (-0.02, 1.02)       # of the lap's allocation
SPEED_MARGIN = 1.2                  # a measured speed above 1.2 x top speed is a sensor fault
CLOCK_JUMP_S = 0.5                  # ROS time going back by more than this is a clock jump
CAP_MARGIN_MPS = 0.3                # under a speed cap, the car aims this far below it
READING_TOLERANCE = 0.05            # a plan read between nodes may cross a bound by this much
ROUNDING = 1e-3                     # ... held to it past this (under it: rounding, as read)


GRID_S = -math.inf      # the state time of a stint plan made from the grid state (before
#                         the race: ``Replanner.grid_state``); "-inf" in the status


def plan_stamp_key(stamp_s: float) -> str:
    """How a plan's stamp is written in the status (to the millisecond)."""
    return f"{stamp_s:.3f}"


FAULT_HOLD_S = 2.0            # a fault stays reported this long after its last occurrence


@dataclass
class _Input:
    value: object = None
    stamp_s: float = -math.inf          # ROS time of the last good value

    def age(self, now: float) -> float:
        return now - self.stamp_s


@dataclass
class OnlinePlanner:
    cfg: Config
    lap_length_m: float
    v_max_at: object                    # callable: lap position [m] -> v_max [m/s]
    track_v_max_at: object = None       # the same on the track's own grid (the hold at
                                        # v_max; None: v_max_at)
    position: _Input = field(default_factory=_Input)
    battery: _Input = field(default_factory=_Input)
    temperatures: dict = field(default_factory=lambda: {n: _Input() for n in NODE_NAMES})
    reference: Plan | None = None
    plan: Plan | None = None
    plan_stamp_s: float = -math.inf
    replans: int = 0
    replan_failures: int = 0
    fallbacks: int = 0
    fallback_active: bool = True         # until the first replan is followed
    fallback_reason: str = ""
    last_solve: dict = field(default_factory=dict)
    faults: dict = field(default_factory=dict)        # message -> last time [s]
    estimator: LossEstimator | None = None            # planner.estimate_losses
    _jump_since: float | None = None
    _latest_s: float = -math.inf        # the latest ROS time seen
    _command: Command | None = None     # the last setpoint issued (the estimator's input)
    rise_degC_per_s: dict = field(default_factory=lambda: {n: 0.0 for n in NODE_NAMES})
    derate: float = 1.0                 # the force factor of the last setpoint (1: none)
    derated_setpoints: int = 0
    laps_done: int = 0                  # line crossings of the measured position
    line_s: float = -math.inf           # the stamp of the first position over the last one
    prior: Plan | None = None           # the plan in use before the latest one
    consumption: ConsumptionEstimator | None = None   # a race on one budget only
    race_energy: RaceEnergy = field(init=False)       # the battery's rule, from cfg
    speed_cap: SpeedCap | None = None   # race control's neutralisation in force
    speed_cap_since_s: float = -math.inf
    stint: object = None                # the stint plan's targets (``core.signals.StintTargets``)
    stint_plans: int = 0
    stint_planned_from_s: float | None = None

    def __post_init__(self) -> None:
        p = self.cfg.planner
        self.race_energy = RaceEnergy.of(self.cfg)
        if not self.race_energy.refilled_at_line and self.consumption is None:
            self.consumption = ConsumptionEstimator()
        if p.estimate_losses and self.estimator is None:
            self.estimator = LossEstimator(self.cfg.thermal,
                                           scale_noise_per_s=p.estimator_scale_noise_per_s,
                                           gate_sigma=p.estimator_gate_sigma)

    # -- inputs -------------------------------------------------------------------------------
    def report_fault(self, now: float, message: str) -> str:
        """Note a fault at ``now``: on the status for FAULT_HOLD_S after its last time."""
        self.faults[message] = now
        return message

    @staticmethod
    def measured_at(stamp_s: float, now: float) -> float:
        """The time a measurement stamped ``stamp_s`` was taken: its stamp, but never later
        than ``now`` (a sensor's clock ahead of ours), and ``now`` for a stamp that is no
        time at all."""
        return min(stamp_s, now) if math.isfinite(stamp_s) else now

    def on_temperature(self, t: NodeTemperature, now: float) -> str | None:
        if t.node not in self.temperatures:
            return self.report_fault(now, f"temperature of unknown node {t.node!r} ignored")
        lo, hi = TEMPERATURE_RANGE_DEGC
        if not (math.isfinite(t.degC) and lo <= t.degC <= hi):
            return self.report_fault(now, f"temperature {t.node} invalid ({t.degC}): rejected")
        at = self.measured_at(t.stamp_s, now)
        last = self.temperatures[t.node]
        dt = at - last.stamp_s                    # inf before the first reading
        if dt > 1.0:                              # no recent reading: no rate
            self.rise_degC_per_s[t.node] = 0.0
        elif dt > 0.0:
            self.rise_degC_per_s[t.node] = (t.degC - last.value) / dt
        self.temperatures[t.node] = _Input(t.degC, at)
        return self._estimate(t, at, now)

    def _estimate(self, t: NodeTemperature, at: float, now: float) -> str | None:
        """Feed the loss estimator: propagate to the measurement with the inputs the car had
        (the last commanded force and ratio, the measured speed), then update."""
        est = self.estimator
        if est is None:
            return None
        omega = p_m = 0.0
        if self._command is not None and self.position.value is not None:
            v = float(self.position.value[1])
            omega = float(wheel_ratio(self.cfg, self._command.gamma)) * v
            p_m = self._command.F_m_N * v / self.cfg.motor.count
        if at + 1e-9 < est.t_s:                   # older than the filter's time: too late
            return None
        est.predict(at, omega, p_m)
        why = est.observe(t.node, t.degC, t.variance_degC2)
        return None if why is None else self.report_fault(now, f"estimator: {why}")

    def reset_estimator(self) -> None:
        """Forget the learnt loss scales (``estimator_reset``)."""
        if self.estimator is not None:
            theta = [self.temperatures[n].value for n in NODE_NAMES]
            self.estimator.reset(None if None in theta else theta)

    def on_battery(self, b: BatteryReading, now: float) -> str | None:
        budget = self.race_energy.capacity_J
        lo, hi = BATTERY_RANGE
        if not (math.isfinite(b.energy_J) and lo * budget <= b.energy_J <= hi * budget):
            return self.report_fault(now, f"battery energy invalid ({b.energy_J:.6g} J of a "
                                    f"{budget:.6g} J allocation): rejected")
        self.battery = _Input(min(max(b.energy_J, 0.0), budget),
                              self.measured_at(b.stamp_s, now))
        return None

    def on_speed_cap(self, cap: SpeedCap | None, now: float) -> bool:
        """Race control's speed cap (None: the neutralisation is over); True if it changed
        what the plans must keep (re-plan now). A cap that cannot be obeyed is rejected and
        reported; the one in force stays."""
        if cap is not None:
            why = cap.problem(self.cfg.vehicle.top_speed_mps, self.lap_length_m)
            if why:
                self.report_fault(now, f"speed cap rejected ({why})")
                return False
        if cap == self.speed_cap:
            return False
        self.speed_cap, self.speed_cap_since_s = cap, now
        self.report_fault(now, "neutralisation: " + ("over" if cap is None else
                                                     f"{cap.cap_mps * 3.6:.0f} km/h from "
                                                     f"{cap.start_m:.0f} m"))
        return True

    def on_position(self, p: TrackPosition, now: float) -> str | None:
        length = self.lap_length_m
        v_limit = SPEED_MARGIN * self.cfg.vehicle.top_speed_mps
        if not (math.isfinite(p.s_m) and math.isfinite(p.v_mps) and 0 <= p.v_mps <= v_limit
                and -1.0 <= p.s_m < length + 1.0):
            return self.report_fault(now, f"track position invalid (s={p.s_m:.6g} m, "
                                          f"v={p.v_mps:.6g} m/s): rejected")
        s = p.s_m % length
        at = self.measured_at(p.stamp_s, now)
        cfg = self.cfg.planner
        # the last good position is the reference until a jump could have persisted: a wrong
        # position must not win merely by outlasting the input timeout
        if (self.position.value is not None
                and self.position.age(at) <= max(cfg.input_timeout_s, cfg.relocalise_after_s)):
            last_s, last_v = self.position.value
            expected = last_s + last_v * max(0.0, self.position.age(at))
            off = (s - expected + length / 2) % length - length / 2
            if abs(off) > cfg.position_jump_m:
                if self._jump_since is None:
                    self._jump_since = at
                way = "back" if off < 0 else "ahead"
                if at - self._jump_since < cfg.relocalise_after_s:
                    return self.report_fault(now, f"track position jumped {way} "
                                                  f"{abs(off):.0f} m: rejected, dead-reckoning")
                self.report_fault(now, f"track position jumped {way} {abs(off):.0f} m and "
                                       "persisted: relocalised")
        self._jump_since = None
        if self.position.value is not None and self.position.value[0] > 0.75 * length \
                and s < 0.25 * length:
            self.laps_done += 1                  # forwards over the line
            self.line_s = at
        self.position = _Input((s, p.v_mps), at)
        return None

    def position_at(self, now: float) -> float:
        """Lap position [m] now: the last good one, dead-reckoned at its speed (at most
        ``planner.input_timeout_s`` ahead)."""
        s, v = self.position.value
        ahead = max(0.0, min(self.position.age(now), self.cfg.planner.input_timeout_s))
        return (s + v * ahead) % self.lap_length_m

    def observe_time(self, now: float) -> float:
        """Note ROS time ``now``; if it went back by more than CLOCK_JUMP_S, shift every
        stored time by the jump and return it (negative), else 0."""
        jump = now - self._latest_s
        if not (jump < -CLOCK_JUMP_S and math.isfinite(self._latest_s)):
            self._latest_s = max(self._latest_s, now)
            return 0.0
        for item in (self.position, self.battery, *self.temperatures.values()):
            item.stamp_s += jump
        self.plan_stamp_s += jump
        self.line_s += jump
        if self._jump_since is not None:
            self._jump_since += jump
        self.faults = {m: t + jump for m, t in self.faults.items()}
        self._latest_s = now
        self.report_fault(now, f"ROS time jumped back {-jump:.1f} s: times rebased")
        return jump

    def stale_inputs(self, now: float) -> list[str]:
        limit = self.cfg.planner.input_timeout_s
        names = [("position", self.position), ("battery", self.battery),
                 *((f"temperature {n}", i) for n, i in self.temperatures.items())]
        return [name for name, i in names if i.age(now) > limit]

    def input_ages(self, now: float) -> dict[str, float]:
        return {"position_age_s": self.position.age(now),
                "battery_age_s": self.battery.age(now),
                "temperature_age_s": max(i.age(now) for i in self.temperatures.values())}

    # -- planning -----------------------------------------------------------------------------
    def state(self, now: float) -> VehicleState | None:
        """The measured state to re-plan from, or None while an input is stale/missing."""
        if self.stale_inputs(now):
            return None
        s = self.position_at(now)
        scale = margin = None
        if self.estimator is not None:
            th = self.cfg.thermal
            scale = tuple(map(float, self.estimator.scale))
            margin = tuple(map(float, self.estimator.margins_degC(
                th.margin_degC.as_tuple(), th.margin_floor_degC)))
        return VehicleState(s_m=s, v_mps=float(self.position.value[1]),
                            theta_degC=np.array([self.temperatures[n].value
                                                 for n in NODE_NAMES], dtype=float),
                            energy_J=self._energy_now(), loss_scale=scale,
                            margin_degC=margin, lap=self.laps_done, speed_cap=self.speed_cap,
                            energy_scale=(1.0 if self.consumption is None
                                          else self.consumption.scale))

    def _energy_now(self) -> float:
        """The battery's energy for a plan: the last reading, but the new lap's allocation in
        full when that reading came before the car crossed the line (the battery reports at
        10 Hz, the position at 50: a replan started just over the line took what the lap it
        left had left, about 6 MJ, for the whole next lap, and crawled; 7 s lost on Le Mans)."""
        if self.race_energy.refilled_at_line and self.battery.stamp_s < self.line_s:
            return float(self.cfg.battery.energy_budget_J)
        return float(self.battery.value)

    def accept_reference(self, plan: Plan) -> None:
        self.reference = plan

    def accept_plan(self, plan: Plan, now: float, latency_s: float,
                    planned_from_s: float | None = None) -> None:
        """Take a replan into use at ``now``; ``planned_from_s``: the time of the state it
        was planned from (the plan message's stamp, reported so logs can pair them)."""
        self.prior = self.plan if self.plan is not None else self.reference
        if self.consumption is not None and self.battery.value is not None \
                and self.position.value is not None:
            self.consumption.stretch(plan, self.position_at(now), self.battery.value,
                                     prior=self.prior)
        self.plan, self.plan_stamp_s = plan, now
        self.replans += 1
        self.last_solve = {"solver_status": plan.status, "solve_time_s": plan.solve_time_s,
                           "replan_latency_s": latency_s, "iterations": plan.iterations,
                           "predicted_horizon_time_s": plan.lap_time_s}
        if plan.prices is not None:               # what the horizon's bounds are worth
            self.last_solve["energy_s_per_MJ"] = float(plan.prices.energy_s_per_MJ)
            self.last_solve.update({f"limit_s_per_K_{n}": float(v)
                                    for n, v in zip(NODE_NAMES, plan.prices.limit_s_per_K)})
        if planned_from_s is not None:
            self.last_solve["planned_from_s"] = plan_stamp_key(planned_from_s)
            self.last_solve["planned_speed_cap"] = cap_text(plan.speed_cap)

    def accept_stint(self, targets, planned_from_s: float | None = None) -> None:
        """Take a stint plan (``core.signals.StintTargets``) for the replans' targets;
        ``planned_from_s``: the time of the state it was planned from (reported, so that a
        log's stint plans can be made again)."""
        self.stint = targets
        self.stint_plans += 1
        self.stint_planned_from_s = planned_from_s

    def race_over(self) -> bool:
        """A race on one budget past its flag (the stint plan's last lap done): nothing is left
        to plan with (a replan from the line would be a lap on what the reserve left)."""
        return (self.stint is not None and not self.race_energy.refilled_at_line
                and self.laps_done >= self.stint.first_lap + self.stint.laps)

    def replan_failed(self, error: str, now: float) -> None:
        self.replan_failures += 1
        self.last_solve = {"solver_status": "failed", "error": error}
        self.report_fault(now, f"replan failed: {error}")

    # -- setpoints ----------------------------------------------------------------------------
    def _choose(self, now: float) -> tuple[Plan | None, str]:
        if self.reference is None:
            return None, "no plan yet (computing the reference plan)"
        stale = self.stale_inputs(now)
        if stale:
            return self.reference, "stale input: " + ", ".join(stale)
        if self.plan is None:
            return self.reference, "no replan yet"
        if now - self.plan_stamp_s > self.cfg.planner.plan_timeout_s:
            return self.reference, f"plan older than {self.cfg.planner.plan_timeout_s:g} s"
        return self.plan, ""

    def setpoint(self, now: float, s_m: float | None = None) -> Command:
        """The command at the car's position now (or at ``s_m``); updates the fallback
        state."""
        plan, reason = self._choose(now)
        active = plan is not self.plan or plan is None
        if active and not self.fallback_active:
            self.fallbacks += 1
        self.fallback_active, self.fallback_reason = active, reason
        if s_m is not None:
            s = s_m
        else:
            s = self.position_at(now) if self.position.value is not None else 0.0
        if plan is None or self.position.age(now) > self.cfg.planner.input_timeout_s:
            cmd = self._safe(s)                      # no plan, or no idea where the car is
        else:
            if plan is self.plan and not plan.covers(s) and self.prior is not None \
                    and self.prior.covers(s):
                plan = self.prior   # not yet at the new plan's first node: the one before
            cmd = self._bounded(command_at(self.cfg, plan, s), s) or self._safe(s)
        cmd = self._capped(self._held(self._protect(cmd), s), s)
        self._command = cmd
        return cmd

    def _held(self, cmd: Command, s: float) -> Command:
        """Drive held to what keeps the car at v_max (module docstring)."""
        tau = self.cfg.planner.vmax_hold_s
        if tau <= 0 or cmd.F_m_N <= 0 or self.position.value is None:
            return cmd
        v, cfg = float(self.position.value[1]), self.cfg
        at = self.track_v_max_at or self.v_max_at
        v_lim = min(at(s), at(s + max(v, 0.0) * tau))
        bound = (float(vh.drag_force_N(cfg, cfg.mass_kg, v, 0.0))
                 + cfg.mass_kg * (v_lim - v) / tau) / cfg.drivetrain_efficiency
        if bound >= cmd.F_m_N:
            return cmd
        return cmd.with_force(max(bound, 0.0))

    def _capped(self, cmd: Command, s: float) -> Command:
        """Under a neutralisation, whatever the plan (a replan from before it, the fallback):
        where the cap applies, a target speed ``CAP_MARGIN_MPS`` under it and no drive while
        the car is faster than that (the driver brakes down to it): what the car gains in a
        setpoint period between two measurements keeps it under the cap."""
        cap = self.speed_cap
        if cap is None or not cap.covers(s):
            return cmd
        v = float(self.position.value[1]) if self.position.value is not None else 0.0
        limit = cap.cap_mps - CAP_MARGIN_MPS
        force = min(cmd.F_m_N, 0.0) if v > limit else cmd.F_m_N
        if force == cmd.F_m_N and cmd.v_mps <= limit:
            return cmd
        return cmd.with_force(force).with_speed(min(cmd.v_mps, limit))

    def derate_factor(self) -> float:
        """k of the motor protection (module docstring) from the latest temperatures."""
        p, th = self.cfg.planner, self.cfg.thermal
        if not p.thermal_derate:
            return 1.0
        k = 1.0
        for node, limit, margin in zip(NODE_NAMES, limits_degC(th), margins_degC(th)):
            t = self.temperatures[node].value
            if t is not None:
                ahead = t + p.derate_lookahead_s * max(self.rise_degC_per_s[node], 0.0)
                k = min(k, (limit - ahead) / margin)
        return min(max(k, 0.0), 1.0)

    def energy_factor(self) -> float:
        """A race on one budget: the drive force's factor once the battery is down in the
        reserve the stint plans keep for the flag (``planner.stint_reserve_fraction``): 1
        above it, falling to 0 at a quarter of it, which is left for the auxiliaries (a
        plan that drew more than it said must not empty the battery before the flag)."""
        race = self.race_energy
        if race.refilled_at_line or self.battery.value is None:
            return 1.0
        reserve = self.cfg.planner.stint_reserve_fraction * race.capacity_J
        if reserve <= 0:
            return 1.0
        return min(max((self.battery.value - 0.25 * reserve) / (0.75 * reserve), 0.0), 1.0)

    def _protect(self, cmd: Command) -> Command:
        """The motor protection's factor on the force, and the battery's on drive."""
        self.derate = self.derate_factor()
        k = self.derate * (self.energy_factor() if cmd.F_m_N > 0 else 1.0)
        if k >= 1.0:
            return cmd
        self.derated_setpoints += 1
        return replace(cmd, F_m_N=cmd.F_m_N * k, torque_Nm=cmd.torque_Nm * k)

    def _safe(self, s: float) -> Command:
        gamma = (self.reference.design_ratio if self.reference is not None
                 else default_ratio(self.cfg))
        return safe_command(self.cfg, self.v_max_at(s), s, gamma)

    def _bounded(self, c: Command, s: float) -> Command | None:
        """``c``, its force held to the envelope and its target speed to v_max where a
        plan's reading between nodes crosses them by more than ``ROUNDING`` and at most
        ``READING_TOLERANCE``; None (the safe command) when it is not finite or crosses the
        envelope, v_max or the motor's top speed by more (module docstring)."""
        values = (c.F_m_N, c.torque_Nm, c.gamma, c.v_mps, c.omega_m_radps)
        if not all(math.isfinite(x) for x in values) or c.gamma <= 0 or c.v_mps < 0:
            return None
        envelope = float(max_motor_force_N(self.cfg, c.gamma, max(c.v_mps, 1.0)))
        v_max, over = self.v_max_at(s), 1.0 + READING_TOLERANCE
        if abs(c.F_m_N) > over * envelope or c.v_mps > over * v_max \
                or c.omega_m_radps > over * self.cfg.motor.max_speed_radps:
            return None
        if abs(c.F_m_N) > (1.0 + ROUNDING) * envelope:
            c = c.with_force(math.copysign(envelope, c.F_m_N))
        if c.v_mps > (1.0 + ROUNDING) * v_max:
            c = c.with_speed(v_max)
        return c

    # -- status -------------------------------------------------------------------------------
    def status(self, now: float) -> Status:
        recent = sorted(m for m, t in self.faults.items() if now - t <= FAULT_HOLD_S)
        if self.reference is None:
            level, message = "warn", "computing the reference plan"
        elif self.fallback_active:
            level, message = "warn", "fallback: " + self.fallback_reason
        else:
            level, message = "ok", "following the latest plan"
        if recent:
            level = "error" if any(m.startswith("replan failed") for m in recent) else "warn"
            message = "; ".join([message] + recent)
        plan_age = now - self.plan_stamp_s if self.plan is not None else math.inf
        values = {"replans": self.replans, "replan_failures": self.replan_failures,
                  "fallback_active": self.fallback_active, "fallbacks": self.fallbacks,
                  "plan_age_s": plan_age, **self.input_ages(now), **self.last_solve,
                  "derate": self.derate, "derated_setpoints": self.derated_setpoints,
                  "faults": " | ".join(recent)}
        if self.estimator is not None:
            values.update(self.estimator.summary(), estimator_frozen=self.estimator.frozen)
        values["laps_done"] = self.laps_done
        if self.consumption is not None:        # drawn / planned, a race on one budget
            values["energy_scale"] = self.consumption.scale
        values["speed_cap_mps"] = 0.0 if self.speed_cap is None else self.speed_cap.cap_mps
        if self.stint is not None:             # the stint plan the replans end on
            values.update(stint_plans=self.stint_plans, stint_first_lap=self.stint.first_lap,
                          stint_lap_times_s=",".join(f"{t:.3f}" for t in self.stint.lap_times_s),
                          stint_energy_J=",".join(f"{e:.0f}" for e in self.stint.energy_J),
                          stint_solve_time_s=self.stint.solve_time_s)
            if self.stint_planned_from_s is not None:
                values["stint_planned_from_s"] = plan_stamp_key(self.stint_planned_from_s)
        return Status(stamp_s=now, name="lap_planner: planner", level=level, message=message,
                      values={k: (f"{v:.6g}" if isinstance(v, float) else v)
                              for k, v in values.items()})

"""``lap-planner replay LOG --compare``: a regression check of this planner against a race.

The recorded inputs (track position, battery, temperatures, race control's speed caps) are
fed in stamp order to this version's ``OnlinePlanner``; wherever the recorded planner
published a plan it re-plans (synchronously) from the state at that plan's stamp (the time
of the state it was planned from) and takes the plan into use when the recorded one was; its
setpoint is computed at every recorded setpoint's stamp and position and compared with the
recorded one. A plan whose state precedes the log's first position (a log that begins late)
is skipped, and setpoints are compared from the first reproduced replan on, but for those
stamped from the instant a plan was taken into use or race control changed its cap to one
setpoint period after it (the recorded planner may have sent them from the plan or cap
before or after: every large difference of a run that passes and one that did not was one of
them; one such setpoint 35 m/s apart is 0.37 m/s rms over a 9,000-setpoint race). Each
replan uses the loss scales the recorded planner's estimator reported last before the replan
started (its status; the one published with the plan comes a slow replan's whole duration
later), the speed cap its state
had (``planned_speed_cap`` of the status: a cap stamped before the replan started may have
reached a busy planner after it), and the node temperatures and battery energy the
recorded plan starts from (its first node is the state it was planned from), so the
regression check compares planners, not two runs of a filter or of input delivery at
slightly different moments (near a binding limit either moves a braking point). No ROS
traffic: the log is only read (``bag.check_log`` first: a damaged or undecodable log is exit
2, not a regression). A race planned as a stint (``--stint``) has its stint plans made again
from the states they were made from (``stint_planned_from_s`` of the status; older logs are
replayed without them; "-inf": the grid state's, before the start) and taken into use when
the recorded ones were; each replan plans with the stint plan in use when it started.
"""

from __future__ import annotations

import bisect
import collections
import dataclasses
import math

import numpy as np

from lap_msgs_py import topics
from lap_planner.core.errors import ConfigError, LapPlannerError
from lap_planner.core.online import GRID_S, OnlinePlanner, plan_stamp_key
from lap_planner.core.estimation import LossEstimator
from lap_planner.core.models.battery import RaceEnergy
from lap_planner.core.params import Config
from lap_planner.core.race_control import parse_cap
from lap_planner.core.receding import Replanner
from lap_planner.ros.log_analysis import RaceLog, read_log

# what "the same setpoints" means: RMS differences [N], [m/s], largest ratio difference
TOLERANCE = {"F_m_N_rms": 150.0, "v_mps_rms": 0.3, "gamma_max": 0.01}


def compare_setpoints(path, cfg: Config, progress=lambda msg: None) -> dict:
    replanner = Replanner(cfg)
    events = _events(read_log(path, RaceEnergy.of(cfg).capacity_J,
                                  replanner.lap_length_m))
    if not any(kind == "plan" for _, kind, _ in events) or not any(
            kind == "setpoint" for _, kind, _ in events):
        raise ConfigError(f"{path}: no replans and setpoints of a planner to compare with; "
                          "allowed: a log of a race (lap-planner race)")
    core = OnlinePlanner(cfg=cfg, lap_length_m=replanner.lap_length_m,
                         v_max_at=replanner.v_max_at, track_v_max_at=replanner.track_v_max_at)
    progress("compare: reference plan")
    core.accept_reference(replanner.reference())
    diffs = []
    replans = failures = skipped = stints = stint_failures = 0
    seen_plan = False           # before its first replan the recorded planner was starting up
    handover_s = cap_change_s = -math.inf
    period = 1.0 / cfg.planner.setpoint_rate_hz
    at_handover = 0
    # (time, measured state) over the last 300 s: a stint plan on a busy machine arrives up
    # to a minute after the state it was made from
    states = collections.deque(maxlen=15000)
    stints_taken = []           # (time taken into use, its targets): a replan plans with
    # the stint plan in use when it started (one that came during a slow replan is not its)
    for now, kind, item in events:
        if kind == "position":
            core.on_position(item, now)
            states.append((now, core.state(now)))
        elif kind == "battery":
            core.on_battery(item, now)
        elif kind == "temperature":
            core.on_temperature(item, now)
        elif kind == "speed_cap":
            core.on_speed_cap(item, now)
            cap_change_s = now
        elif kind == "stint":       # a stint plan, made again from the state it was made
            planned_from, laps, learnt = item                                    # from
            state = (replanner.grid_state() if planned_from == GRID_S    # before the start
                     else _state_at(states, planned_from, learnt, replanner.lap_length_m))
            if state is None:
                continue
            try:
                core.accept_stint(replanner.stint(state, laps), planned_from)
                stints_taken.append((now, core.stint))
                stints += 1
            except LapPlannerError:
                stint_failures += 1
        elif kind == "plan":
            planned_from, learnt, recorded, cap = item     # the state the plan started at
            state = _state_at(states, planned_from, learnt, replanner.lap_length_m)
            if state is None:       # planned from a state the log does not hold (it begins
                skipped += 1        # later): not reproducible, and nothing to compare yet
                continue
            seen_plan = True
            if cap is not UNKNOWN:      # ... the speed cap its state had (race control's
                state = dataclasses.replace(state, speed_cap=cap)   # may have come later)
            if recorded is not None:    # ... and the temperatures and energy it started from
                state = dataclasses.replace(state, theta_degC=recorded.theta_degC[:, 0].copy(),
                                            energy_J=float(recorded.E_b_J[0]))
            previous = core.plan if core.plan is not None else core.reference
            stint = next((targets for taken, targets in reversed(stints_taken)
                          if taken <= planned_from + 1e-9), None)
            try:
                plan = replanner.replan(state, previous, core.reference, stint)
                if plan is not None:             # None: past the flag, nothing to plan
                    core.accept_plan(plan, now, 0.0)
                    replans += 1
                    handover_s = now
            except LapPlannerError as exc:
                core.replan_failed(str(exc), now)
                failures += 1
            if replans % 10 == 0:
                progress(f"compare: {replans} replans")
        elif kind == "setpoint" and seen_plan:
            new = core.setpoint(now, item.s_m)           # where the recorded one was taken
            if any(-1e-6 < now - t < period + 1e-6 for t in (handover_s, cap_change_s)):
                at_handover += 1    # a plan taken into use or race control's cap changed at
                continue            # most a period ago: the recorded one may be before or after
            diffs.append((new.F_m_N - item.F_m_N, new.v_mps - item.v_mps,
                          new.gamma - item.gamma, now))
    d = np.array(diffs).reshape(-1, 4)
    if not len(d):
        raise ConfigError(f"{path}: no setpoints on {topics.SETPOINT} after a replan it can "
                          "reproduce; allowed: a log of a race (lap-planner race)")
    rms = np.sqrt(np.mean(d[:, :3] ** 2, axis=0))
    worst = int(np.argmax(np.abs(d[:, 0])))
    report = {"setpoints": int(len(d)), "replans": replans, "stint_plans": stints,
              "stint_failures": stint_failures, "replan_failures": failures,
              "replans_not_reproducible": skipped, "setpoints_at_handover": at_handover,
              "F_m_N_rms": float(rms[0]), "F_m_N_max": float(abs(d[worst, 0])),
              "F_m_N_max_at_s": float(d[worst, 3]),
              "v_mps_rms": float(rms[1]), "v_mps_max": float(np.max(np.abs(d[:, 1]))),
              "gamma_max": float(np.max(np.abs(d[:, 2]))), "tolerance": TOLERANCE}
    report["within_tolerance"] = all(report[k] <= v and not math.isnan(report[k])
                                     for k, v in TOLERANCE.items())
    return report


UNKNOWN = object()        # a plan whose status does not say what cap it kept (an older log)


def _state_at(states, planned_from: float, learnt: dict, lap_length_m: float):
    """The measured state at ``planned_from`` (the latest at or before it, dead-reckoned to
    it, as live) with what the recorded planner had learnt then (``learnt``: its loss
    scales and consumption scale, where its status said them); None before the log's first
    state."""
    before = [(t, st) for t, st in states if st is not None and t <= planned_from + 1e-9]
    if not before:
        return None
    t, state = before[-1]
    return dataclasses.replace(state, **learnt,
                               s_m=(state.s_m + state.v_mps * (planned_from - t)) % lap_length_m)


def _cap_or_unknown(text: str):
    try:
        return parse_cap(text)
    except ValueError:
        return UNKNOWN


def _events(log: RaceLog):
    """The log's inputs, plans and setpoints in the order the planner saw them: sensors and
    setpoints at their stamps (the log time is the recorder's, which lags); a replan when
    the planner took it into use, which the status it published then says (its
    ``planned_from_s`` is the plan's stamp, the time of the state it was planned from)."""
    # at one stamp: the position last of the inputs (a state is taken at each position, with
    # the temperatures and energy of its instant: the first one, at 0 s, is a stint's state);
    # a setpoint after them if it was taken at that position, else before them all (the
    # planner had the position before, dead-reckoned, and the sensors' readings before: in
    # lockstep nearly always so, the clock's tick reaching the planner before the sensors of
    # its instant; under a speed cap a setpoint drives or coasts on the measured speed, 5 kN
    # apart, and the motor protection reads the temperatures)
    order = {"battery": 0, "temperature": 0, "speed_cap": 0, "position": 1, "stint": 2,
             "plan": 2, "setpoint": 3}
    position_s = {r.item.stamp_s: r.item.s_m for r in log.records
                  if r.topic == topics.TRACK_POSITION}
    events, plans, accepted, caps, learnt_at, stints = [], [], {}, {}, [], {}

    def add(stamp: float, kind: str, item, rank: int | None = None) -> None:
        events.append((stamp, order[kind] if rank is None else rank, kind, item))

    for r in log.records:
        if r.topic == topics.TRACK_POSITION:
            add(r.item.stamp_s, "position", r.item)
        elif r.topic == topics.BATTERY:
            add(r.item.stamp_s, "battery", r.item)
        elif r.topic.startswith(topics.MOTOR_TEMPERATURE_PREFIX):
            add(r.item.stamp_s, "temperature", r.item)
        elif r.topic == topics.SPEED_CAP:                # race control's cap (or None)
            stamp, cap = r.item
            add(stamp, "speed_cap", cap)
        elif r.topic == topics.PLAN:
            plans.append(r.item)                  # (stamp, the plan, if decoded)
        elif r.topic == topics.SETPOINT:
            stamp, cmd = r.item
            taken_there = position_s.get(stamp, cmd.s_m) == cmd.s_m
            add(stamp, "setpoint", cmd, None if taken_there else -1)
        elif r.topic == topics.DIAGNOSTICS:
            for st in r.item:
                learnt = {}
                scales = LossEstimator.from_status(st.values)
                if scales is not None:
                    learnt["loss_scale"] = tuple(map(float, scales[0]))
                if "energy_scale" in st.values:
                    learnt["energy_scale"] = float(st.values["energy_scale"])
                if learnt:
                    learnt_at.append((st.stamp_s, learnt))
                if "stint_planned_from_s" in st.values:           # logs since 2026-12-20
                    stints.setdefault(st.values["stint_planned_from_s"], (
                        st.stamp_s, len(st.values["stint_lap_times_s"].split(","))))
                if "planned_from_s" in st.values:
                    accepted.setdefault(st.values["planned_from_s"], st.stamp_s)
                    if "planned_speed_cap" in st.values:      # logs since 2026-12-20
                        caps.setdefault(st.values["planned_from_s"],
                                        _cap_or_unknown(st.values["planned_speed_cap"]))
    learnt_at.sort(key=lambda e: e[0])
    stamps = [t for t, _ in learnt_at]

    def learnt_by(t: float) -> dict:
        # what the estimators had when a replan started (their last status before: within
        # the status period; a slow replan sees the filter learn on meanwhile)
        k = bisect.bisect_right(stamps, t + 1e-9) - 1
        return learnt_at[k][1] if k >= 0 else {}

    for planned_from, recorded in plans:    # the reference plan has no status: not a replan
        key = plan_stamp_key(planned_from)
        if key in accepted:
            add(accepted[key], "plan", (planned_from, learnt_by(planned_from), recorded,
                                        caps.get(key, UNKNOWN)))
    for key, (taken_s, laps) in stints.items():
        add(taken_s, "stint", (float(key), laps, learnt_by(float(key))))
    events.sort(key=lambda e: e[:2])
    return [(stamp, kind, item) for stamp, _, kind, item in events]

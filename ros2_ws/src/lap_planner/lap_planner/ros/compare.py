"""``lap-planner replay LOG --compare``: a regression check of this planner against a race.

The recorded inputs (track position, battery, temperatures) are fed in log order to this
version's ``OnlinePlanner``; it re-plans (synchronously) wherever the recorded planner
published a plan, and its setpoint is computed at every recorded setpoint's stamp and
compared with the recorded one. No ROS traffic: the log is only read.
"""

from __future__ import annotations

import math

import numpy as np

from lap_msgs_py import convert, topics
from lap_planner.core.errors import LapPlannerError
from lap_planner.core.online import OnlinePlanner
from lap_planner.core.params import Config
from lap_planner.core.receding import Replanner
from lap_planner.ros.bag import deserialize, iter_log

# what "the same setpoints" means: RMS differences [N], [m/s], largest ratio difference
TOLERANCE = {"F_m_N_rms": 500.0, "v_mps_rms": 1.0, "gamma_max": 0.01}


def compare_setpoints(path, cfg: Config, progress=lambda msg: None) -> dict:
    replanner = Replanner(cfg)
    core = OnlinePlanner(cfg=cfg, lap_length_m=replanner.lap_length_m,
                         v_max_at=replanner.v_max_at)
    progress("compare: reference plan")
    core.accept_reference(replanner.reference())
    diffs = []
    replans = failures = 0
    seen_plan = False           # before its first plan the recorded planner had none to follow
    for m in iter_log(path):
        if m.topic == topics.TRACK_POSITION:
            p = convert.track_position_from_msg(deserialize(m))
            core.on_position(p, p.stamp_s)
        elif m.topic == topics.BATTERY:
            b = convert.battery_from_msg(deserialize(m), cfg.battery.energy_budget_J)
            core.on_battery(b, b.stamp_s)
        elif m.topic.startswith(topics.MOTOR_TEMPERATURE_PREFIX):
            t = convert.temperature_from_msg(deserialize(m))
            core.on_temperature(t, t.stamp_s)
        elif m.topic == topics.PLAN:
            seen_plan = True
            now = m.log_time_ns * 1e-9
            state = core.state(now)
            if state is None:
                continue
            previous = core.plan if core.plan is not None else core.reference
            try:
                core.accept_plan(replanner.replan(state, previous, core.reference), now, 0.0)
                replans += 1
            except LapPlannerError as exc:
                core.replan_failed(str(exc), now)
                failures += 1
            if replans % 10 == 0:
                progress(f"compare: {replans} replans")
        elif m.topic == topics.SETPOINT and seen_plan:
            stamp, old = convert.setpoint_from_msg(deserialize(m))
            new = core.setpoint(stamp)
            diffs.append((new.F_m_N - old.F_m_N, new.v_mps - old.v_mps, new.gamma - old.gamma))
    d = np.array(diffs).reshape(-1, 3)
    if not len(d):
        raise LapPlannerError(f"{path}: no setpoints recorded on {topics.SETPOINT}")
    rms = np.sqrt(np.mean(d ** 2, axis=0))
    report = {"setpoints": int(len(d)), "replans": replans, "replan_failures": failures,
              "F_m_N_rms": float(rms[0]), "F_m_N_max": float(np.max(np.abs(d[:, 0]))),
              "v_mps_rms": float(rms[1]), "v_mps_max": float(np.max(np.abs(d[:, 1]))),
              "gamma_max": float(np.max(np.abs(d[:, 2]))), "tolerance": TOLERANCE}
    report["within_tolerance"] = all(report[k] <= v and not math.isnan(report[k])
                                     for k, v in TOLERANCE.items())
    return report

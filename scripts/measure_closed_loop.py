"""The closed loop in one process, without ROS: the plant (``core.simulation``), the planner's
supervision (``core.online.OnlinePlanner``) and its replans and stint plans solved at once,
synchronously (no latency), at a fixed replan period of simulated time. What a rule of the
planner is worth on the plant, free of the machine's load; the README's "in-process loop"
figures come from it.

    .venv/bin/python scripts/measure_closed_loop.py --laps 2 --replan-period-s 2.5 --no-stint
    .venv/bin/python scripts/measure_closed_loop.py --laps 4 --stint-energy-mj 36
    .venv/bin/python scripts/measure_closed_loop.py --laps 3 --set planner.estimate_losses=false

``--set KEY=VALUE`` (repeatable) overrides one dotted config setting, written as for
``lap-planner sweep`` (``core.sweep.parse_axis``) with one value;
``--model REPORT.json`` plans with the model an identification report fitted
(``identify.model_overrides``, e.g. docs/identification_table/identification.json);
``--trace FILE.csv`` writes the car at every setpoint beside the stint plan in use (where a
lap loses its time and its energy against the plan: how the safe commands between a plan's
nodes on the last lap were found).

Prints each stint plan as it is made (its laps' times and energies, the battery and the
consumption scale then) and one JSON line at the end: lap times, energy drawn
per lap, the least energy the battery held and what was left, the plant's hottest nodes, the
mechanical brakes' work (all of it, and the drive they took while the motors drove), the
p95 after lap 1 of |the plan in use's prediction for now - the measured temperature| per node
(as the race's ``prediction_error_degC``, but with every replan taken at once).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from lap_planner.core.errors import LapPlannerError
from lap_planner.core.identify import model_overrides
from lap_planner.core.online import OnlinePlanner
from lap_planner.core.params import NODE_NAMES, load_config, with_overrides
from lap_planner.core.receding import Replanner
from lap_planner.core.simulation import Simulation
from lap_planner.core.sweep import parse_axis
from lap_planner.core.track import load_track


def stint_at(targets, lap: int, s_m: float) -> tuple[float, float]:
    """The stint plan's time into lap ``lap`` at lap position ``s_m`` (its speeds' lethargy
    by the trapezoid) and its battery there; NaN past its laps."""
    k = lap - targets.first_lap
    if not 0 <= k < targets.laps:
        return math.nan, math.nan
    grid = np.append(targets.s_m, targets.lap_length_m)
    inv = 1.0 / np.maximum(targets.v_mps[k], 0.1)
    t = np.concatenate([[0.0], np.cumsum(0.5 * (inv[1:] + inv[:-1]) * np.diff(grid))])
    return float(np.interp(s_m, grid, t)), float(np.interp(s_m, grid, targets.E_b_J[k]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=int, default=2)
    ap.add_argument("--track", default="short")
    ap.add_argument("--stint-energy-mj", type=float, default=0.0,
                    help="one budget for the race (default: a budget per lap)")
    ap.add_argument("--replan-period-s", type=float, default=None,
                    help="simulated seconds between replans (default planner.replan_period_s)")
    ap.add_argument("--no-stint", action="store_true", help="the long-run rule, no stint plans")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a dotted config setting (repeatable)")
    ap.add_argument("--config", metavar="FILE", help="YAML config (default: the packaged one)")
    ap.add_argument("--model", metavar="REPORT.json",
                    help="plan with the model of this identification report")
    ap.add_argument("--trace", metavar="FILE.csv",
                    help="write the car's lap, position, time, speed, battery and commanded "
                         "force at every setpoint, with the latest stint plan's time and "
                         "battery at the same position")
    a = ap.parse_args()
    over = {"track.name": a.track}
    if a.model:
        try:
            over.update(model_overrides(json.loads(Path(a.model).read_text())))
        except (OSError, ValueError, KeyError) as exc:
            ap.error(f"--model {a.model}: {exc}")
    for item in a.set:
        try:
            axis = parse_axis(item)
        except LapPlannerError as exc:
            ap.error(str(exc))
        if len(axis.values) != 1:
            ap.error(f"--set {item}: allowed: KEY=VALUE, one value")
        over[axis.key] = axis.values[0]
    if not a.no_stint:
        over["planner.stint_laps"] = a.laps
    if a.stint_energy_mj > 0:
        over["battery.stint_budget_J"] = a.stint_energy_mj * 1e6
    try:
        cfg = with_overrides(load_config(a.config), over)
    except LapPlannerError as exc:
        ap.error(str(exc))
    period = a.replan_period_s or cfg.planner.replan_period_s
    t0 = time.perf_counter()
    r = Replanner(cfg)
    ref = r.reference()
    r.fix_ratio(ref.design_ratio)
    core = OnlinePlanner(cfg=cfg, lap_length_m=r.lap_length_m, v_max_at=r.v_max_at,
                         track_v_max_at=r.track_v_max_at)
    core.accept_reference(ref)
    sim = Simulation(cfg, load_track(cfg.track.name, cfg.track.ds_m,
                                     cfg.track.curvature_smoothing_m))
    every = max(1, round(1.0 / (cfg.planner.setpoint_rate_hz * cfg.simulator.step_s)))
    cmd, last_replan, stint_lap, steps = None, -np.inf, -1, 0
    misses = {n: [] for n in NODE_NAMES}    # |the plan in use's prediction - measured|, lap 2 on
    trace = open(a.trace, "w") if a.trace else None
    if trace:
        trace.write("lap,s_m,t_s,v_mps,E_b_J,F_cmd_N,stint_t_s,stint_E_b_J\n")
    while sim.completed_laps < a.laps:
        out = sim.step(cmd)
        now, steps = sim.state.t_s, steps + 1
        if out.position is not None:
            core.on_position(out.position, now)
        if out.battery is not None:
            core.on_battery(out.battery, now)
        for reading in out.temperatures:
            core.on_temperature(reading, now)
            if sim.completed_laps >= 1 and math.isfinite(reading.degC):
                plan = core.plan if core.plan is not None else core.reference
                predicted = plan.sample(sim.lap_position_m)["theta_degC"]
                misses[reading.node].append(
                    abs(float(predicted[NODE_NAMES.index(reading.node)]) - reading.degC))
        state = core.state(now)
        if state is not None and not a.no_stint and stint_lap < core.laps_done < a.laps:
            stint_lap = core.laps_done
            targets = r.stint(state, a.laps - core.laps_done)
            core.accept_stint(targets, now)
            print(f"t {now:7.2f} s: stint plan from lap {targets.first_lap + 1}: "
                  + ", ".join(f"{x:.2f}" for x in targets.lap_times_s) + " s; "
                  + ", ".join(f"{e / 1e6:.2f}" for e in targets.energy_J) + " MJ; battery "
                  f"{state.energy_J / 1e6:.2f} MJ, energy scale {state.energy_scale:.3f}",
                  flush=True)
        if state is not None and now - last_replan >= period and not core.race_over():
            last_replan = now
            previous = core.plan if core.plan is not None else core.reference
            try:
                plan = r.replan(state, previous, core.reference, core.stint)
                if plan is not None:             # None: past the flag, nothing to plan
                    core.accept_plan(plan, now, 0.0, planned_from_s=now)
            except LapPlannerError as exc:
                core.replan_failed(str(exc), now)
                print(f"t {now:7.2f} s: replan failed: {exc}", flush=True)
        if steps % every == 0:
            cmd = core.setpoint(now)
            if trace and core.stint is not None:
                lap, s_m = sim.completed_laps, sim.lap_position_m
                t_plan, e_plan = stint_at(core.stint, lap, s_m)
                trace.write(f"{lap},{s_m:.2f},{now:.3f},{sim.state.v_mps:.3f},"
                            f"{sim.state.energy_J:.0f},{cmd.F_m_N:.1f},{t_plan:.3f},"
                            f"{e_plan:.0f}\n")
    print(json.dumps({
        "laps_s": [round(lap.lap_time_s, 3) for lap in sim.laps],
        "total_s": round(sum(lap.lap_time_s for lap in sim.laps), 3),
        "energy_used_MJ": [round(lap.energy_used_J / 1e6, 3) for lap in sim.laps],
        "min_energy_MJ": round(sim.energy_min_J / 1e6, 3),
        "end_energy_MJ": round(sim.state.energy_J / 1e6, 3),
        "plant_max_degC": sim.plant_max_degC.round(2).tolist(),
        "prediction_error_p95_degC": {n: round(float(np.percentile(e, 95)), 2) if e else None
                                      for n, e in misses.items()},
        "energy_scale": None if core.consumption is None else round(core.consumption.scale, 4),
        "brakes_MJ": round(sim.brake_J / 1e6, 3),
        "drive_into_brakes_MJ": round(sim.brake_driving_J / 1e6, 3),
        "wall_s": round(time.perf_counter() - t0, 1)}))


if __name__ == "__main__":
    main()

"""The closed loop in one process, without ROS: the plant (``core.simulation``), the planner's
supervision (``core.online.OnlinePlanner``) and its replans and stint plans solved at once,
synchronously (no latency), at a fixed replan period of simulated time. What a rule of the
planner is worth on the plant, free of the machine's load; the README's "in-process loop"
figures come from it.

    .venv/bin/python scripts/measure_closed_loop.py --laps 2 --replan-period-s 2.5 --no-stint
    .venv/bin/python scripts/measure_closed_loop.py --laps 4 --stint-energy-mj 36

Prints each stint plan as it is made and one JSON line at the end: lap times, energy drawn
per lap, the least energy the battery held and what was left, the plant's hottest nodes.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from lap_planner.core.errors import LapPlannerError
from lap_planner.core.online import OnlinePlanner
from lap_planner.core.params import load_config, with_overrides
from lap_planner.core.receding import Replanner
from lap_planner.core.simulation import Simulation
from lap_planner.core.track import load_track


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=int, default=2)
    ap.add_argument("--track", default="short")
    ap.add_argument("--stint-energy-mj", type=float, default=0.0,
                    help="one budget for the race (default: a budget per lap)")
    ap.add_argument("--replan-period-s", type=float, default=None,
                    help="simulated seconds between replans (default planner.replan_period_s)")
    ap.add_argument("--no-stint", action="store_true", help="the long-run rule, no stint plans")
    a = ap.parse_args()
    over = {"track.name": a.track}
    if not a.no_stint:
        over["planner.stint_laps"] = a.laps
    if a.stint_energy_mj > 0:
        over["battery.stint_budget_J"] = a.stint_energy_mj * 1e6
    cfg = with_overrides(load_config(None), over)
    period = a.replan_period_s or cfg.planner.replan_period_s
    t0 = time.perf_counter()
    r = Replanner(cfg)
    ref = r.reference()
    r.fix_ratio(ref.design_ratio)
    core = OnlinePlanner(cfg=cfg, lap_length_m=r.lap_length_m, v_max_at=r.v_max_at)
    core.accept_reference(ref)
    sim = Simulation(cfg, load_track(cfg.track.name, cfg.track.ds_m,
                                     cfg.track.curvature_smoothing_m))
    every = max(1, round(1.0 / (cfg.planner.setpoint_rate_hz * cfg.simulator.step_s)))
    cmd, last_replan, stint_lap, steps = None, -np.inf, -1, 0
    while sim.completed_laps < a.laps:
        out = sim.step(cmd)
        now, steps = sim.state.t_s, steps + 1
        if out.position is not None:
            core.on_position(out.position, now)
        if out.battery is not None:
            core.on_battery(out.battery, now)
        for reading in out.temperatures:
            core.on_temperature(reading, now)
        state = core.state(now)
        if state is not None and not a.no_stint and stint_lap < core.laps_done < a.laps:
            stint_lap = core.laps_done
            targets = r.stint(state, a.laps - core.laps_done)
            core.accept_stint(targets, now)
            print(f"t {now:7.2f} s: stint plan from lap {targets.first_lap + 1}: "
                  + ", ".join(f"{x:.2f}" for x in targets.lap_times_s) + " s", flush=True)
        if state is not None and now - last_replan >= period and not core.race_over():
            last_replan = now
            previous = core.plan if core.plan is not None else core.reference
            try:
                core.accept_plan(r.replan(state, previous, core.reference, core.stint), now,
                                 0.0, planned_from_s=now)
            except LapPlannerError as exc:
                core.replan_failed(str(exc), now)
                print(f"t {now:7.2f} s: replan failed: {exc}", flush=True)
        if steps % every == 0:
            cmd = core.setpoint(now)
    print(json.dumps({
        "laps_s": [round(lap.lap_time_s, 3) for lap in sim.laps],
        "total_s": round(sum(lap.lap_time_s for lap in sim.laps), 3),
        "energy_used_MJ": [round(lap.energy_used_J / 1e6, 3) for lap in sim.laps],
        "min_energy_MJ": round(sim.energy_min_J / 1e6, 3),
        "end_energy_MJ": round(sim.state.energy_J / 1e6, 3),
        "plant_max_degC": sim.plant_max_degC.round(2).tolist(),
        "energy_scale": None if core.consumption is None else round(core.consumption.scale, 4),
        "wall_s": round(time.perf_counter() - t0, 1)}))


if __name__ == "__main__":
    main()

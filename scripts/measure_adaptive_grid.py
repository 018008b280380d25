"""Measure the adaptive grid of ``core.grid`` against the uniform one (README, "An adaptive
grid"): Algorithm 1 on each, the lap times, the nodes of each refinement round and the wall
times (``lap-planner solve --grid adaptive`` solves the same way).

Each result is checked by a re-integration on a uniform 1 m grid with speed, motor speed and
power linear between nodes (lap time = sum ds / v; the network with the exact losses).

Usage: .venv/bin/python scripts/measure_adaptive_grid.py [track] [ds_m] [scenario ...];
prints one JSON line per scenario and grid.
"""

import json
import sys
import time

import numpy as np

from lap_planner.core.grid import GRIDS
from lap_planner.core.models import thermal as tn
from lap_planner.core.params import load_config
from lap_planner.core.scp import reintegrate, solve_lap
from lap_planner.core.track import load_track


def fine_check(track, cfg, result):
    """Lap time [s] (speed linear between nodes) and temperatures re-integrated on a uniform
    1 m grid (inputs linear: ``scp.reintegrate``) against the plan's."""
    s = np.arange(int(round(track.length_m))) * (track.length_m / round(track.length_m))
    at_nodes = reintegrate(track, cfg, result, "linear")
    return dict(fine_lap_time_s=float(np.sum(np.diff(np.append(s, track.length_m))
                                             / track.at(result.solution.profile.v_mps, s))),
                max_dT_plan_fine_degC=float(np.max(np.abs(at_nodes - result.temperatures_degC))),
                fine_margin_to_limit_degC=float(np.min(tn.limits_degC(cfg.thermal)
                                                       - at_nodes.max(axis=1))))


def main() -> None:
    args = sys.argv[1:]
    name = args[0] if args else "le_mans"
    ds = float(args[1]) if len(args) > 1 else 10.0
    scenarios = args[2:] or ["long-run", "cold-start"]
    cfg = load_config()
    fine = load_track(name, ds)
    for thermal in scenarios:
        t0 = time.perf_counter()
        uniform = solve_lap(fine, cfg, thermal)
        wall_u = time.perf_counter() - t0
        print(json.dumps(dict(grid="uniform", scenario=thermal, nodes=fine.n_points,
                              lap_time_s=uniform.solution.lap_time_s, wall_s=wall_u,
                              **fine_check(fine, cfg, uniform))), flush=True)
        t0 = time.perf_counter()
        gridded = GRIDS["adaptive"].solve(fine, cfg, thermal)
        wall = time.perf_counter() - t0
        track, result, nodes = gridded.track, gridded.result, list(gridded.nodes_per_round)
        print(json.dumps(dict(grid="adaptive", scenario=thermal, nodes_per_round=nodes,
                              lap_time_s=result.solution.lap_time_s,
                              lap_time_vs_uniform=result.solution.lap_time_s
                              / uniform.solution.lap_time_s - 1.0,
                              wall_s=wall, wall_ratio_to_uniform=wall / wall_u,
                              **fine_check(track, cfg, result))), flush=True)


if __name__ == "__main__":
    main()

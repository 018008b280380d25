"""Measure an adaptive grid for Algorithm 1 (issue: "fewer nodes where nothing happens").

The grid keeps a subset of the nodes of the uniform grid at ds (``Track.on_grid``), so that
corners and braking points are resolved exactly as on the uniform grid. A run of nodes is
merged into one cell while the cell is at most MAX_CELL_M long, the motor force varies over it
by at most FORCE_TOL of the lap's largest |F_m|, and merging loses at most LAP_TOL of the lap
time per metre of cell (sum of ds_k (max dt/ds - dt/ds_k) over the run: the lap time (1)
charges a cell the lethargy of its first node). Refine-and-resolve: the first grid comes from
Problem 2 on the uniform grid; after Algorithm 1 on it, the rule is checked again on its
solution interpolated onto the uniform grid and the nodes it needs are put back, until none.

Each result is checked by a re-integration on a uniform 1 m grid with speed, motor speed and
power linear between nodes (lap time = sum ds / v; the network with the exact losses).

Usage: .venv/bin/python scripts/measure_adaptive_grid.py [track] [ds_m] [scenario ...];
prints one JSON line per scenario and grid.
"""

import json
import sys
import time

import numpy as np

from lap_planner.core.models import thermal as tn
from lap_planner.core.ocp import solve_problem2
from lap_planner.core.params import load_config
from lap_planner.core.scp import reintegrate, solve_lap
from lap_planner.core.track import load_track

MAX_CELL_M, FORCE_TOL, LAP_TOL = 200.0, 0.1, 2e-5
ROUNDS = 4


def kept_nodes(track, force, dtds, lap_time_s):
    n, cell, s = track.n_points, track.cell_m, track.s_m
    f_tol = FORCE_TOL * float(np.max(np.abs(force)))
    per_m = LAP_TOL * lap_time_s / track.length_m
    f = np.append(force, force[0])
    keep, i = [0], 0
    while i < n:
        j = i + 1
        while j < n:
            length = s[j] - s[i] + cell[j]
            run = slice(i, j + 1)
            lost = float(np.sum(cell[run] * (dtds[run].max() - dtds[run])))
            if length > MAX_CELL_M or np.ptp(f[i:j + 2]) > f_tol or lost > per_m * length:
                break
            j += 1
        if j < n:
            keep.append(j)
        i = j
    return np.asarray(keep)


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


def adaptive(fine, cfg, thermal):
    t0 = time.perf_counter()
    first = solve_problem2(fine, cfg)
    keep = kept_nodes(fine, first.profile.F_m_N, first.profile.dtds_spm, first.lap_time_s)
    nodes = []
    for _ in range(ROUNDS):
        track = fine.on_grid(fine.s_m[keep])
        result = solve_lap(track, cfg, thermal)
        nodes.append(track.n_points)
        p = result.solution.profile
        more = np.union1d(keep, kept_nodes(fine, track.at(p.F_m_N, fine.s_m),
                                           track.at(p.dtds_spm, fine.s_m),
                                           result.solution.lap_time_s))
        if more.size == keep.size:
            break
        keep = more
    return track, result, nodes, time.perf_counter() - t0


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
        track, result, nodes, wall = adaptive(fine, cfg, thermal)
        print(json.dumps(dict(grid="adaptive", scenario=thermal, nodes_per_round=nodes,
                              lap_time_s=result.solution.lap_time_s,
                              lap_time_vs_uniform=result.solution.lap_time_s
                              / uniform.solution.lap_time_s - 1.0,
                              wall_s=wall, wall_ratio_to_uniform=wall / wall_u,
                              **fine_check(track, cfg, result))), flush=True)


if __name__ == "__main__":
    main()

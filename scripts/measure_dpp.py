"""Measure the two ways of re-solving Problem 3 with a new vbar (issue: "build once and update
parameters between iterations (DPP or direct conic matrices: measure which is faster)"):

- rebuild: build the CVXPY expressions and canonicalise them again (what Algorithm 1 does);
- DPP: build once with vbar and 1/vbar as cvxpy Parameters, then only set their values.

Usage: .venv/bin/python scripts/measure_dpp.py [track] [ds_m]; prints one JSON line per way.
"""

import json
import sys
import time

import cvxpy as cp
import numpy as np

from lap_planner.core import conic, ocp
from lap_planner.core.params import load_config
from lap_planner.core.track import load_track, max_speed_profile


def main() -> None:
    track = load_track(sys.argv[1] if len(sys.argv) > 1 else "le_mans",
                       float(sys.argv[2]) if len(sys.argv) > 2 else 10.0)
    cfg = load_config()
    v_max = max_speed_profile(track, cfg.vehicle, cfg.mass_kg)
    vbar0 = ocp.solve_problem2(track, cfg).profile.v_mps
    speeds = [vbar0, 0.98 * vbar0, 0.97 * vbar0]
    opts = dict(max_iter=cfg.solver.max_iterations, tol=cfg.solver.tolerance,
                iterative_refinement=cfg.solver.iterative_refinement)

    # rebuild every time
    times = []
    for vbar in speeds:
        t0 = time.perf_counter()
        sol = ocp.solve_problem3(track, cfg, "long-run", vbar, v_max_mps=v_max)
        times.append((time.perf_counter() - t0, sol.stats.build_time_s
                      + sol.stats.compile_time_s, sol.stats.solver_time_s))
    print(json.dumps({"way": "rebuild", "n_points": track.n_points,
                      "wall_s": [round(t[0], 3) for t in times],
                      "build_and_compile_s": [round(t[1], 3) for t in times],
                      "solver_s": [round(t[2], 3) for t in times]}))

    # DPP: build once, update parameters
    vbar_p = cp.Parameter(track.n_points, pos=True, name="vbar")
    dbar_p = cp.Parameter(track.n_points, pos=True, name="dtds_bar")
    b = ocp.Builder(track=track, cfg=cfg, v_max_mps=v_max, vbar_mps=vbar_p,
                    dtds_bar_param=dbar_p)
    t0 = time.perf_counter()
    for block in ocp.problem3_blocks("long-run"):
        block(b)
    problem = cp.Problem(cp.Minimize(cp.sum(b.objective_terms)), b.constraints)
    build = time.perf_counter() - t0
    rows = []
    for vbar in speeds:
        vbar_p.value, dbar_p.value = vbar, 1.0 / vbar
        t0 = time.perf_counter()
        res = conic.solve(problem, **opts)
        rows.append((time.perf_counter() - t0, res.compile_time_s, res.solver_time_s,
                     res.status))
    print(json.dumps({"way": "dpp", "n_points": track.n_points, "is_dpp": problem.is_dpp(),
                      "build_s": round(build, 3),
                      "wall_s": [round(r[0], 3) for r in rows],
                      "compile_or_update_s": [round(r[1], 3) for r in rows],
                      "solver_s": [round(r[2], 3) for r in rows],
                      "status": [r[3] for r in rows]}))


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()

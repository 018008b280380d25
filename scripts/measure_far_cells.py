"""What the planner's far cells (``planner.near_m``, ``planner.far_ds_m``) cost and save.

From six states along the reference lap (end-windings 3 degC, windings 1 degC above it, as a
plant that runs hotter than the model puts them) a replan is made on the uniform planner
grid and on the far cells, each followed by a second replan warm-started from the first (as
online). The table gives per state the wall time of the first replan and its node count, the
planned lap time, and over the first ``--near-check-m`` of the horizon (what the car drives
before the next replans) the largest speed difference, the rms force difference and the time
difference, and the end-windings at the end of the horizon.

Usage: .venv/bin/python scripts/measure_far_cells.py [FAR_DS_M ...] (default 90); prints a
markdown table. In-process on one core; times depend on the machine.
"""

import sys
import time

import numpy as np

from lap_planner.core.params import load_config, with_overrides
from lap_planner.core.receding import Replanner
from lap_planner.core.signals import VehicleState

CHECK_M = 1200.0
HOTTER = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 3.0])


def replans(planner, states, reference):
    out = []
    for state in states:
        t0 = time.perf_counter()
        first = planner.replan(state, reference, reference)
        wall = time.perf_counter() - t0
        out.append((wall, first.d_m.size, planner.replan(state, first, reference)))
    return out


def main() -> None:
    fars = [float(x) for x in sys.argv[1:]] or [90.0]
    cfg = load_config()
    uniform = Replanner(with_overrides(cfg, {"planner.far_ds_m": 0.0}, source="uniform"))
    reference = uniform.reference()
    states = []
    for s in np.linspace(100.0, 12500.0, 6):
        p = reference.sample(s)
        states.append(VehicleState(s_m=float(s), v_mps=float(p["v_mps"]),
                                   theta_degC=np.asarray(p["theta_degC"]) + HOTTER,
                                   energy_J=float(p["E_b_J"])))
    base = replans(uniform, states, reference)
    d = np.linspace(0.0, CHECK_M, 121)
    print(f"reference lap {reference.lap_time_s:.2f} s on {uniform.track.n_points} nodes\n")
    print("| far cells [m] | start [m] | first replan [s] far / uniform | nodes | planned lap "
          f"[s] far / uniform | first {CHECK_M:g} m: max dv [m/s] | rms dF / rms F [N] | "
          "dt [s] | ew at the end [degC] far / uniform |")
    print("|---|---|---|---|---|---|---|---|---|")
    for far in fars:
        planner = Replanner(with_overrides(cfg, {"planner.far_ds_m": far}, source="far"))
        planner.fix_ratio(reference.design_ratio)
        for (wu, nu, pu), (wc, nc, pc) in zip(base, replans(planner, states, reference)):
            def on(plan, key):
                return np.interp(d, plan.d_m, getattr(plan, key))
            dv = np.max(np.abs(on(pc, "v_mps") - on(pu, "v_mps")))
            df = np.sqrt(np.mean((on(pc, "F_m_N") - on(pu, "F_m_N")) ** 2))
            f = np.sqrt(np.mean(on(pu, "F_m_N") ** 2))
            dt = on(pc, "t_s")[-1] - on(pu, "t_s")[-1]
            print(f"| {far:g} | {pu.start_m:.0f} | {wc:.2f} / {wu:.2f} | {nc} / {nu} | "
                  f"{pc.lap_time_s:.2f} / {pu.lap_time_s:.2f} | {dv:.2f} | {df:.0f} / {f:.0f} | "
                  f"{dt:+.3f} | {pc.theta_degC[5, -1]:.1f} / {pu.theta_degC[5, -1]:.1f} |")


if __name__ == "__main__":
    main()

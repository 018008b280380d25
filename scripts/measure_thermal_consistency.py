"""How well a plan's temperatures hold whatever the car does between two nodes (thermal-safety
issue: "a thermal discretisation consistent with continuous time").

For each scenario, Algorithm 1 is solved and its network integrated again on a uniform 1 m
grid (``scp.reintegrate``) with the car's inputs read between the nodes as ``linear`` (what
the planner's interpolated setpoints do) or ``held`` (each node's force until the next node);
the table gives, per node, the largest difference to the reported temperatures (the
re-simulation, ``profile.csv``) and to the plan's own (the SOCP's), and the largest
temperature of the 1 m integration against the limit.

Usage: .venv/bin/python scripts/measure_thermal_consistency.py [track ...]; prints a markdown
table.
"""

import sys

import numpy as np

from lap_planner.core.models import thermal as tn
from lap_planner.core.params import NODE_NAMES, load_config, with_overrides
from lap_planner.core.scp import reintegrate, solve_lap
from lap_planner.core.track import load_track


def fmt(values) -> str:
    return "/".join(f"{v:.2f}" for v in values)


def main() -> None:
    cfg0 = load_config()
    print("| track | car | scenario | averaged cells | reported - linear | plan - linear | "
          "reported - held | max over limit, linear [degC] |")
    print("|---|---|---|---|---|---|---|---|")
    for name in sys.argv[1:] or ["le_mans", "short"]:
        track = load_track(name, cfg0.track.ds_m)
        for car in ("fgt", "cvt"):
            cfg = with_overrides(cfg0, {"transmission.type": car})
            for thermal in ("cold-start", "long-run"):
                r = solve_lap(track, cfg, thermal)
                lin, held = (reintegrate(track, cfg, r, k) for k in ("linear", "held"))
                rep, plan = r.temperatures_degC, r.planned_temperatures_degC
                worst = lambda a, b: np.max(np.abs(a - b), axis=1)       # noqa: E731
                over = np.max(lin.max(axis=1) - tn.limits_degC(cfg.thermal))
                print(f"| {name} | {car.upper()} | {thermal} | "
                      f"{int(r.solution.profile.averaged.sum())} of {track.n_points} | "
                      f"{fmt(worst(rep, lin))} | {fmt(worst(plan, lin))} | "
                      f"{fmt(worst(rep, held))} | {over:+.2f} |", flush=True)
    print(f"\nPer node {'/'.join(NODE_NAMES)}, largest |difference| over the lap [degC].")


if __name__ == "__main__":
    main()

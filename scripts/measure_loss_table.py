"""Validate a loss table from an identification report against the default model on the plant
(README, "A loss table over the motor speed"): both drive their Algorithm 1 plan on the plant
(FGT, Le Mans, cold start and long run, dt 10 ms) and the drift per node, the battery drift,
the plan's and the plant's lap times, the Problem 3 solves and the envelope-clipped steps are
printed as a markdown table.

    .venv/bin/python scripts/measure_loss_table.py [docs/identification_table/identification.json]
"""

from __future__ import annotations

import json
import sys

from lap_planner.core import identify as idf
from lap_planner.core.params import NODE_NAMES, load_config, with_overrides
from lap_planner.core.scp import solve_lap
from lap_planner.core.track import load_track


def table_config(cfg, report: dict):
    """``cfg`` with the report's loss table and network."""
    return with_overrides(cfg, {
        "thermal.losses.speed_grid_radps": report["losses"]["speed_grid_radps"],
        **{f"thermal.losses.{n}": report["losses"][n] for n in NODE_NAMES},
        **{f"thermal.capacity_JpK.{n}": v for n, v in report["capacity_JpK"].items()},
        **{f"thermal.conductance_WpK.{e}": v for e, v in report["conductance_WpK"].items()}})


def main() -> None:
    path = sys.argv[1] if len(sys.argv) > 1 else "docs/identification_table/identification.json"
    with open(path) as f:
        report = json.load(f)
    cfg = load_config()
    track = load_track("le_mans", 10.0)
    knots = len(report["losses"]["speed_grid_radps"])
    models = {"one Q_i (default)": cfg, f"table, {knots} knots": table_config(cfg, report)}
    print("| model | scenario | " + " | ".join(NODE_NAMES) + " | battery | lap plan / plant "
          "| Problem 3 solves | clipped steps |")
    print("|---" * (len(NODE_NAMES) + 6) + "|")
    for scenario in ("cold-start", "long-run"):
        for name, c in models.items():
            lap = solve_lap(track, c, scenario)
            data, _ = idf.validate(track, c, lap, 0.01)
            drift = data["temperature_drift_degC"]
            print(f"| {name} | {scenario} | " + " | ".join(f"{drift[n]:.2f}" for n in NODE_NAMES)
                  + f" | {data['battery_drift_pct']:.2f} % | {data['lap_time_plan_s']:.2f} / "
                  f"{data['lap_time_plant_s']:.2f} s | {len(lap.history) - 1}"
                  f"{'' if lap.converged else ' (not converged)'} | "
                  f"{data['envelope_clipped_steps']} |", flush=True)


if __name__ == "__main__":
    main()

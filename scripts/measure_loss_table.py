"""Validate identified models against the default on the plant (README, "A loss table over
the motor speed"): the default config and the model of each identification report given
(``identify.model_overrides``: its loss table with any temperature factors, its pieces of
the power limit (13), its network) validate their Algorithm 1 plan on the plant
(``identify.validate``: the plan's duty cycle on the plant's motor, the thesis' way, and the
car driving the plan; FGT, Le Mans, cold start and long run, dt 10 ms); the drift per node,
the battery drift, the plan's and the driven plant's lap times, the Problem 3 solves and the
envelope-clipped steps are printed as a markdown table.

    .venv/bin/python scripts/measure_loss_table.py [REPORT.json ...]
        (default: docs/identification_table/identification.json)
"""

from __future__ import annotations

import json
import sys

from lap_planner.core import identify as idf
from lap_planner.core.params import NODE_NAMES, load_config, with_overrides
from lap_planner.core.scp import solve_lap
from lap_planner.core.track import load_track


def describe(report: dict) -> str:
    """A model's name from what its report holds."""
    knots = len(report["losses"]["speed_grid_radps"])
    pieces = len(report["motor"].get("power_pieces_c1_Nm", []))
    copper = max(report["losses"].get("temperature_coeff_perK", {"wd": 0.0}).values())
    return ", ".join(["one Q_i" if knots == 1 else f"table of {knots} knots"]
                     + ([f"{pieces} pieces of (13)"] if pieces else [])
                     + ([f"copper factor {copper:g}/K"] if copper else []))


def main() -> None:
    paths = sys.argv[1:] or ["docs/identification_table/identification.json"]
    cfg = load_config()
    models = {"default (one Q_i)": cfg}
    for path in paths:
        with open(path) as f:
            report = json.load(f)
        models[describe(report)] = with_overrides(cfg, idf.model_overrides(report))
    track = load_track("le_mans", 10.0)
    print("| model | scenario | plant | " + " | ".join(NODE_NAMES) + " | battery | lap plan / "
          "plant driven | Problem 3 solves | clipped steps |")
    print("|---" * (len(NODE_NAMES) + 7) + "|")
    for scenario in ("cold-start", "long-run"):
        for name, c in models.items():
            lap = solve_lap(track, c, scenario)
            data, _ = idf.validate(track, c, lap, 0.01)
            driven = data["driven"]
            for how, d in (("duty cycle", data), ("driven", driven)):
                drift = d["temperature_drift_degC"]
                print(f"| {name} | {scenario} | {how} | "
                      + " | ".join(f"{drift[n]:.2f}" for n in NODE_NAMES)
                      + f" | {d['battery_drift_pct']:.2f} % | {data['lap_time_plan_s']:.2f} / "
                      f"{driven['lap_time_plant_s']:.2f} s | {len(lap.history) - 1}"
                      f"{'' if lap.converged else ' (not converged)'} | "
                      f"{driven['envelope_clipped_steps']} |", flush=True)


if __name__ == "__main__":
    main()

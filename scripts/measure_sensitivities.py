"""Problem 1's sensitivities against central finite differences of two Problem 1 solves, on
any track (the tests do the short track): the energy budget's price and one node's limit's.

    .venv/bin/python scripts/measure_sensitivities.py [TRACK] [DS_M] [ENERGY_MJ] [NODE]

(default: le_mans 30 34 pm; the long run, where the energy and the magnets bind)."""

from __future__ import annotations

import sys

from lap_planner.core.params import NODE_NAMES, load_config, with_overrides
from lap_planner.core.scp import refine_with_nlp, solve_lap
from lap_planner.core.track import load_track

ENERGY_STEP_MJ, LIMIT_STEP_K = 0.25, 0.5


def main(track_name="le_mans", ds="30", energy="34", node="pm") -> None:
    track, base = load_track(track_name, float(ds)), load_config(None)
    e0, lim0 = float(energy), getattr(base.thermal.limit_degC, node)

    def nlp(e_mj, limit):
        cfg = with_overrides(base, {"battery.energy_budget_J": e_mj * 1e6,
                                    f"thermal.limit_degC.{node}": limit})
        refined = refine_with_nlp(track, cfg, solve_lap(track, cfg, "long-run"))
        return refined.nlp.lap_time_s, refined.lap.solution.sensitivities

    _, sens = nlp(e0, lim0)
    fd_e = (nlp(e0 + ENERGY_STEP_MJ, lim0)[0] - nlp(e0 - ENERGY_STEP_MJ, lim0)[0]) \
        / (2 * ENERGY_STEP_MJ)
    fd_k = (nlp(e0, lim0 + LIMIT_STEP_K)[0] - nlp(e0, lim0 - LIMIT_STEP_K)[0]) \
        / (2 * LIMIT_STEP_K)
    k = sens.limit_s_per_K[NODE_NAMES.index(node)]
    print(f"{track_name} at {ds} m, long run, {e0:g} MJ: energy {sens.energy_s_per_MJ:+.4f} "
          f"s/MJ against {fd_e:+.4f} ({100 * (sens.energy_s_per_MJ / fd_e - 1):+.2f} %); "
          f"{node} limit {k:+.4f} s/K against {fd_k:+.4f} ({100 * (k / fd_k - 1):+.2f} %)")


if __name__ == "__main__":
    main(*sys.argv[1:])

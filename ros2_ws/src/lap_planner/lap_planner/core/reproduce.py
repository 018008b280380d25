"""The thesis' case studies (section III, appendix D), run with our car and track
(``report.markdown.reproduction`` sets them next to the thesis' figures). Used by
``lap-planner reproduce`` and ``scripts/reproduce_thesis.sh``; its orderings are asserted by
the tests."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from lap_planner.core.models import thermal as tn
from lap_planner.core.params import Config, with_overrides
from lap_planner.core.scp import LapResult, solve_lap
from lap_planner.core.track import Track

NODE_LONG = {"sf": "shaft", "rt": "rotor", "pm": "magnets", "st": "stator", "wd": "windings",
             "ew": "end-windings", None: "none"}

CASES = {   # name -> (transmission, thermal, energy_J or None for the config's)
    "fgt_off": ("fgt", "off", None),
    "fgt_cold": ("fgt", "cold-start", None),
    "fgt_long": ("fgt", "long-run", None),
    "cvt_off": ("cvt", "off", None),
    "cvt_long": ("cvt", "long-run", None),
    "fgt_long_scarce": ("fgt", "long-run", 30e6),
}


def regenerated_MJ(result: LapResult) -> float:
    """Energy returned to the battery over the lap [MJ]."""
    p = result.solution.profile
    return max(0.0, float(-np.sum(np.minimum(p.P_b_W, 0.0) * p.dt_s) / 1e6))


def run_cases(track: Track, cfg: Config, progress: Callable[[str], None] | None = None
              ) -> dict[str, LapResult]:
    say = progress or (lambda msg: None)
    out = {}
    for name, (_, thermal, _) in CASES.items():
        c = case_config(cfg, name)
        out[name] = solve_lap(track, c, thermal)
        r = out[name]
        say(f"{name}: lap {r.solution.lap_time_s:.3f} s, ratio {r.solution.design_ratio:.3f}, "
            f"limiting {r.limiting_node(c)}, {len(r.history)} solves, {r.wall_time_s:.1f} s")
    return out


def case_config(cfg: Config, name: str) -> Config:
    transmission, _, energy = CASES[name]
    c = with_overrides(cfg, {"transmission.type": transmission})
    return with_overrides(c, {"battery.energy_budget_J": energy}) if energy else c


def eigenvalue_rows(cfg: Config, ds_m: float = 10.0) -> list[tuple[str, str, str]]:
    """Appendix D: the extreme eigenvalues of one step of the network map."""
    rows = []
    cases = [("our network, v = 20 m/s", cfg.thermal, 20.0),
             ("our network, v = 90 m/s", cfg.thermal, 90.0),
             ("c_pm = 9 J/K (thesis' stiff case), v = 20 m/s",
              dataclasses.replace(cfg.thermal, capacity_JpK=dataclasses.replace(
                  cfg.thermal.capacity_JpK, pm=9.0)), 20.0)]
    for label, th, v in cases:
        fe = tn.discrete_eigenvalues(th, ds_m / v, "euler")
        tr = tn.discrete_eigenvalues(th, ds_m / v, "trapezoidal")
        rows.append((label, f"{fe.real.min():+.4f} .. {fe.real.max():+.4f} "
                            f"(max modulus {np.abs(fe).max():.4f})",
                     f"{tr.real.min():+.4f} .. {tr.real.max():+.4f} "
                     f"(max modulus {np.abs(tr).max():.4f})"))
    return rows

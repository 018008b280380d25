"""The thesis' case studies (section III, appendix D), run with our car and track, as a
markdown table: thesis figure next to ours. Used by ``lap-planner reproduce`` and
``scripts/reproduce_thesis.sh``; its orderings are asserted by the tests."""

from __future__ import annotations

import dataclasses
from pathlib import Path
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
    dt = p.dtds_spm * (p.s_m[1] - p.s_m[0])
    return max(0.0, float(-np.sum(np.minimum(p.P_b_W, 0.0) * dt) / 1e6))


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


def markdown(track: Track, cfg: Config, res: dict[str, LapResult]) -> str:
    t = {k: r.solution.lap_time_s for k, r in res.items()}
    g = {k: r.solution.design_ratio for k, r in res.items()}
    lim = {k: r.limiting_node(case_config(cfg, k)) for k, r in res.items()}
    where = ""
    if lim["fgt_cold"]:
        i = tn.IDX[lim["fgt_cold"]]
        hot = np.flatnonzero(res["fgt_cold"].temperatures_degC[i]
                             >= tn.limits_degC(cfg.thermal)[i] - 0.5)
        where = (f", at its limit from s = {hot[0] * track.ds_m / 1e3:.1f} km of "
                 f"{track.length_m / 1e3:.1f} km on")
    long_iters = [h for h in res["fgt_long"].history]
    rows = [
        ("FGT cold start: thermal minus unconstrained lap time", "+2.1 s",
         f"{t['fgt_cold'] - t['fgt_off']:+.2f} s ({t['fgt_off']:.2f} -> {t['fgt_cold']:.2f})"),
        ("FGT cold start: gamma_1 unconstrained -> thermal", "4.54 -> 3.83",
         f"{g['fgt_off']:.2f} -> {g['fgt_cold']:.2f}"),
        ("FGT cold start: limiting node", "end-windings, near the lap end",
         f"{NODE_LONG[lim['fgt_cold']]}{where}"),
        ("FGT long run: thermal minus unconstrained lap time", "more than +10 s",
         f"{t['fgt_long'] - t['fgt_off']:+.2f} s"),
        ("FGT long run: gamma_1", "(not given)", f"{g['fgt_long']:.2f}"),
        ("FGT long run: limiting node", "magnets", NODE_LONG[lim["fgt_long"]]),
        ("FGT long run: regeneration per lap", "almost suppressed",
         f"{regenerated_MJ(res['fgt_long']):.2f} MJ (unconstrained: "
         f"{regenerated_MJ(res['fgt_off']):.2f} MJ)"),
        ("CVT long run: gamma_max unconstrained -> thermal", "6.5 -> 5.5",
         f"{g['cvt_off']:.2f} -> {g['cvt_long']:.2f}"),
        ("CVT long run: limiting node", "magnets", NODE_LONG[lim["cvt_long"]]),
        ("Unconstrained: CVT minus FGT lap time", "+1.12 s (FGT faster)",
         f"{t['cvt_off'] - t['fgt_off']:+.2f} s"),
        ("Thermal long run: CVT minus FGT lap time", "-1.89 s (CVT faster)",
         f"{t['cvt_long'] - t['fgt_long']:+.2f} s"),
        ("FGT long run, scarce (30 MJ) minus abundant (50 MJ) lap time", "slower",
         f"{t['fgt_long_scarce'] - t['fgt_long']:+.2f} s"),
        ("FGT long run, regeneration scarce vs abundant", "deep vs almost none",
         f"{regenerated_MJ(res['fgt_long_scarce']):.2f} MJ vs "
         f"{regenerated_MJ(res['fgt_long']):.2f} MJ"),
        ("Algorithm 1: Problem 3 solves to converge (FGT long run)", "4-6",
         f"{len(long_iters) - 1} (to max abs(v - vbar) < {cfg.algorithm.tolerance_mps:g} m/s)"),
    ]
    lines = [f"Track `{track.name}` ({track.length_m:.0f} m, {track.n_points} points, "
             f"ds = {track.ds_m:.2f} m); default cars: FGT {cfg.vehicle.mass_kg:.0f} kg / "
             f"{cfg.transmission.fgt.efficiency:.0%}, CVT "
             f"{cfg.vehicle.mass_kg + cfg.transmission.cvt.extra_mass_kg:.0f} kg / "
             f"{cfg.transmission.cvt.efficiency:.0%}, "
             f"{cfg.battery.energy_budget_J / 1e6:g} MJ unless stated.", "",
             "| finding | thesis | ours |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    lines += ["", "Algorithm 1, FGT long run, per solve (solve 0 is Problem 2):", "",
              "| solve | lap time [s] | max abs(v - vbar) [m/s] | gamma_1 | status | wall [s] |",
              "|---|---|---|---|---|---|"]
    for i, h in enumerate(long_iters):
        dv = "-" if h.dv_inf_mps is None else f"{h.dv_inf_mps:.2e}"
        lines.append(f"| {i} | {h.lap_time_s:.3f} | {dv} | {h.design_ratio:.3f} | "
                     f"{h.solver_status} | {h.solve_time_s:.2f} |")
    lines += ["", "Appendix D, one step of the network at ds = 10 m: real parts of the "
                  "eigenvalues (thesis, c_pm = 9: forward Euler down to -1.7373, trapezoid "
                  "-0.1556):", "",
              "| case | forward Euler | trapezoid |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in eigenvalue_rows(cfg)]
    lines += ["", "Wall time per case: " + ", ".join(
        f"{k} {r.wall_time_s:.1f} s" for k, r in res.items()) + "."]
    return "\n".join(lines) + "\n"


def update_readme(readme: Path, table: str, section: str = "reproduction") -> None:
    """Replace the text between the ``<!-- section:begin/end -->`` markers of ``readme``."""
    begin, end = f"<!-- {section}:begin -->", f"<!-- {section}:end -->"
    text = readme.read_text()
    if begin not in text or end not in text:
        raise ValueError(f"markers {begin} / {end} not found")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    readme.write_text(f"{head}{begin}\n{table}{end}{tail}")

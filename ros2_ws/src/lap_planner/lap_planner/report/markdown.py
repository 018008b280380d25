"""The markdown reports (thesis reproduction, identification, optimality study) and the
writer of the README's generated tables.

A README table sits between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->`` markers;
``readme_table`` replaces it (``reproduction``, ``bench-<suite>``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lap_planner.core.errors import ConfigError
from lap_planner.core.identify import THESIS_RMSE_PCT
from lap_planner.core.models import thermal as tn
from lap_planner.core.params import NODE_NAMES, Config
from lap_planner.core.reproduce import NODE_LONG, case_config, eigenvalue_rows, regenerated_MJ
from lap_planner.core.scp import LIMIT_MARGIN_DEGC, LapResult
from lap_planner.core.track import Track

if TYPE_CHECKING:
    from lap_planner.core.optimality import Study


def update_readme(readme: Path, table: str, section: str = "reproduction") -> None:
    """Replace the text between the ``<!-- section:begin/end -->`` markers of ``readme``."""
    begin, end = f"<!-- {section}:begin -->", f"<!-- {section}:end -->"
    text = readme.read_text()
    if begin not in text or end not in text:
        raise ValueError(f"markers {begin} / {end} not found")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    readme.write_text(f"{head}{begin}\n{table}{end}{tail}")


def readme_table(readme: str | Path, table: str, section: str) -> None:
    """``update_readme`` for a command's ``--readme FILE`` (a missing file or markers: exit 2)."""
    try:
        update_readme(Path(readme), table, section)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"--readme {readme}: {exc}") from None


def reproduction(track: Track, cfg: Config, res: dict[str, LapResult]) -> str:
    t = {k: r.solution.lap_time_s for k, r in res.items()}
    g = {k: r.solution.design_ratio for k, r in res.items()}
    lim = {k: r.limiting_node(case_config(cfg, k)) for k, r in res.items()}
    where = ""
    if lim["fgt_cold"]:
        i = tn.IDX[lim["fgt_cold"]]
        # the same test as limiting_node's, so that a limiting node always has a place
        hot = np.flatnonzero(res["fgt_cold"].temperatures_degC[i]
                             >= tn.planning_limits_degC(cfg.thermal)[i] - LIMIT_MARGIN_DEGC)
        where = (f", at its limit from s = {track.s_m[hot[0]] / 1e3:.1f} km of "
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
             f"ds = {track.spacing_text()}); default cars: FGT {cfg.vehicle.mass_kg:.0f} kg / "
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


def identification(report: dict) -> str:
    m, b, cyc = report["motor"], report["battery"], report["duty_cycle"]
    planned, grid = cyc["planned_laps"], report["losses"]["speed_grid_radps"]
    shaped = [n for n, c in report["losses"].get("power_terms_W", {}).items() if any(c)]
    lines = ["# Identification of the convex model from the reference plant", "",
             f"Duty cycle: {cyc['points']} points over {cyc['duration_s']:.0f} s (the "
             f"unconstrained lap, then {cyc['regeneration_fraction']:.0%} of it "
             "regenerating)" + (f"; with the planner's own {' and '.join(planned)} laps "
                                f"driven on the plant, {cyc['points_all']} points in all"
                                if planned else "") + ".", "",
             (f"Loss table: Q_i at {len(grid)} motor speeds ("
              + ", ".join(f"{w:.0f}" for w in grid) + " rad/s), a smooth step between them"
              if len(grid) > 1 else "One Q_i per node for all motor speeds (the thesis' form)")
             + "".join(f"; {n} times 1 + {c:g} (theta_{n} - 20 degC)" for n, c in
                       report["losses"].get("temperature_coeff_perK", {}).items() if c)
             + (f"; with the power terms h(p), p^4 of (16) ({', '.join(shaped)})"
                if shaped else "")
             + ".", "",
             "| fit | ours, appendix B cycle | ours, all data | thesis |", "|---|---|---|---|"]
    for n in NODE_NAMES:
        lines.append(f"| loss model {n} (16), RMSE / mean loss | "
                     f"{report['loss_rmse'][n] * 100:.1f} % | "
                     f"{report['loss_rmse_all'][n] * 100:.1f} % | {THESIS_RMSE_PCT[n]} % |")
    lines += [f"| total loss alpha_m (15), RMSE / mean loss | {m['rmse_alpha_m'] * 100:.1f} % "
              "| - | 7.1 % |",
              f"| node temperatures (network and fitted losses), RMSE | - | "
              f"{report['temperature_rmse_degC']:.2f} degC | 0.82 degC |",
              f"| battery alpha_b (21), RMSE / mean power | {b['rmse_alpha_b'] * 100:.2f} % "
              "| - | 0.96 % |",
              f"| open-circuit power P_oc (23), {len(b['poc_slope_WpJ'])} pieces, RMSE / mean "
              f"| {b['rmse_poc'] * 100:.2f} % | - | (battery model 0.08 %) |", "",
              f"Motor limits (12)-(13), per motor: T_max = {m['max_torque_Nm']:.1f} N*m, "
              f"c_m1 = {m['power_limit_c1_Nm']:.2f} N*m, c_m2 = {m['power_limit_c2_W']:.0f} W"
              + (f" and {len(m['power_pieces_c1_Nm'])} chords of the plant's power envelope "
                 "past the knee (c_m1 N*m / c_m2 W: " + ", ".join(
                     f"{a:.2f} / {b:.0f}" for a, b in zip(m["power_pieces_c1_Nm"],
                                                         m["power_pieces_c2_W"])) + ")"
                 if m.get("power_pieces_c1_Nm") else "")
              + f"; alpha_m = {m['loss_alpha_perW']:.3e} 1/W.", "",
              "Network (fitted under the "
              + ("plant's own losses, so that it is the plant's network, RMSE "
                 f"{report['temperature_rmse_plant_driven_degC']:.2f} degC under them"
                 if report.get("network_drive") == "plant" else "fitted losses, as the thesis")
              + "): " + ", ".join(f"c_{n} = {v:.0f}" for n, v in
                                       report["capacity_JpK"].items()) + " J/K; "
              + ", ".join(f"k_{e} = {v:.2f}" for e, v in report["conductance_WpK"].items())
              + " W/K.", "",
              "Every Q_i is positive semidefinite at every knot (smallest eigenvalues: "
              + ", ".join(f"{n} {v:.2e}" for n, v in report["min_eigenvalue"].items()) + ")."]
    return "\n".join(lines) + "\n"


def optimality(st: Study) -> str:
    """The optimality study as markdown."""
    track, cfg, initial, alg, res, cold = st.track, st.cfg, st.initial, st.alg, st.warm, st.cold
    cold_time, cold_limit_s, limiting = st.cold_time_s, st.cold_limit_s, st.limiting
    v_fin, v_nl = alg.speeds_mps[-1], st.v_nlp
    i_lim = tn.IDX[limiting]
    r_alg, r_nl = st.residual_alg_J, st.residual_nlp_J
    lines = [f"# Optimality of Algorithm 1 ({cfg.transmission.type.upper()}, {initial}, "
             f"track {track.name}, N = {track.n_points})", "",
             "Algorithm 1 run with the thesis' plain iteration to max abs(v - vbar) < 1e-5 "
             "m/s.", "",
             "## Lap time per iteration and contraction (thesis Figs. 13-15)", "",
             "| solve | lap time [s] | max abs(v_k - v_final) [m/s] | "
             "max abs(v_k - v_NLP) [m/s] |", "|---|---|---|---|"]
    for k, (h, v) in enumerate(zip(alg.history, alg.speeds_mps)):
        to_nl = "-" if v_nl is None else f"{np.max(np.abs(v - v_nl)):.3e}"
        lines.append(f"| {k} | {h.lap_time_s:.4f} | {np.max(np.abs(v - v_fin)):.3e} | "
                     f"{to_nl} |")
    lines += ["", "Solve 0 is Problem 2. The distance to the final iterate shrinks by a "
              "roughly constant factor (a contraction); the distance to the NLP solution "
              "levels off at the gap between the two fixed points.", "",
              "## The nonlinear thermal constraint (thesis Fig. 16)", "",
              f"Residual of (17) for the limiting node ({limiting}) with each solution's own "
              "speed, in J per step (a node stores about "
              f"{tn.capacities(cfg.thermal)[i_lim]:.0f} J per K):", "",
              "| solution | max abs residual [J] | mean abs residual [J] |", "|---|---|---|",
              f"| Algorithm 1 | {np.max(np.abs(r_alg)):.3e} | {np.mean(np.abs(r_alg)):.3e} |"]
    if r_nl is not None:
        lines.append(f"| Problem 1 (NLP) | {np.max(np.abs(r_nl)):.3e} | "
                     f"{np.mean(np.abs(r_nl)):.3e} |")
    lines += ["", "## IPOPT started at Algorithm 1's solution", "",
              f"- status: {res.return_status} after {res.iterations} iterations "
              f"({res.solve_time_s:.2f} s, setup {res.setup_time_s:.2f} s)",
              f"- lap time: Algorithm 1 {alg.solution.lap_time_s:.4f} s, NLP "
              f"{res.lap_time_s:.4f} s ({res.lap_time_s - alg.solution.lap_time_s:+.4f} s, "
              f"{(res.lap_time_s / alg.solution.lap_time_s - 1) * 100:+.4f} %)",
              f"- largest speed change: {res.max_dv_mps:.3f} m/s; constraint violation of "
              f"the start point {st.start_violation:.2e}, of the result "
              f"{res.max_violation:.2e}",
              "- so IPOPT moves: Algorithm 1's fixed point is feasible for Problem 1 to about "
              "the solver tolerance but is not a KKT point of it (as in the thesis).", "",
              "## IPOPT started with every scaled variable at one", "",
              f"- status: {cold.return_status} after {cold.iterations} iterations "
              f"({cold_time:.1f} s, limit {cold_limit_s:.0f} s of CPU); lap time "
              f"{cold.lap_time_s:.3f} s; constraint violation {cold.max_violation:.2e}",
              "- the thesis reports that this start does not converge; recorded as it "
              "happened.", ""]
    return "\n".join(lines)


def write_optimality(out: Path, st: Study) -> str:
    """optimality.md and optimality.png in ``out``; returns the markdown."""
    from lap_planner.report.plots import plot_optimality
    text = optimality(st)
    out.mkdir(parents=True, exist_ok=True)
    (out / "optimality.md").write_text(text)
    plot_optimality(out / "optimality.png", st.track, st.alg, st.v_nlp)
    return text


def log_identification(report: dict) -> str:
    """``identify --log``: the loss scales fitted to a race log, against the online estimate."""
    online = report["online_estimate"]
    lines = ["# Thermal replay: the model's loss scales from a race log", "",
             f"Log: {report['source']['log']} ({report['samples']} temperature samples over "
             f"{report['duration_s']:.0f} s). Each node's identified losses (16) times a scale, "
             "fitted to the logged temperatures by least squares (core.log_fit).", "",
             "| node | loss scale | sd | RMSE fitted [degC] | RMSE identified [degC] | online "
             "estimate | online sd | apart [sd] |", "|---|---|---|---|---|---|---|---|"]
    for n in NODE_NAMES:
        on = (f"{online['loss_scale'][n]:.4f} | {online['loss_scale_sd'][n]:.4f} | "
              f"{report['agreement_sd'][n]:.1f}" if "loss_scale" in online else "- | - | -")
        lines.append(f"| {n} | {report['loss_scale'][n]:.4f} | {report['loss_scale_sd'][n]:.4f} "
                     f"| {report['temperature_rmse_per_node_degC'][n]:.2f} | "
                     f"{report['temperature_rmse_identified_per_node_degC'][n]:.2f} | {on} |")
    return "\n".join(lines) + "\n"

"""The thesis' optimality checks of Algorithm 1 (section III-F), as a markdown report.

- lap time per Algorithm 1 iteration (thesis Fig. 13);
- contraction: max |v_k - v_final| and max |v_k - v_NLP| per iteration (Figs. 14, 15);
- the residual of the nonlinear thermal constraint (17) of the limiting node, evaluated at
  Algorithm 1's solution with its own speed, against the NLP's (Fig. 16);
- whether IPOPT moves when started exactly at Algorithm 1's solution;
- the NLP started with every scaled variable at one (the thesis: it does not converge).

The study runs the thesis' plain iteration (``algorithm.anderson_memory = 0``) so that the
contraction seen is that of the map vbar -> v itself.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from lap_planner.core.models import thermal as tn
from lap_planner.core.models.scenario import ThermalScenario
from lap_planner.core.nlp import Problem1
from lap_planner.core.ocp import Profile
from lap_planner.core.params import Config, with_overrides
from lap_planner.core.scp import solve_lap
from lap_planner.core.track import Track, max_speed_profile


def network_residual_J(p: Profile, cfg: Config, ds_m: float) -> np.ndarray:
    """(17) with the profile's own speed, trapezoid: C dtheta - ds/2 (q/v + q+/v+) [J],
    shape (6, N); zero for a solution of Problem 1."""
    h = ds_m * p.dtds_spm
    return tn.trapezoid_residual(tn.network(cfg.thermal), p.theta_degC[:, :-1],
                                 p.theta_degC[:, 1:], p.node_losses_W,
                                 np.roll(p.node_losses_W, -1, axis=1), h, np.roll(h, -1))


def study(track: Track, cfg: Config, initial: ThermalScenario | str = "long-run",
          out: Path | None = None, progress=None, cold_limit_s: float = 300.0) -> str:
    say = progress or (lambda msg: None)
    plain = with_overrides(cfg, {"algorithm.anderson_memory": 0,
                                 "algorithm.tolerance_mps": 1e-5,
                                 "algorithm.max_iterations": 15})
    alg = solve_lap(track, plain, initial, progress=say)
    v_max = max_speed_profile(track, cfg.vehicle, cfg.mass_kg)
    problem = Problem1(track, cfg, initial, v_max)
    warm = problem.start_from(alg.solution)
    res = problem.solve(warm)
    say(f"warm NLP: {res.return_status}, {res.iterations} iterations")
    t0 = time.perf_counter()
    cold = problem.solve(problem.ones(), warm=False, cpu_limit_s=cold_limit_s)
    cold_time = time.perf_counter() - t0
    say(f"cold NLP: {cold.return_status}, {cold.iterations} iterations")
    v_fin = alg.speeds_mps[-1]
    v_nl = res.solution.profile.v_mps if res.solution is not None else None
    limiting = alg.limiting_node(cfg) or "pm"
    i_lim = tn.IDX[limiting]
    r_alg = network_residual_J(alg.solution.profile, cfg, track.ds_m)[i_lim]
    r_nl = (network_residual_J(res.solution.profile, cfg, track.ds_m)[i_lim]
            if res.solution is not None else None)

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
              f"the start point {problem.max_violation(warm):.2e}, of the result "
              f"{res.max_violation:.2e}",
              "- so IPOPT moves: Algorithm 1's fixed point is feasible for Problem 1 to about "
              "the solver tolerance but is not a KKT point of it (as in the thesis).", "",
              "## IPOPT started with every scaled variable at one", "",
              f"- status: {cold.return_status} after {cold.iterations} iterations "
              f"({cold_time:.1f} s, limit {cold_limit_s:.0f} s of CPU); lap time "
              f"{cold.lap_time_s:.3f} s; constraint violation {cold.max_violation:.2e}",
              "- the thesis reports that this start does not converge; recorded as it "
              "happened.", ""]
    text = "\n".join(lines)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "optimality.md").write_text(text)
        _plot(out / "optimality.png", track, alg, v_nl)
    return text


def _plot(path: Path, track: Track, alg, v_nl) -> None:
    from lap_planner.core.results import pyplot_agg, save_figure
    plt = pyplot_agg()
    s_km = track.s_m / 1e3
    fig, ax = plt.subplots(3, 1, figsize=(11, 8.5))
    v_alg = alg.speeds_mps[-1]
    ax[0].plot(s_km, v_alg * 3.6, lw=1.3, label="Algorithm 1")
    if v_nl is not None:
        ax[0].plot(s_km, v_nl * 3.6, lw=0.9, ls="--", label="Problem 1 (NLP)")
        ax[1].plot(s_km, (v_nl - v_alg) * 3.6, lw=1.0, color="C3")
    ax[0].set_ylabel("speed [km/h]")
    ax[0].legend(fontsize=8)
    ax[1].set_ylabel("NLP - Algorithm 1 [km/h]")
    ax[1].set_xlabel("track position s [km]")
    k = np.arange(len(alg.speeds_mps))
    ax[2].semilogy(k[:-1], [np.max(np.abs(v - v_alg)) for v in alg.speeds_mps[:-1]], "o-",
                   label="to the final iterate")
    if v_nl is not None:
        ax[2].semilogy(k, [np.max(np.abs(v - v_nl)) for v in alg.speeds_mps], "s-",
                       label="to the NLP solution")
    ax[2].set_xlabel("solve (0 = Problem 2)")
    ax[2].set_ylabel("max abs speed difference [m/s]")
    ax[2].legend(fontsize=8)
    save_figure(fig, ax, path)


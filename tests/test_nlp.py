"""Problem 1 (CasADi/IPOPT) warm-started from Algorithm 1."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import override, run_cli
from lap_planner.core.models import motor
from lap_planner.core.models import thermal as tn
from lap_planner.core.models.motor import max_motor_force_N
from lap_planner.core.nlp import Problem1
from lap_planner.core.scp import refine_with_nlp, solve_lap
from lap_planner.core.track import load_track, max_speed_profile

# every pair of transmission, scenario and energy (half of the 2^3 combinations: each NLP
# costs 10-20 s of a busy machine, most of it CasADi's set-up)
COMBOS = [("fgt", "cold-start", "abundant"), ("fgt", "long-run", "scarce"),
          ("cvt", "cold-start", "scarce"), ("cvt", "long-run", "abundant")]


def _car(cfg, transmission, energy):
    # the short lap needs about 10 MJ: 7 MJ makes energy bind as 30 MJ does on Le Mans
    budget = 50e6 if energy == "abundant" else 7e6
    return override(cfg, transmission__type=transmission, battery__energy_budget_J=budget,
                    thermal__coolant_temperature_degC=70.0)


def physical_violations(sol, cfg, track, initial):
    """Problem 1's constraints re-evaluated on the SI profile of a solution, in numpy,
    relative to the size of each quantity (independent of the NLP's own residuals)."""
    p, th, ds = sol.profile, cfg.thermal, track.cell_m
    out = {}
    v, d = p.v_mps, p.dtds_spm
    out["v <= v_max"] = np.max(v - p.v_max_mps) / 100.0
    out["torque/power"] = np.max(np.abs(p.F_m_N) - max_motor_force_N(cfg, p.gamma, v)) / 1e4
    out["motor speed"] = np.max(p.omega_m_radps - cfg.motor.max_speed_radps) / 1e3
    # (16) at the solution's own speed: P_i >= x^T Q x
    exact = motor.node_losses_W(th, p.omega_m_radps, p.P_m_W / cfg.motor.count,
                             p.theta_degC[:, :-1])
    out["losses (16)"] = np.max(exact - p.node_losses_W) / 1e3
    # ... and at the midpoint inputs of the cells the network averages
    w, pm, avg = p.omega_m_radps, p.P_m_W / cfg.motor.count, p.averaged
    at_mid = motor.node_losses_W(th, 0.5 * (w + np.roll(w, -1)), 0.5 * (pm + np.roll(pm, -1)),
                                 0.5 * (p.theta_degC[:, :-1] + p.theta_degC[:, 1:]))
    out["midpoint losses"] = np.max(avg * (at_mid - p.midpoint_losses_W)) / 1e3
    # (17) with 1/v: Simpson's heat where averaged, the trapezoid's elsewhere
    c, k, b = tn.capacities(th), tn.conductance_matrix(th), tn.coolant_vector(th)
    d_next = np.roll(d, -1)
    loss, loss_next = p.node_losses_W, np.roll(p.node_losses_W, -1, axis=1)
    heat = ds * ((0.5 - avg / 3) * (d * loss + d_next * loss_next)
                 + avg / 3 * (d + d_next) * p.midpoint_losses_W)
    lhs = c[:, None] * np.diff(p.theta_degC, axis=1)
    rhs = heat + 0.5 * ds * ((b[:, None] - k @ p.theta_degC[:, :-1]) * d
                             + (b[:, None] - k @ p.theta_degC[:, 1:]) * d_next)
    out["network (17)"] = np.max(np.abs(lhs - rhs)) / 1e3
    out["limits (18)"] = np.max(p.theta_degC - tn.limits_degC(th)[:, None]) / 100.0
    if initial == "long-run":
        out["long run (19)"] = np.max(np.abs(p.theta_degC[:, 0] - p.theta_degC[:, -1])) / 100
    else:
        out["cold start (19)"] = np.max(np.abs(p.theta_degC[:, 0]
                                               - th.coolant_temperature_degC)) / 100
    out["energy (26)"] = (sol.energy_used_J - cfg.battery.energy_budget_J) / 1e6
    return out


@pytest.fixture(scope="module")
def refined_short(cfg, short_track):
    out = {}
    for transmission, mode, energy in COMBOS:
        car = _car(cfg, transmission, energy)
        out[transmission, mode, energy] = (car, refine_with_nlp(
            short_track, car, solve_lap(short_track, car, mode)))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("combo", COMBOS, ids=["-".join(c) for c in COMBOS])
def test_warm_started_nlp_converges_and_improves(refined_short, short_track, combo):
    car, r = refined_short[combo]
    assert r.nlp.status == 0 and r.lap is not None, r.nlp.return_status
    alg1 = r.convex.solution.lap_time_s
    # never worse (to the solvers' tolerance: the objective also holds the tie-break prices)
    assert r.nlp.lap_time_s <= alg1 * (1 + 1e-7)
    assert r.nlp.lap_time_s >= alg1 * (1 - 0.002)              # and within 0.2 %
    assert r.nlp.max_violation <= 1e-6                         # its own rows, in numpy
    viol = physical_violations(r.lap.solution, car, short_track, combo[1])
    assert max(viol.values()) <= 1e-6, viol
    # the NLP's temperatures are the network's along its own solution: the same where the
    # cells are averaged, hotter by the trapezoid's excess heat where they are not
    gap = r.lap.planned_temperatures_degC - r.lap.temperatures_degC
    assert gap.min() > -0.1 and gap.max() < 1.5, (gap.min(), gap.max())


@pytest.mark.slow
def test_scarce_energy_binds_in_the_nlp(refined_short):
    car, r = refined_short["fgt", "long-run", "scarce"]
    assert r.lap.solution.energy_used_J == pytest.approx(car.battery.energy_budget_J,
                                                         rel=1e-4)


def test_iteration_limit_falls_back_to_algorithm1(cfg, short_track, tmp_path, capsys):
    car = override(cfg, solver__nlp_max_iterations=2, thermal__coolant_temperature_degC=70.0)
    convex = solve_lap(short_track, car, "cold-start")       # (2 iterations: the quickest)
    r = refine_with_nlp(short_track, car, convex)
    assert r.nlp.status == 1 and r.lap is None and "Maximum_Iterations" in r.nlp.return_status
    assert r.convex is convex
    from conftest import default_yaml_data, write_yaml
    data = default_yaml_data()
    data["/**"]["ros__parameters"]["solver"]["nlp_max_iterations"] = 2
    data["/**"]["ros__parameters"]["thermal"]["coolant_temperature_degC"] = 70.0
    f = write_yaml(tmp_path / "few.yaml", data)
    code, out, err = run_cli(["solve", "--out", tmp_path / "o", "--config", f, "--track",
                              "short", "--thermal", "cold-start", "--nlp"], capsys)
    assert code == 0 and "warning: Problem 1 did not converge" in err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["nlp"]["status"] == 1 and s["nlp"]["used"] is False
    assert s["lap_time_s"] == pytest.approx(convex.solution.lap_time_s, rel=1e-9)


def test_nlp_needs_the_thermal_network(tmp_path, capsys):
    code, _, err = run_cli(["solve", "--out", tmp_path, "--nlp"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--thermal" in err


def test_cli_nlp_summary_and_plot(tmp_path, capsys):
    code, out, err = run_cli(["solve", "--out", tmp_path, "--track", "short", "--thermal",
                              "cold-start", "--nlp"], capsys)
    assert code == 0, err
    s = json.loads((tmp_path / "summary.json").read_text())
    nlp = s["nlp"]
    assert {"status", "iterations", "lap_time_s", "solve_time_s", "max_dv_mps"} <= set(nlp)
    assert nlp["status"] == 0 and nlp["lap_time_s"] <= s["lap_time_s"] * (1 + 1e-7)
    assert "Problem 1 (NLP)" in out


def test_start_point_is_nearly_feasible_and_ones_are_not(cfg, short_track):
    car = override(cfg, thermal__coolant_temperature_degC=70.0)
    convex = solve_lap(short_track, car, "long-run")
    prob = Problem1(short_track, car, "long-run",
                    max_speed_profile(short_track, car.vehicle, car.mass_kg),
                    averaged=convex.solution.profile.averaged)
    assert prob.max_violation(prob.start_from(convex.solution)) < 1e-3
    assert prob.max_violation(prob.ones()) > 1.0


@pytest.mark.slow
def test_optimality_study_report(cfg, tmp_path):
    from lap_planner.core.optimality import network_residual_J, study
    from lap_planner.report.markdown import write_optimality
    car = _car(cfg, "fgt", "abundant")
    # the report's sections on a 30 m grid, the NLP from every variable at one given 15 s of
    # CPU (the reproduction's 10 m and 300 s take minutes; the sections are written either way)
    st = study(load_track("short", 30.0), car, "long-run", cold_limit_s=15.0)
    text = write_optimality(tmp_path, st)
    assert (tmp_path / "optimality.md").read_text() == text
    assert (tmp_path / "optimality.png").stat().st_size > 10000
    for heading in ("Lap time per iteration and contraction", "nonlinear thermal constraint",
                    "started at Algorithm 1's solution", "every scaled variable at one"):
        assert heading in text
    # the NLP satisfies (17) with its own speed far better than Algorithm 1's fixed point
    res_alg = np.abs(network_residual_J(st.alg.solution.profile, car))
    res_nlp = np.abs(network_residual_J(st.warm.solution.profile, car))
    assert res_nlp.max() < 1e-3 * max(res_alg.max(), 1e-6) or res_nlp.max() < 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("terms", [False, True])
def test_nlp_holds_a_temperature_factor_at_its_own_temperatures(cfg, short_track, terms):
    """Problem 1 with the windings' copper factor (a product of a temperature and a quadratic
    form: not convex, but Problem 1 is not convex anyway), and with the power terms of (16)
    as well: warm-started from Algorithm 1 it converges, is no slower,
    and every row holds in numpy with the factor at its own temperatures."""
    from conftest import copper_factor, power_shaped
    car = copper_factor(_car(cfg, "fgt", "abundant"))
    car = power_shaped(car, 20.0, 30.0) if terms else car
    r = refine_with_nlp(short_track, car, solve_lap(short_track, car, "long-run"))
    assert r.nlp.status == 0 and r.lap is not None, r.nlp.return_status
    assert r.nlp.lap_time_s <= r.convex.solution.lap_time_s * (1 + 1e-7)
    viol = physical_violations(r.lap.solution, car, short_track, "long-run")
    assert max(viol.values()) <= 1e-6, viol

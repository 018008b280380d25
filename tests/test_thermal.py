"""Thermal network (16)-(19), SoE battery (22)-(24) and Algorithm 1."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import interp1d

from conftest import copper_factor, first_knot, override, power_shaped, run_cli, speed_table
from lap_planner.core.errors import ConfigError, InfeasibleError
from lap_planner.core.models import motor
from lap_planner.core.models import thermal as tn
from lap_planner.core.params import NODE_NAMES, Config, from_mapping, to_mapping
from lap_planner.core.scp import motor_operating_point, solve_lap
from lap_planner.core.params import NodeLosses

CONST = {"sf": ((40.0, 0.0), (0.0, 0.0)),
         "rt": ((60.0, 0, 0), (0, 0, 0), (0, 0, 0)),
         "pm": ((30.0, 0, 0), (0, 0, 0), (0, 0, 0)),
         "st": ((500.0, 0, 0), (0, 0, 0), (0, 0, 0)),
         "wd": ((800.0, 0, 0, 0), (0, 0, 0, 0), (0, 0, 0, 0), (0, 0, 0, 0)),
         "ew": ((300.0, 0, 0, 0), (0, 0, 0, 0), (0, 0, 0, 0), (0, 0, 0, 0))}


def constant_loss_config(cfg):
    return override(cfg, thermal__losses__speed_grid_radps=[0.0],
                    **{f"thermal__losses__{n}": NodeLosses.flat(q) for n, q in CONST.items()})


# ---- physics of the network ------------------------------------------------------------------

def test_constant_losses_reach_the_analytic_steady_state(cfg):
    c = constant_loss_config(cfg)
    th = c.thermal
    losses = np.array([CONST[n][0][0] for n in NODE_NAMES])
    steady = tn.steady_state_degC(th, losses)
    k = th.conductance_WpK
    # by hand: all heat leaves through the jacket; each edge carries what lies beyond it
    st = th.coolant_temperature_degC + losses.sum() / k.st_inf
    rt = st + losses[:3].sum() / k.rt_st
    pm = rt + losses[2] / k.rt_pm
    sf = rt + losses[0] / k.sf_rt
    wd = st + losses[4:].sum() / k.st_wd
    ew = wd + losses[5] / k.wd_ew
    np.testing.assert_allclose(steady, [sf, rt, pm, st, wd, ew], rtol=1e-12)
    # and the trapezoidal integration converges to it (3 h at 50 m/s in 50 m steps)
    n = 10800
    theta = tn.simulate(th, 50.0, np.full(n, 50.0), np.zeros(n), np.zeros(n),
                        np.full(6, th.coolant_temperature_degC))
    np.testing.assert_allclose(theta[:, -1], steady, atol=1e-3)


def test_trapezoid_stable_forward_euler_not_for_a_stiff_node(cfg):
    th = cfg.thermal
    for v in (20.0, 90.0):                                   # ds = 10 m at slow and fast
        lam = tn.discrete_eigenvalues(th, 10.0 / v, "trapezoidal")
        assert np.max(np.abs(lam)) < 1.0
    stiff = override(cfg, thermal__capacity_JpK__pm=9.0).thermal   # appendix D: c_pm = 9
    lam_fe = tn.discrete_eigenvalues(stiff, 10.0 / 20.0, "euler")
    lam_tr = tn.discrete_eigenvalues(stiff, 10.0 / 20.0, "trapezoidal")
    assert np.max(np.abs(lam_fe)) > 1.0 and np.max(np.abs(lam_tr)) < 1.0
    assert np.min(lam_fe.real) < -1.0                          # the oscillating mode


@pytest.mark.parametrize("copper,terms", [(0.0, False), (0.00393, False), (0.00393, True)])
def test_loss_polynomial_equals_quadratic_form(cfg, copper, terms):
    """The re-simulation's cubic in each node's temperature is (16) exactly, with and without
    a temperature factor and power terms; its slope is the derivative (central difference)."""
    cfg = power_shaped(cfg) if terms else cfg
    th = copper_factor(cfg, copper).thermal
    rng = np.random.default_rng(1)
    w, p = rng.uniform(0, 1047, 50), rng.uniform(-1e5, 1.1e5, 50)
    theta = rng.uniform(60, 200, (6, 50))
    coef = tn.loss_polynomial(th, w, p)
    loss, slope = tn.polynomial_losses(coef, theta)
    np.testing.assert_allclose(loss, motor.node_losses_W(th, w, p, theta), rtol=1e-12)
    up, down = (tn.polynomial_losses(coef, theta + d)[0] for d in (1e-3, -1e-3))
    np.testing.assert_allclose(slope, (up - down) / 2e-3, rtol=1e-6, atol=1e-6)
    assert np.all(motor.node_losses_W(th, w, p, theta) >= 0)     # PSD Q: losses never negative
    plain = motor.node_losses_W(cfg.thermal, w, p, theta)
    np.testing.assert_allclose(loss[4:], plain[4:] * (1 + copper * (theta[4:] - 20.0)),
                               rtol=1e-12)
    np.testing.assert_allclose(loss[:4], plain[:4], rtol=1e-12)


def test_periodic_state_repeats(cfg, short_track):
    lap = solve_lap(short_track, cfg, "off")
    v, w, p = motor_operating_point(lap.solution, cfg)
    t0 = tn.periodic_initial_state(cfg.thermal, short_track.cell_m, v, w, p)
    theta = tn.simulate(cfg.thermal, short_track.cell_m, v, w, p, t0)
    np.testing.assert_allclose(theta[:, -1], theta[:, 0], atol=1e-6)


def test_the_trajectory_solves_every_cell_and_its_jacobian_is_the_derivative(cfg, short_track):
    """``simulate`` solves all cells at once: every cell's residual (17), with the exact
    losses of both ends and the midpoint, vanishes; d theta(S) / d theta(0) matches a central
    difference of two re-simulations, with the windings' losses temperature dependent."""
    th = copper_factor(cfg).thermal
    lap = solve_lap(short_track, cfg, "off")
    v, w, p = motor_operating_point(lap.solution, cfg)
    start = np.array([60.0, 70.0, 80.0, 50.0, 90.0, 100.0])
    theta, sens = tn.simulate(th, short_track.cell_m, v, w, p, start, jacobian=True)
    nxt = np.roll(np.arange(v.size), -1)
    h0, h1 = tn.step_times(short_track.cell_m, 1.0 / v, 1.0 / v[nxt])
    loss = lambda ww, pp, t: motor.node_losses_W(th, ww, pp, t)        # noqa: E731
    t0, t1 = theta[:, :-1], theta[:, 1:]
    heat = tn.cell_heat_J(t0, loss(w, p, t0), loss(w[nxt], p[nxt], t1), h0, h1, 1.0,
                          loss(0.5 * (w + w[nxt]), 0.5 * (p + p[nxt]), 0.5 * (t0 + t1)))
    resid = tn.network_residual(tn.network(th), t0, t1, heat, h0, h1)
    assert np.max(np.abs(resid)) < 1e-6                                     # [J]
    fd = np.empty((6, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = 1e-3
        up, down = (tn.simulate(th, short_track.cell_m, v, w, p, start + e)[:, -1]
                    for e in (d, -d))
        fd[:, j] = (up - down) / 2e-3
    np.testing.assert_allclose(sens, fd, atol=1e-7)


# ---- Algorithm 1 on the short track ------------------------------------------------------------

@pytest.fixture(scope="module")
def hot(cfg):
    """The default car with a warmer coolant, so that the short track binds in a long run."""
    return override(cfg, thermal__coolant_temperature_degC=70.0)


@pytest.fixture(scope="module")
def short_runs(hot, short_track):
    out = {}
    for tt in ("fgt", "cvt"):
        c = override(hot, transmission__type=tt)
        for mode in ("off", "cold-start", "long-run"):
            out[tt, mode] = solve_lap(short_track, c, mode)
    return out


def test_algorithm1_converges_with_history(short_runs, hot):
    for (tt, mode), r in short_runs.items():
        assert r.converged, (tt, mode)
        if mode == "off":
            assert len(r.history) == 1
            continue
        dv = [h.dv_inf_mps for h in r.history[1:]]
        assert r.history[0].dv_inf_mps is None and dv[-1] < hot.algorithm.tolerance_mps
        assert all(h.solver_status.startswith("optimal") for h in r.history)


def test_long_run_binds_and_planner_matches_resimulation(short_runs, hot):
    r = short_runs["fgt", "long-run"]
    assert r.limiting_node(hot) == "pm"
    np.testing.assert_allclose(r.planned_temperatures_degC, r.temperatures_degC, atol=0.5)
    limits = tn.limits_degC(hot.thermal)
    assert np.all(np.max(r.temperatures_degC, axis=1) <= limits + 0.5)
    np.testing.assert_allclose(r.temperatures_degC[:, 0], r.temperatures_degC[:, -1],
                               atol=1e-6)                               # (19) long run


def test_time_domain_integration_agrees(short_runs, hot, short_track):
    """Integrate the network's ODE C dtheta/dt = P(theta) - K theta + b with solve_ivp
    (LSODA, tight tolerances) along the solution, and compare with the reported temperatures
    (the re-simulation) and the planner's own (its constraints (17)).

    The ODE is integrated over track position with dt = ds / v(s), which is the time
    integral along t(s). Between nodes the lethargy 1/v, the motor speed and the motor power
    vary linearly in s, as the planner's setpoints do, and the losses (16) are the model's at
    each point (so a quadratic loss dips between a full-power node and a regenerating one:
    what the cell average of ``models.thermal`` is for)."""
    for key in (("fgt", "long-run"), ("cvt", "long-run"), ("fgt", "cold-start")):
        r = short_runs[key]
        th = hot.thermal
        v, w, p = motor_operating_point(r.solution, hot)
        s_nodes = np.append(short_track.s_m, short_track.length_m)
        ds = short_track.cell_m.max()
        path = interp1d(s_nodes, np.vstack([np.append(x, x[0]) for x in (1 / v, w, p)]), axis=1)
        c, k, b = tn.capacities(th), tn.conductance_matrix(th), tn.coolant_vector(th)

        def rhs(s, theta, path=path, s_nodes=s_nodes, k=k, b=b, c=c, th=th):
            lethargy, w_s, p_s = path(min(s, s_nodes[-1]))
            loss = motor.node_losses_W(th, np.array([w_s]), np.array([p_s]), theta[:, None])
            return lethargy * (loss[:, 0] - k @ theta + b) / c

        reported, planned = r.temperatures_degC, r.planned_temperatures_degC
        sol = solve_ivp(rhs, (0.0, s_nodes[-1]), reported[:, 0], t_eval=s_nodes,
                        method="LSODA", rtol=1e-9, atol=1e-9, max_step=ds / 2)
        assert sol.success
        assert np.max(np.abs(sol.y - reported)) < 0.3, key
        # the plan charges the trapezoid's heat where it does not average: never cooler
        assert np.min(planned - sol.y) > -0.1 and np.max(planned - sol.y) < 1.0, key
        assert np.all(np.max(sol.y, axis=1) <= tn.limits_degC(th)), key


def test_heat_balance_closes(short_runs, hot, short_track):
    """Over a lap: heat generated = heat stored + heat to the coolant (the plan's own rule:
    Simpson's in the cells it averages, the trapezoid's elsewhere)."""
    th = hot.thermal
    for key in (("fgt", "cold-start"), ("fgt", "long-run")):
        r = short_runs[key]
        prof = r.solution.profile
        theta, loss = prof.theta_degC, prof.node_losses_W
        h, h_next = tn.step_times(prof.cell_m, 1 / prof.v_mps, 1 / np.roll(prof.v_mps, -1))
        loss_next, avg = np.roll(loss, -1, axis=1), prof.averaged
        generated = np.sum((0.5 - avg / 3) * (loss * h + loss_next * h_next)
                           + avg / 3 * (h + h_next) * prof.midpoint_losses_W)
        to_coolant_rate = th.conductance_WpK.st_inf * (theta[3] - th.coolant_temperature_degC)
        to_coolant = np.sum(0.5 * (to_coolant_rate[:-1] * h + to_coolant_rate[1:] * h_next))
        stored = np.sum(tn.capacities(th) * (theta[:, -1] - theta[:, 0]))
        assert generated > 0
        assert stored + to_coolant == pytest.approx(generated, rel=5e-3)
        # and the planner's losses are the model's (the relaxation (16) is tight)
        v, w, p = motor_operating_point(r.solution, hot)
        exact = motor.node_losses_W(th, w, p, theta[:, :-1])
        assert np.sum(loss) == pytest.approx(np.sum(exact), rel=2e-3)


def test_thesis_orderings_on_the_short_track(short_runs, hot):
    t = {k: r.solution.lap_time_s for k, r in short_runs.items()}
    g = {k: r.solution.design_ratio for k, r in short_runs.items()}
    eps = 1e-4
    for tt in ("fgt", "cvt"):
        assert t[tt, "cold-start"] >= t[tt, "off"] - eps          # thermal never faster
        assert t[tt, "long-run"] >= t[tt, "cold-start"] - eps     # long run never faster
        assert t[tt, "long-run"] > t[tt, "off"] + 0.05            # and it binds here
        assert g[tt, "long-run"] < g[tt, "off"]                   # smaller ratio when hot
    # (the unconstrained FGT-vs-CVT ordering is a Le Mans finding, within 0.1 s here: it is
    # asserted on Le Mans in test_le_mans_long_run_cvt_beats_fgt)
    assert t["cvt", "long-run"] < t["fgt", "long-run"]            # CVT faster when hot
    # regeneration is curtailed in the long run
    def regen(r):
        p = r.solution.profile
        return -np.sum(np.minimum(p.P_b_W, 0) / p.v_mps)
    assert regen(short_runs["fgt", "long-run"]) < regen(short_runs["fgt", "off"])


def test_tighter_limit_is_never_faster(hot, short_track, short_runs):
    base = short_runs["fgt", "long-run"].solution.lap_time_s
    tight = solve_lap(short_track, override(hot, thermal__limit_degC__pm=110.0), "long-run")
    assert tight.solution.lap_time_s > base
    assert np.max(tight.temperatures_degC[2]) <= 110.5


def test_soe_battery_matches_open_circuit_power(hot, short_runs):
    """(22)-(24): the reported battery follows P_i - P_b = P_i^2 / P_oc(E_b), and the
    optimiser's own energy chain (with its relaxation) never claims less energy."""
    r = short_runs["fgt", "long-run"]
    p = r.solution.profile
    soe = hot.battery.soe
    poc = np.min([a * p.E_b_J + c for a, c in zip(soe.poc_slope_WpJ, soe.poc_intercept_W)],
                 axis=0)
    p_i, p_b = p.F_i_N * p.v_mps, p.F_b_N * p.v_mps
    np.testing.assert_allclose(p_i - p_b, p_i ** 2 / poc, rtol=1e-9, atol=1e-6)
    dt = p.dtds_spm * (p.s_m[1] - p.s_m[0])
    np.testing.assert_allclose(np.diff(p.E_b_J), -(p_i * dt)[:-1], rtol=1e-9)
    assert r.solution.energy_used_J <= hot.battery.energy_budget_J
    # P_oc falls as the battery empties, so the same power costs more at low SoE
    assert poc[-1] < poc[0]


# ---- bad input --------------------------------------------------------------------------------

def _one_knot(data):
    """The losses of a mapping as one Q_i per node (the default's first knot)."""
    losses = data["thermal"]["losses"]
    grid = len(losses["speed_grid_radps"])
    for n in NODE_NAMES:
        losses[n] = list(losses[n])[:len(losses[n]) // grid]
    losses["speed_grid_radps"] = [0.0]
    return losses


def _two_knots(data):
    """The losses of a mapping as the same Q_i at 0 and 500 rad/s."""
    losses = _one_knot(data)
    for n in NODE_NAMES:
        losses[n] = losses[n] * 2
    losses["speed_grid_radps"] = [0.0, 500.0]
    return losses


def _bad(mapping_edit):
    data = to_mapping(Config())
    mapping_edit(data)
    return data


@pytest.mark.parametrize("edit,match", [
    (lambda d: _one_knot(d).update(pm=[0, 0, 0, 0, 100, 0, 0, 0, -5]),
     r"thermal.losses.pm: smallest eigenvalue -5"),
    (lambda d: _one_knot(d).update(sf=[1, 0, 0, 0, 1, 0, 0, 0, 1]),
     r"thermal.losses.sf: has 9 values; allowed: a 2x2 matrix as 4 values"),
    (lambda d: _one_knot(d).update(st=[0, 1, 0, 0, 1, 0, 0, 0, 1]),
     r"thermal.losses.st: must be symmetric"),
    (lambda d: _one_knot(d).update(speed_grid_radps=[100.0, 900.0]),
     r"thermal.losses.sf: has 4 values; allowed: 2 2x2 matrices as 8 values"),
    (lambda d: _two_knots(d)["rt"].__setitem__(9 + 8, -7.0),     # Q_rt[2, 2] at 500 rad/s
     r"thermal.losses.rt \(matrix 2 of 2, at 500 rad/s\): smallest eigenvalue"),
    (lambda d: _one_knot(d).update(speed_grid_radps=[500.0, 500.0]),
     r"thermal.losses.speed_grid_radps = \[500.0, 500.0\]; allowed: strictly increasing"),
    (lambda d: _one_knot(d).update(speed_grid_radps=[float(x) for x in range(40)]),
     r"has 40 knots; allowed: at most 32"),
    (lambda d: _one_knot(d).update(speed_grid_radps=[-5.0]),
     r"thermal.losses.speed_grid_radps\[0\] = -5.0; allowed: a number >= 0 rad/s"),
    (lambda d: _two_knots(d)["power_terms_W"].update(ew=[1.0, 2.0, 3.0]),
     r"thermal.losses.power_terms_W.ew: has 3 values; allowed: 4, a pair \(h, p\^4\) for "
     r"each speed of speed_grid_radps, or one pair for all"),
    (lambda d: _one_knot(d)["power_terms_W"].update(wd=[5.0, -1.0]),
     r"thermal.losses.power_terms_W.wd\[1\] = -1.0; allowed: a number >= 0 W"),
    (lambda d: d["thermal"]["capacity_JpK"].update(rt=-3.0),
     r"thermal.capacity_JpK.rt = -3.0; allowed: a number > 0"),
    (lambda d: d["thermal"]["limit_degC"].update(pm=50.0),
     r"thermal.limit_degC.pm = 50 degC; allowed: above thermal.coolant_temperature_degC"),
    (lambda d: d["battery"]["soe"].update(poc_slope_WpJ=[0.1, 0.6, 0.02]),
     r"concave"),
])
def test_bad_thermal_config(edit, match):
    with pytest.raises(ConfigError, match=match):
        from_mapping(Config, _bad(edit), "x.yaml")


def test_bad_thermal_config_through_cli(tmp_path, capsys):
    from conftest import default_yaml_data, write_yaml
    data = default_yaml_data()
    data["/**"]["ros__parameters"]["thermal"]["losses"]["wd"][2 * 4 + 2] = -100.0
    f = write_yaml(tmp_path / "bad.yaml", data)
    code, _, err = run_cli(["solve", "--out", tmp_path, "--config", f, "--thermal",
                            "long-run"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert str(f) in err and "thermal.losses.wd" in err and "semidefinite" in err


def test_infeasible_long_run_exits_3(cfg, short_track, tmp_path, capsys):
    # a magnet limit 1 K above the coolant: even friction alone overheats the rotor
    tight = override(cfg, thermal__limit_degC__pm=61.0)
    with pytest.raises(InfeasibleError, match="thermal limits"):
        solve_lap(short_track, tight, "long-run")
    from conftest import default_yaml_data, write_yaml
    data = default_yaml_data()
    data["/**"]["ros__parameters"]["thermal"]["limit_degC"]["pm"] = 61.0
    f = write_yaml(tmp_path / "tight.yaml", data)
    code, _, err = run_cli(["solve", "--out", tmp_path / "o", "--config", f, "--track",
                            "short", "--thermal", "long-run"], capsys)
    errors = [line for line in err.splitlines() if "error" in line]
    assert code == 3 and len(errors) == 1 and "thermal limits" in errors[0]
    assert not (tmp_path / "o" / "summary.json").exists()


def test_a_stopped_solve_far_from_feasible_says_so(short_track):
    """Where Clarabel stops without certifying infeasibility but far from every point that
    meets the rows (the identified model's long run on the short track at a 70 degC
    coolant: no lap at Problem 2's speeds keeps the magnets under their limit), the error
    says the scenario is probably infeasible instead of asking for more iterations."""
    from pathlib import Path

    from lap_planner.core.errors import SolveError
    from lap_planner.core.params import load_config
    identified = Path(__file__).resolve().parents[1] / "docs/identification_table/config.yaml"
    hot = override(load_config(identified), thermal__coolant_temperature_degC=70.0)
    with pytest.raises((SolveError, InfeasibleError)) as caught:
        solve_lap(short_track, hot, "long-run")
    said = str(caught.value)
    assert "probably infeasible" in said or "no feasible lap" in said, said
    assert "raise solver.max_iterations" not in said


def test_not_converged_is_reported(cfg, short_track, tmp_path, capsys):
    one = override(cfg, algorithm__max_iterations=1, algorithm__tolerance_mps=1e-9,
                   thermal__coolant_temperature_degC=70.0)
    r = solve_lap(short_track, one, "long-run")
    assert not r.converged and len(r.history) == 2


@pytest.mark.slow
def test_le_mans_thesis_findings(cfg, le_mans):
    """The default car on the default track shows the thesis' qualitative findings."""
    off = solve_lap(le_mans, cfg, "off")
    cold = solve_lap(le_mans, cfg, "cold-start")
    assert cold.limiting_node(cfg) == "ew"
    assert cold.solution.lap_time_s > off.solution.lap_time_s + 0.5
    assert cold.solution.design_ratio < off.solution.design_ratio
    # the end-windings reach their limit towards the end of the lap
    ew = cold.temperatures_degC[5]
    assert np.argmax(ew) > 0.6 * ew.size
    # the plan (the trapezoid where it does not average a cell) is never cooler than the
    # re-simulation (every cell averaged), and not much hotter
    gap = cold.planned_temperatures_degC - cold.temperatures_degC
    assert gap.min() > -0.1 and gap.max() < 1.0


@pytest.mark.slow
def test_le_mans_long_run_cvt_beats_fgt(cfg, le_mans):
    """Thesis III-B/C: in the long run the magnets limit both cars, and the CVT car, slower
    when unconstrained, is faster; the thermal penalty exceeds 10 s for the FGT car."""
    cvt_cfg = override(cfg, transmission__type="cvt")
    fgt = solve_lap(le_mans, cfg, "long-run")
    cvt = solve_lap(le_mans, cvt_cfg, "long-run")
    assert fgt.limiting_node(cfg) == "pm" and cvt.limiting_node(cvt_cfg) == "pm"
    assert cvt.solution.lap_time_s < fgt.solution.lap_time_s
    off = solve_lap(le_mans, cfg, "off")
    assert fgt.solution.lap_time_s > off.solution.lap_time_s + 10.0
    assert fgt.converged and cvt.converged
    # unconstrained, the heavier, less efficient CVT car is the slower one (thesis III-C)
    assert solve_lap(le_mans, cvt_cfg, "off").solution.lap_time_s > off.solution.lap_time_s


def test_margins_hold_the_plan_below_the_limits_and_their_cost_is_reported(cfg, short_track):
    """Every node is planned to its limit less max(margin, floor); what that costs is the lap
    time against the same problem without margins (first order, at the solution's speed)."""
    from lap_planner.core.scp import margin_cost_s
    wide = override(cfg, thermal__margin_degC__pm=2.0)
    none = override(cfg, thermal__margin_floor_degC=0.0, **{
        f"thermal__margin_degC__{n}": 0.0 for n in ("sf", "rt", "pm", "st", "wd", "ew")})
    laps = {}
    for name, c in (("wide", wide), ("none", none)):
        laps[name] = solve_lap(short_track, c, "long-run")
    pm = tn.IDX["pm"]
    assert np.max(laps["wide"].temperatures_degC[pm]) <= 118.0 + 0.05      # 120 - 2
    assert np.max(laps["none"].temperatures_degC[pm]) > 119.9               # rides on 120
    assert laps["wide"].limiting_node(wide) == "pm"
    assert margin_cost_s(short_track, none, laps["none"]) is None
    cost = margin_cost_s(short_track, wide, laps["wide"])
    by_difference = laps["wide"].solution.lap_time_s - laps["none"].solution.lap_time_s
    assert cost > 0 and cost == pytest.approx(by_difference, rel=0.3)


# ---- the loss table over the motor speed (16) ---------------------------------------------------

def test_speed_weights_pass_smoothly_from_knot_to_knot_and_hold_beyond_them(cfg):
    knots = np.array([300.0, 450.0, 900.0])
    w = np.linspace(0.0, 1200.0, 2401)
    weights = np.array(motor.speed_weights(knots, w))
    assert weights.min() >= 0.0 and np.allclose(weights.sum(axis=0), 1.0)
    # 1 at its own knot, 0 at the others: the table's matrices are its values at the knots
    at = np.array(motor.speed_weights(knots, knots))
    np.testing.assert_allclose(at, np.eye(knots.size), atol=1e-15)
    # between two knots the weight of the right one is 3 t^2 - 2 t^3 of the position t
    inside = (w > 450.0) & (w < 900.0)
    t = (w[inside] - 450.0) / 450.0
    np.testing.assert_allclose(weights[2][inside], 3 * t**2 - 2 * t**3, rtol=1e-12)
    assert np.all(weights[0][w <= 300.0] == 1.0) and np.all(weights[-1][w >= 900.0] == 1.0)
    # continuous with a continuous slope: no kink at a knot (a linear reading has one)
    slope = np.diff(weights, axis=1) / np.diff(w)
    step = np.abs(np.diff(slope, axis=1)).max()
    linear = np.array([np.interp(w, knots, np.eye(knots.size)[j]) for j in range(3)])
    kink = np.abs(np.diff(np.diff(linear, axis=1) / np.diff(w), axis=1)).max()
    assert step < 0.02 * kink
    # so that the table is a convex combination of PSD matrices: PSD at every speed
    table = speed_table(cfg, tuple(knots))
    for n in NODE_NAMES:
        q = motor.loss_matrices_at(table.thermal, n, w)
        assert np.linalg.eigvalsh(q).min() >= -1e-9 * np.abs(q).max(), n
    assert motor.speed_weights((0.0,), w) == [1.0]


def test_a_table_of_one_matrix_at_every_speed_plans_as_that_matrix(cfg, short_track):
    """The same physics written as a three-knot table (a factor per node in the SOCP's cones)
    and as one Q_i (one factor for all nodes): the same Algorithm 1, to the solver's
    accuracy."""
    one = first_knot(cfg)
    table = override(one, thermal__losses__speed_grid_radps=[300.0, 600.0, 900.0],
                     **{f"thermal__losses__{n}": list(getattr(one.thermal.losses, n)) * 3
                        for n in NODE_NAMES})
    a, b = solve_lap(short_track, table, "long-run"), solve_lap(short_track, one, "long-run")
    assert a.solution.lap_time_s == pytest.approx(b.solution.lap_time_s, rel=1e-6)
    np.testing.assert_allclose(a.temperatures_degC, b.temperatures_degC, atol=0.02)


def test_problem3_reads_the_table_at_the_plans_own_motor_speed(cfg, short_track):
    """At Algorithm 1's fixed point the losses the SOCP charged are the table's at the plan's
    own motor speed, power and temperatures (tight, and never below them)."""
    table = speed_table(cfg)
    lap = solve_lap(short_track, table, "long-run")
    assert lap.converged
    p = lap.solution.profile
    exact = motor.node_losses_W(table.thermal, p.omega_m_radps, p.P_m_W / table.motor.count,
                                p.theta_degC[:, :-1])
    assert np.min(p.node_losses_W - exact) > -0.01 * exact.max()
    assert np.max(np.abs(p.node_losses_W - exact)) < 0.01 * exact.max()
    # and the table matters: its first knot's matrices alone charge the same plan less
    low = motor.node_losses_W(first_knot(table).thermal, p.omega_m_radps,
                              p.P_m_W / table.motor.count, p.theta_degC[:, :-1])
    assert np.sum(exact) > 1.05 * np.sum(low)
    # Algorithm 1's measure of the table's reading: none at the plan's own ratio, and a
    # reading at a ratio 20 % off charges some node more than 1 % of its heat wrongly
    from lap_planner.core.scp import table_reading_error
    assert table_reading_error(table, p, p.gamma) == 0.0
    assert table_reading_error(table, p, 1.2 * p.gamma) > 0.01



def test_power_terms_are_convex_and_problem3_charges_them_tightly(cfg, short_track):
    """(16)'s power terms h(p) = sqrt(p^2 + delta^2) - delta and p^4: h is |p| within delta
    and both are convex; with them on every node of a speed table with copper's factor, the
    losses Problem 3 charged at Algorithm 1's fixed point are the model's at the plan's own
    speed, power and temperatures (tight, never below), and the terms matter (the same plan
    without them loses less)."""
    p = np.linspace(-1.5, 1.5, 3001) * motor.POWER_REF_W
    h, q = motor.power_terms(p)
    pn = p / motor.POWER_REF_W
    assert np.all(np.abs(h - np.abs(pn)) <= motor.HYPERBOLA_DELTA + 1e-12)
    assert np.min(np.diff(h, 2)) >= 0 and np.min(np.diff(q, 2)) >= 0 and h.min() == 0.0
    shaped = power_shaped(copper_factor(speed_table(cfg)))
    lap = solve_lap(short_track, shaped, "long-run")
    assert lap.converged
    prof = lap.solution.profile
    args = (prof.omega_m_radps, prof.P_m_W / shaped.motor.count, prof.theta_degC[:, :-1])
    exact = motor.node_losses_W(shaped.thermal, *args)
    assert np.min(prof.node_losses_W - exact) > -0.01 * exact.max()
    assert np.max(np.abs(prof.node_losses_W - exact)) < 0.01 * exact.max()
    plain = motor.node_losses_W(copper_factor(speed_table(cfg)).thermal, *args)
    assert np.sum(exact) > 1.02 * np.sum(plain)


@pytest.mark.parametrize("scenario", ["cold-start", "long-run"])
def test_problem3_reads_a_temperature_factor_at_the_plans_own_temperatures(cfg, short_track,
                                                                           scenario):
    """The windings' losses times copper's 1 + beta (theta - 20 degC): Algorithm 1 iterates
    the temperatures the SOCP reads the factor at to a fixed point, where the losses it
    charged are the factor's at the plan's own temperatures (tight, never below), its
    temperatures are the re-simulation's (which integrates the factor at its own) within
    1 degC and never cooler (the cell averages and the trapezoid's ends), and the
    lap is slower than without the factor (hotter windings lose more)."""
    hot = copper_factor(cfg)
    lap = solve_lap(short_track, hot, scenario)
    assert lap.converged
    p = lap.solution.profile
    exact = motor.node_losses_W(hot.thermal, p.omega_m_radps, p.P_m_W / hot.motor.count,
                                p.theta_degC[:, :-1])
    assert np.min(p.node_losses_W[4:] - exact[4:]) > -0.01 * exact[4:].max()
    assert np.max(np.abs(p.node_losses_W[4:] - exact[4:])) < 0.01 * exact[4:].max()
    assert np.max(lap.temperatures_degC - p.theta_degC) < 0.01       # never cooler
    assert np.min(lap.temperatures_degC - p.theta_degC) > -1.0
    plain = solve_lap(short_track, cfg, scenario)
    assert lap.solution.lap_time_s > plain.solution.lap_time_s
    # and the factor matters: without it the same plan's windings lose less
    cold = motor.node_losses_W(cfg.thermal, p.omega_m_radps, p.P_m_W / hot.motor.count,
                               p.theta_degC[:, :-1])
    assert np.sum(exact[5]) > 1.2 * np.sum(cold[5])


def test_the_completed_square_equals_the_quadratic_form_at_every_row():
    """Problem 3's cones of (16) hold only the unknown features: with the known rows c (the
    constant one and a speed; the constant alone stays in the square) completed out,
    |F (y - y0)|^2 + s equals x^T Q x at any y, s >= 0, also where Q_yy is singular (a
    direction of y that costs nothing) and with every row known (then F is empty and s is
    the whole form)."""
    import cvxpy as cp
    from lap_planner.core.ocp import _completed_square
    rng = np.random.default_rng(3)
    n = 7
    a = rng.normal(size=(n, 4, 3))
    q = np.einsum("nia,nja->nij", a, a)                  # PSD of rank 3 in 4 features
    speed = rng.uniform(0.2, 1.5, n)
    for known in ([0], [0, 1], [0, 1, 2, 3]):
        values = rng.normal(size=(4, n))
        values[0] = 1.0
        values[1] = speed
        x = [values[j] if j in known else cp.Variable(n) for j in range(4)]
        factor, y, offset, s = _completed_square(q, x)
        assert len(y) == (4 if known == [0] else 4 - len(known)) and np.all(s >= 0)
        for j, row in enumerate(x):
            if isinstance(row, cp.Variable):
                row.value = values[j]
        ys = np.array([r.value if isinstance(r, cp.Expression) else r for r in y])
        z = (np.einsum("nab,bn->na", factor, ys) if y else np.zeros((n, 0))) - offset
        exact = np.einsum("in,nij,jn->n", values, q, values)
        assert np.allclose(np.sum(z ** 2, axis=1) + s, exact, rtol=1e-9, atol=1e-12)

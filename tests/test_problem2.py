"""Problem 2 (speed-independent SOCP): optimality against independent checks, invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from conftest import override, run_cli
from lap_planner.core.errors import InfeasibleError
from lap_planner.core.models.motor import max_motor_force_N
from lap_planner.core.ocp import solve_problem2
from lap_planner.core.params import GRAVITY_MPS2
from lap_planner.core.reference import forward_backward_lap_time, forward_backward_speed
from lap_planner.core.track import load_track


@pytest.fixture(scope="module")
def short_fgt(cfg, short_track):
    return solve_problem2(short_track, cfg)


@pytest.fixture(scope="module")
def le_mans_fgt(cfg, le_mans):
    return solve_problem2(le_mans, cfg)


@pytest.mark.parametrize("which", ["short_fgt", "le_mans_fgt"])
def test_lap_time_equals_forward_backward_pass(request, cfg, which):
    sol = request.getfixturevalue(which)
    track = request.getfixturevalue("short_track" if which == "short_fgt" else "le_mans")
    assert sol.energy_used_J < 0.98 * cfg.battery.energy_budget_J     # energy is abundant
    fb = forward_backward_lap_time(track, cfg, sol.design_ratio)
    assert sol.lap_time_s == pytest.approx(fb, rel=5e-4)               # issue: 0.05 %
    assert sol.lap_time_s == pytest.approx(fb, rel=1e-6)               # what we reach
    v_fb = forward_backward_speed(track, cfg, sol.design_ratio)
    np.testing.assert_allclose(sol.profile.v_mps, v_fb, rtol=1e-4, atol=1e-3)


def test_optimal_ratio_equals_forward_backward_minimum(cfg, short_track, short_fgt):
    best = minimize_scalar(lambda g: forward_backward_lap_time(short_track, cfg, g),
                           bounds=(2.0, 10.0), method="bounded", options={"xatol": 1e-7})
    assert short_fgt.design_ratio == pytest.approx(best.x, rel=1e-5)
    assert short_fgt.lap_time_s == pytest.approx(best.fun, rel=1e-6)


def test_fixed_ratio_is_respected_and_never_faster(cfg, short_track, short_fgt):
    fixed = override(cfg, transmission__fgt__gear_ratio=4.0)
    sol = solve_problem2(short_track, fixed)
    assert sol.design_ratio == 4.0
    assert np.all(sol.profile.gamma == 4.0)
    assert sol.lap_time_s >= short_fgt.lap_time_s - 1e-6
    assert sol.lap_time_s == pytest.approx(forward_backward_lap_time(short_track, fixed, 4.0),
                                           rel=1e-6)


@pytest.mark.parametrize("which", ["short_fgt", "le_mans_fgt"])
def test_profile_invariants(request, cfg, which):
    sol = request.getfixturevalue(which)
    p = sol.profile
    ds = p.s_m[1] - p.s_m[0]
    assert sol.lap_time_s == pytest.approx(np.sum(ds / p.v_mps), rel=1e-12)
    assert np.all(p.v_mps <= p.v_max_mps * (1 + 1e-6))
    assert sol.energy_used_J <= cfg.battery.energy_budget_J * (1 + 1e-7)
    # limits (12)-(14) hold on the reported profile
    assert np.all(np.abs(p.F_m_N) <= max_motor_force_N(cfg, p.gamma, p.v_mps) * (1 + 1e-6) + 1)
    assert np.all(p.omega_m_radps <= cfg.motor.max_speed_radps * (1 + 1e-6))
    # the loss relaxations are tight: P_dc = P_m + alpha P_m^2 / n
    alpha = cfg.motor.loss_alpha_perW / cfg.motor.count
    f_dc = p.F_m_N + alpha * p.F_m_N ** 2 * p.v_mps
    np.testing.assert_allclose(p.F_dc_N, f_dc, rtol=1e-4, atol=2.0)
    assert p.t_s[0] == 0 and p.t_s[-1] + ds / p.v_mps[-1] == pytest.approx(sol.lap_time_s)


def test_scarce_energy_is_slower_and_regenerates(cfg, short_track, short_fgt):
    budget = 0.6 * short_fgt.energy_used_J
    scarce = solve_problem2(short_track, override(cfg, battery__energy_budget_J=budget))
    assert scarce.lap_time_s > short_fgt.lap_time_s + 0.5
    assert scarce.energy_used_J == pytest.approx(budget, rel=1e-5)        # energy binds
    p = scarce.profile
    braking = np.roll(p.v_mps, -1) < p.v_mps - 0.5
    assert np.min(p.P_b_W[braking]) < -50e3                              # regeneration
    assert np.all(np.diff(p.E_b_J) <= 1e-6 + np.maximum(0, -p.P_b_W[:-1]) * 1e9)


def test_le_mans_scarce_30_mj(cfg, le_mans, le_mans_fgt):
    scarce = solve_problem2(le_mans, override(cfg, battery__energy_budget_J=30e6))
    assert scarce.lap_time_s > le_mans_fgt.lap_time_s
    assert scarce.energy_used_J == pytest.approx(30e6, rel=1e-5)
    assert np.min(scarce.profile.P_b_W) < -100e3


@pytest.mark.parametrize("track_name", ["short", "le_mans"])
def test_cvt_never_slower_than_fgt_same_car(cfg, track_name):
    track = load_track(track_name, 10.0)
    fgt = solve_problem2(track, cfg)
    # same mass and efficiency; the CVT range [g_max / c, g_max] contains the FGT optimum
    same = override(cfg, transmission__type="cvt", transmission__cvt__extra_mass_kg=0.0,
                    transmission__cvt__efficiency=cfg.transmission.fgt.efficiency)
    cvt = solve_problem2(track, same)
    assert cvt.lap_time_s <= fgt.lap_time_s + 1e-6
    # ... also when gamma_max is pinned so that the FGT ratio is the bottom of its range
    pinned = override(same, transmission__cvt__gear_ratio_max=fgt.design_ratio
                      * same.transmission.cvt.coverage)
    cvt_pinned = solve_problem2(track, pinned)
    assert cvt_pinned.lap_time_s <= fgt.lap_time_s + 1e-6
    g = cvt_pinned.profile.gamma
    assert np.all(g >= fgt.design_ratio * (1 - 1e-6))


def test_default_cvt_car_slower_unconstrained(cfg, le_mans, le_mans_fgt):
    """Thesis III-C: unconstrained, the heavier, less efficient CVT car loses to the FGT."""
    cvt = solve_problem2(le_mans, override(cfg, transmission__type="cvt"))
    assert cvt.lap_time_s > le_mans_fgt.lap_time_s


def _write_track(path, segments):
    import yaml
    path.write_text(yaml.safe_dump({"name": path.stem, "segments": segments}))
    return str(path)


def test_constant_radius_track_hand_computed(cfg, tmp_path):
    radius = 150.0
    f = _write_track(tmp_path / "circle.yaml", [
        {"type": "arc", "radius_m": radius, "angle_deg": 180, "direction": "left"},
        {"type": "arc", "radius_m": radius, "angle_deg": 180, "direction": "left"}])
    track = load_track(f, 10.0)
    sol = solve_problem2(track, cfg)
    veh, m = cfg.vehicle, cfg.mass_kg
    # m v^2 / R = mu (m g + 0.5 rho ClA v^2)
    v = math.sqrt(veh.tyre_friction * m * GRAVITY_MPS2
                  / (m / radius - 0.5 * veh.tyre_friction * veh.air_density_kgpm3
                     * veh.downforce_area_m2))
    assert sol.lap_time_s == pytest.approx(2 * math.pi * radius / v, rel=1e-6)
    np.testing.assert_allclose(sol.profile.v_mps, v, rtol=1e-6)


def test_straight_with_hairpin_hand_computed(cfg, tmp_path):
    """Accelerate from a hairpin at constant torque, brake at max_deceleration, no drag:
    v^2 grows by 2 a x, so times are (v_top - v_h) / a and (v_top - v_h) / b."""
    car = override(cfg, vehicle__drag_coefficient=0.0, vehicle__rolling_resistance=0.0,
                   vehicle__downforce_area_m2=0.0, transmission__fgt__gear_ratio=4.0,
                   motor__power_pieces_c1_Nm=(), motor__power_pieces_c2_W=())  # (13) alone
    r_hp, straight = 5.0, 80.0
    f = _write_track(tmp_path / "hairpin.yaml", [
        {"type": "arc", "radius_m": r_hp, "length_m": 5.0, "direction": "left"},
        {"type": "straight", "length_m": straight}])
    ds = 0.25
    track = load_track(f, ds)
    sol = solve_problem2(track, car)
    m, veh, mot = car.mass_kg, car.vehicle, car.motor
    a = car.drivetrain_efficiency * mot.count * mot.max_torque_Nm * 4.0 \
        / veh.wheel_radius_m / m
    b = veh.max_deceleration_mps2
    v_h = math.sqrt(veh.tyre_friction * GRAVITY_MPS2 * r_hp)
    x_top = b * straight / (a + b)
    v_top = math.sqrt(v_h ** 2 + 2 * a * x_top)
    assert max_motor_force_N(car, 4.0, v_top) == pytest.approx(a * m / 0.98, rel=1e-9)  # torque
    t_hand = 5.0 / v_h + (v_top - v_h) / a + (v_top - v_h) / b
    assert sol.lap_time_s == pytest.approx(t_hand, rel=0.01)              # ds = 0.25 m
    assert np.max(sol.profile.v_mps) == pytest.approx(v_top, rel=0.01)


def test_energy_budget_too_small_is_infeasible(cfg, short_track, tmp_path, capsys):
    with pytest.raises(InfeasibleError, match="energy budget"):
        solve_problem2(short_track, override(cfg, battery__energy_budget_J=1e5))
    code, _, err = run_cli(["solve", "--out", tmp_path, "--track", "short",
                            "--energy-mj", "0.1"], capsys)
    errors = [line for line in err.splitlines() if "error" in line]
    assert code == 3 and len(errors) == 1 and "energy budget of 0.1 MJ" in errors[0]
    assert not (tmp_path / "summary.json").exists()


def test_grid_convergence(cfg):
    """ds = 10 m is close to ds = 5 m (within 0.07 s on the prototype of the design)."""
    t10 = solve_problem2(load_track("short", 10.0), cfg).lap_time_s
    t5 = solve_problem2(load_track("short", 5.0), cfg).lap_time_s
    assert abs(t10 - t5) < 0.005 * t5


def test_a_failed_solve_is_retried_cheapest_first(monkeypatch):
    """A point that fails the acceptance test is solved again with a longer equilibration,
    then with iterative refinement (``conic.RETRIES``); an accepted one is not."""
    import cvxpy as cp
    from lap_planner.core import conic
    x = cp.Variable(3)
    problem = cp.Problem(cp.Minimize(cp.sum(x)), [cp.SOC(x[0], x[1:]), x[1:] >= 1])
    tried = []
    once = conic._solve_once

    def spy(*args, **kwargs):
        tried.append((kwargs.get("equilibrate_max_iter", 10), kwargs["iterative_refinement"]))
        return once(*args, **kwargs)
    monkeypatch.setattr(conic, "_solve_once", spy)
    ok = conic.solve(problem, max_iter=100, tol=1e-8, iterative_refinement=False)
    assert ok.status == "optimal" and ok.attempts == 1 and tried == [(10, False)]
    assert ok.objective == pytest.approx(2 + math.sqrt(2), rel=1e-6)
    tried.clear()
    stuck = conic.solve(problem, max_iter=1, tol=1e-8, iterative_refinement=False)
    assert stuck.status.startswith("failed") and stuck.attempts == 3
    assert tried == [(10, False), (25, False), (10, True)]
    tried.clear()
    refined = conic.solve(problem, max_iter=1, tol=1e-8, iterative_refinement=True)
    assert refined.attempts == 2 and tried == [(10, True), (25, True)]


def test_power_pieces_are_rows_of_13_the_forward_backward_pass_agrees(cfg, le_mans):
    """Further pieces of (13) (``motor.power_pieces_*``, here the identification's chords of
    the plant's power envelope, the defaults'): the envelope is the least of the torque
    line, the thesis' line and every piece; Problem 2 with them matches the
    forward-backward pass on the same envelope (1e-6) and is slower than without them; the
    plan's motor torque then never exceeds the plant's own envelope (by 0.1 N*m, the
    chord's sampling), where the thesis' one line lets it by over 20 N*m at the knee."""
    from lap_planner.core.identify import fit_motor_limits
    from lap_planner.core.plant import Motor
    fit = fit_motor_limits(cfg, 5)
    c1, c2 = fit["power_pieces_c1_Nm"], fit["power_pieces_c2_W"]
    assert len(c1) == len(c2) == 5
    car = override(cfg, motor__power_pieces_c1_Nm=c1, motor__power_pieces_c2_W=c2,
                   transmission__fgt__gear_ratio=4.0)
    plain = override(cfg, transmission__fgt__gear_ratio=4.0, motor__power_pieces_c1_Nm=(),
                     motor__power_pieces_c2_W=())                   # the thesis' line alone
    v = np.linspace(5.0, 90.0, 50)
    r, n = 4.0 / cfg.vehicle.wheel_radius_m, cfg.motor.count
    lines = [n * cfg.motor.max_torque_Nm * r * np.ones_like(v),
             n * (cfg.motor.power_limit_c1_Nm * r + cfg.motor.power_limit_c2_W / v)]
    lines += [n * (a * r + b / v) for a, b in zip(c1, c2)]
    np.testing.assert_allclose(max_motor_force_N(car, 4.0, v), np.min(lines, axis=0),
                               rtol=1e-12)
    sol, base = solve_problem2(le_mans, car), solve_problem2(le_mans, plain)
    assert sol.lap_time_s == pytest.approx(forward_backward_lap_time(le_mans, car, 4.0),
                                           rel=1e-6)
    assert sol.lap_time_s > base.lap_time_s + 0.1
    plant = Motor(cfg.plant.motor, cfg.motor.max_speed_radps)
    for s, excess in ((sol, 0.1), (base, None)):
        p = s.profile
        omega = p.gamma * p.v_mps / cfg.vehicle.wheel_radius_m
        torque = np.abs(p.F_m_N) * cfg.vehicle.wheel_radius_m / (p.gamma * n)
        over = np.max(torque - plant.max_torque_Nm(omega))
        if excess is None:
            assert over > 20.0
        else:
            assert over < excess


def test_the_conic_solver_keeps_a_quadratic_objective():
    """A quadratic term of the objective reaches Clarabel (it was once dropped silently):
    the projection of (1, 2) on x0 + x1 <= 2 inside a cone is (0.5, 1.5), objective 0.5."""
    import cvxpy as cp
    from lap_planner.core import conic
    x = cp.Variable(2)
    budget, cone = cp.sum(x) <= 2.0, cp.norm(x) <= 10.0
    problem = cp.Problem(cp.Minimize(cp.sum_squares(x - np.array([1.0, 2.0]))), [budget, cone])
    res = conic.solve(problem, max_iter=100, tol=1e-9, iterative_refinement=False,
                      duals=[budget, cone])
    assert res.status == "optimal"
    np.testing.assert_allclose(x.value, [0.5, 1.5], atol=1e-6)
    assert res.objective == pytest.approx(0.5, abs=1e-6) and res.rel_gap < 1e-6
    # the duals asked for: 2 (x - a) + lambda = 0 on the budget, so lambda = 1 = -d obj / d 2;
    # the cone does not bind
    assert res.duals[budget.id] == pytest.approx(1.0, abs=1e-6)
    assert np.all(np.abs(res.duals[cone.id]) < 1e-6)

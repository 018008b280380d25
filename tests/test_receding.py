"""Receding-horizon Algorithm 1 (core.receding) and the planner's supervision (core.online)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import more_power, override
from lap_planner.core.errors import LapPlannerError, SolveError
from lap_planner.core.models import thermal as tn
from lap_planner.core.models.motor import max_motor_force_N
from lap_planner.core.online import OnlinePlanner
from lap_planner.core.params import NODE_NAMES
from lap_planner.core.receding import Replanner
from lap_planner.core.signals import VehicleState, command_at, default_ratio
from lap_planner.core.signals import BatteryReading, NodeTemperature, TrackPosition


@pytest.fixture(scope="module")
def planner(cfg):
    """Replans on a uniform 20 m horizon (the far cells are tested on their own below)."""
    return Replanner(override(cfg, track__name="short", planner__ds_m=20.0,
                              planner__far_ds_m=0.0))


@pytest.fixture(scope="module")
def reference(planner):
    return planner.reference()


def state_on(plan, s, dtheta=0.0, de=0.0):
    p = plan.sample(s)
    return VehicleState(s_m=s, v_mps=float(p["v_mps"]), theta_degC=p["theta_degC"] + dtheta,
                        energy_J=float(p["E_b_J"]) + de)


def test_reference_is_the_offline_long_run_and_fixes_the_ratio(planner, reference):
    assert reference.closed and reference.source == "reference"
    assert planner.cfg.transmission.fgt.gear_ratio == pytest.approx(reference.design_ratio)
    # the long-run condition: the network ends where it started
    lim = tn.limits_degC(planner.cfg.thermal)
    assert np.all(reference.theta_degC.max(axis=1) <= lim + 0.5)
    assert reference.E_end_J == pytest.approx(
        reference.E_b_J[-1] - (reference.E_b_J[-2] - reference.E_b_J[-1]), rel=0.05)


def test_replan_on_the_reference_state_reproduces_the_reference(planner, reference):
    plan = planner.replan(state_on(reference, 0.0), reference, reference)
    assert plan.closed and plan.d_m[0] == 0.0
    assert plan.lap_time_s == pytest.approx(reference.lap_time_s, rel=2e-3)


@pytest.mark.parametrize("s0", [505.0, 1777.0, 2990.0])
def test_replan_from_a_measured_state_mid_lap(planner, reference, s0):
    hot = np.array([0, 0, 3.0, 0, 0, 0])               # magnets 3 K above the reference
    state = state_on(reference, s0, dtheta=hot)
    plan = planner.replan(state, reference, reference)
    # starts at the first node ahead of the car, covers one lap, crosses the line once
    assert 0 <= (plan.start_m - s0) % planner.lap_length_m < planner.track.cell_m.max() + 1e-9
    assert plan.d_m[-1] + planner.track.cell_m.max() == pytest.approx(planner.lap_length_m)
    # the network starts at the measured state (re-simulated, exact losses) ...
    np.testing.assert_allclose(plan.theta_degC[:, 0], state.theta_degC, atol=1e-9)
    # ... keeps the limits after the first step and ends no hotter than the long-run state
    lim = tn.limits_degC(planner.cfg.thermal)
    assert np.all(plan.theta_degC[:, 1:].max(axis=1) <= np.maximum(lim, state.theta_degC) + 1.0)
    # the battery: this lap's rest, then a fresh allocation from the line
    budget = planner.cfg.battery.energy_budget_J
    line = int(round((planner.lap_length_m - plan.start_m) / planner.track.cell_m.max()))
    if line < len(plan.d_m):
        assert plan.E_b_J[0] == pytest.approx(state.energy_J)
        assert plan.E_b_J[line] == pytest.approx(budget) and plan.E_b_J[line - 1] > 0
    else:                          # the first node ahead is over the line: a new lap
        assert plan.s_m[0] == pytest.approx(0.0) and plan.E_b_J[0] == pytest.approx(budget)
    # a hotter magnet costs time, never gains it
    assert plan.lap_time_s >= reference.lap_time_s - 0.05


def test_a_replan_over_the_line_owes_nothing_of_the_lap_it_leaves(planner, reference):
    """A replan from the last half cell before the line starts the next lap: its battery is
    the next lap's allocation and its end the reference's, whatever the lap being finished
    left (a replan that carried that lap's deficit into the next once ended 1.9 MJ short of
    the reference, and ``replay --compare`` could not reproduce it from the plan's start)."""
    s = planner.lap_length_m - 0.25 * planner.track.cell_m[-1]
    plans = [planner.replan(state_on(reference, s, de=de), reference, reference)
             for de in (0.0, -0.8 * planner.cfg.battery.energy_budget_J)]
    assert all(p.s_m[0] == pytest.approx(0.0) for p in plans)
    budget = planner.cfg.battery.energy_budget_J
    assert all(p.E_b_J[0] == pytest.approx(budget) for p in plans)
    np.testing.assert_allclose(plans[1].F_m_N, plans[0].F_m_N, atol=1e-6)
    assert plans[1].E_end_J == pytest.approx(plans[0].E_end_J, rel=1e-9)


def test_hotter_start_is_slower(planner, reference):
    cool = planner.replan(state_on(reference, 800.0), reference, reference)
    hot = planner.replan(state_on(reference, 800.0, dtheta=np.array([0, 0, 15.0, 0, 0, 0])),
                         reference, reference)
    assert hot.lap_time_s > cool.lap_time_s + 0.05


def test_open_horizon(cfg, reference):
    short = Replanner(override(cfg, track__name="short", planner__ds_m=20.0,
                               planner__horizon_m=1000.0, planner__far_ds_m=0.0))
    short.fix_ratio(reference.design_ratio)
    plan = short.replan(state_on(reference, 100.0), reference, reference)
    ds = short.track.cell_m.max()
    assert not plan.closed and plan.d_m[-1] == pytest.approx((math.ceil(1000.0 / ds) - 1) * ds)
    assert plan.lap_time_s < 0.5 * reference.lap_time_s


@pytest.fixture(scope="module")
def far(cfg, reference):
    """The same planner with cells of 100 m beyond the first 600 m of its horizon."""
    r = Replanner(override(cfg, track__name="short", planner__ds_m=20.0, planner__near_m=600.0,
                           planner__far_ds_m=100.0))
    r.fix_ratio(reference.design_ratio)
    return r


@pytest.mark.parametrize("s0", [0.0, 1100.0])
def test_far_cells_keep_the_near_grid_the_line_and_the_tightest_corner(far, s0):
    idx, closed = far.horizon_nodes(s0)
    keep = far.far_nodes(idx)
    track, _ = far._horizon_track(idx, closed)
    cells = track.cell_m
    ds = far.track.cell_m.max()
    near = track.s_m < 600.0 - ds
    np.testing.assert_allclose(cells[near], ds)                   # the planner grid near the car
    assert np.all(cells <= 100.0 + ds) and cells.sum() == pytest.approx(far.lap_length_m)
    assert 0 in idx[keep]                                         # the line stays a node
    assert track.n_points < 0.5 * idx.size
    # each kept node owns the planner nodes nearest it: the tightest corner survives, and
    # no corner is seen twice or lost (a coarse cell never hides an apex)
    fine = np.abs(far.track.curvature_1pm[idx])
    assert np.abs(track.curvature_1pm).max() == pytest.approx(fine.max())
    assert set(np.round(np.abs(track.curvature_1pm), 12)) <= set(np.round(fine, 12))


def test_far_cells_change_the_plan_near_the_car_little(planner, far, reference):
    """What the car drives before the next replan (the first few hundred metres) is planned on
    the same grid either way; the far cells change only what the plan leaves for later."""
    hot = np.array([0, 0, 2.0, 0, 1.0, 3.0])
    state = state_on(reference, 300.0, dtheta=hot)
    fine = planner.replan(state, reference, reference)
    coarse = far.replan(state, reference, reference)
    assert coarse.d_m.size < 0.6 * fine.d_m.size
    assert coarse.start_m == fine.start_m and coarse.closed
    np.testing.assert_allclose(coarse.theta_degC[:, 0], state.theta_degC, atol=1e-9)
    d = np.linspace(0.0, 500.0, 51)
    # (the force to 15 % of its largest: where a lift before a braking zone begins moves by
    # two cells, 40 m, with the magnets' limit binding and priced 1.9 s/K against 1.0 s/K)
    for key, tol in (("v_mps", 1.5), ("F_m_N", 0.15 * np.abs(fine.F_m_N).max())):
        np.testing.assert_allclose(np.interp(d, coarse.d_m, getattr(coarse, key)),
                                   np.interp(d, fine.d_m, getattr(fine, key)), atol=tol)
    lim = np.maximum(tn.limits_degC(far.cfg.thermal), state.theta_degC)
    assert np.all(coarse.theta_degC[:, 1:].max(axis=1) <= lim + 0.5)
    # both lap times come from the same left-point sum: coarser cells only lengthen it
    assert fine.lap_time_s <= coarse.lap_time_s < fine.lap_time_s * 1.03


def test_commands_follow_the_plan(planner, reference):
    c = command_at(planner.cfg, reference, 1234.0)
    p = reference.sample(1234.0)
    assert c.F_m_N == pytest.approx(float(p["F_m_N"])) and c.v_mps == pytest.approx(
        float(p["v_mps"]))
    ratio = c.gamma * planner.cfg.vehicle.final_drive_ratio / planner.cfg.vehicle.wheel_radius_m
    assert c.torque_Nm == pytest.approx(c.F_m_N / (planner.cfg.motor.count * ratio))
    assert c.omega_m_radps <= planner.cfg.motor.max_speed_radps * 1.001


def test_a_car_behind_its_replans_start_follows_the_start_not_the_lap_after(planner,
                                                                           reference):
    """A replan starts at the node ahead of the car, which reaches it only later (at 0.1 m/s
    never, before the next replan). Until then its setpoint is the plan's start, planned from
    the car's own state, not the plan's end one lap on: there the plan brakes from race speed
    into the next corner, and that braking kept a crawling car crawling (a restarted planner
    held it at 0.1 m/s before the hairpin for minutes). The reference lap stays periodic."""
    i = int(np.argmin(np.diff(reference.v_mps)))          # the hardest braking of the lap
    s = float(reference.s_m[i]) + 1.0                     # just past a node: next one ahead
    slow = VehicleState(s_m=s, v_mps=0.1, theta_degC=reference.sample(s)["theta_degC"],
                        energy_J=float(reference.sample(s)["E_b_J"]))
    plan = planner.replan(slow, reference, reference)
    assert plan.closed and plan.start_m > s and not plan.periodic
    cmd = command_at(planner.cfg, plan, s)
    assert cmd.F_m_N == pytest.approx(float(plan.F_m_N[0])) and cmd.F_m_N > 0
    assert cmd.v_mps == pytest.approx(float(plan.v_mps[0]))
    # the reference behind its start (the line) reads its last cell toward the start
    last = reference.s_m[-1]
    mid = 0.5 * (last + reference.lap_length_m)
    assert reference.periodic and float(reference.sample(mid)["v_mps"]) == pytest.approx(
        0.5 * (reference.v_mps[-1] + reference.v_mps[0]))


def test_injected_solver_failure(planner, reference):
    from lap_planner.ros import worker          # the planner node's solver process
    with pytest.raises(SolveError, match="injected"):
        worker.replan(state_on(reference, 0.0), reference, reference, injected="a test")


def test_default_ratio_reaches_top_speed(cfg):
    g = default_ratio(cfg)
    veh = cfg.vehicle
    omega = g * veh.final_drive_ratio / veh.wheel_radius_m * veh.top_speed_mps
    assert omega == pytest.approx(cfg.motor.max_speed_radps)


# ---- OnlinePlanner: inputs, fallbacks, safe setpoints ------------------------------------------

@pytest.fixture
def online(planner, reference):
    core = OnlinePlanner(cfg=planner.cfg, lap_length_m=planner.lap_length_m,
                         v_max_at=planner.v_max_at)
    core.accept_reference(reference)
    return core


def feed(core, t, s=500.0, v=50.0, theta=80.0, energy=40e6, skip=()):
    if "position" not in skip:
        core.on_position(TrackPosition(t, s, v), t)
    if "battery" not in skip:
        core.on_battery(BatteryReading(t, energy, 700.0, 100.0), t)
    for n in NODE_NAMES:
        if n not in skip:
            core.on_temperature(NodeTemperature(t, n, theta), t)


def check_command(core, c, s):
    values = (c.F_m_N, c.torque_Nm, c.gamma, c.v_mps, c.omega_m_radps)
    assert all(math.isfinite(x) for x in values)
    assert abs(c.F_m_N) <= 1.001 * float(max_motor_force_N(core.cfg, c.gamma, max(c.v_mps, 1)))
    assert 0 <= c.v_mps <= 1.001 * core.v_max_at(s)


def test_no_reference_yet_gives_a_safe_command(planner):
    core = OnlinePlanner(cfg=planner.cfg, lap_length_m=planner.lap_length_m,
                         v_max_at=planner.v_max_at)
    c = core.setpoint(0.0)
    assert c.F_m_N == 0.0 and c.v_mps == pytest.approx(0.6 * planner.v_max_at(0.0))
    assert core.fallback_active and core.status(0.0).level == "warn"


def test_follows_a_fresh_plan_and_counts_fallbacks(online, planner, reference):
    feed(online, 1.0)
    plan = planner.replan(online.state(1.0), reference, reference)
    online.accept_plan(plan, 1.0, 0.3)
    s = plan.start_m + 1.0                       # on the plan (short of it: the one before)
    c = online.setpoint(1.02, s)
    assert not online.fallback_active and online.fallbacks == 0
    assert c.F_m_N == pytest.approx(command_at(planner.cfg, plan, s).F_m_N)
    st = online.status(1.02)
    assert st.level == "ok" and st.values["replans"] == 1 and st.values["replan_latency_s"] == "0.3"


def test_nan_temperature_is_rejected_and_goes_stale(online, planner, reference):
    feed(online, 1.0)
    online.accept_plan(planner.replan(online.state(1.0), reference, reference), 1.0, 0.3)
    online.setpoint(1.05)
    assert not online.fallback_active
    assert online.on_temperature(NodeTemperature(1.1, "pm", float("nan")), 1.1) is not None
    assert online.temperatures["pm"].value == 80.0          # the last good value is kept
    assert "pm" in online.status(1.1).message
    # other inputs keep coming, the magnet sensor does not: stale -> fallback to the reference
    for t in np.arange(1.1, 2.0, 0.02):
        feed(online, t, s=500 + 50 * (t - 1), skip=("pm",))
    c = online.setpoint(2.0)
    assert online.fallback_active and "temperature pm" in online.fallback_reason
    assert online.state(2.0) is None                        # no replan from a stale state
    check_command(online, c, online.position_at(2.0))
    assert c.F_m_N == pytest.approx(command_at(planner.cfg, reference,
                                               online.position_at(2.0)).F_m_N)
    assert online.fallbacks == 1


def test_a_battery_reading_from_before_the_line_is_the_last_laps(online):
    """Just over the line the last battery reading may still be the lap it left (10 Hz
    against the position's 50 Hz): a state then has the new lap's allocation in full, and
    the reading again once one comes after the line."""
    budget = online.cfg.battery.energy_budget_J
    feed(online, 10.0, s=online.lap_length_m - 5.0, energy=6e6)
    assert online.state(10.0).energy_J == 6e6
    online.on_position(TrackPosition(10.1, 2.0, 60.0), 10.1)         # over the line
    assert online.laps_done == 1 and online.state(10.1).energy_J == budget
    online.on_battery(BatteryReading(10.15, budget - 1e5, 700.0, 100.0), 10.15)
    assert online.state(10.15).energy_J == budget - 1e5


def test_stale_battery_falls_back_then_recovers(online):
    feed(online, 1.0)
    for t in np.arange(1.0, 2.0, 0.02):
        feed(online, t, s=500 + 50 * (t - 1), skip=("battery",))
    online.setpoint(2.0)
    assert online.fallback_active and "battery" in online.fallback_reason
    assert "battery" in online.status(2.0).message


def test_backward_jump_is_rejected_then_relocalised(online):
    feed(online, 1.0, s=1000.0, v=50.0)
    fault = online.on_position(TrackPosition(1.02, 850.0, 50.0), 1.02)
    assert fault and "jumped back" in fault
    assert online.position_at(1.02) == pytest.approx(1001.0)      # dead-reckoned
    # a line crossing is not a jump
    feed(online, 2.0, s=2990.0, v=50.0)
    assert online.on_position(TrackPosition(2.4, 10.0, 50.0), 2.4) is None
    # a jump that persists beyond relocalise_after_s is accepted
    feed(online, 3.0, s=1000.0)
    for t in np.arange(3.02, 4.2, 0.02):
        online.on_position(TrackPosition(t, 800.0 + 50 * (t - 3.02), 50.0), t)
    assert online.position_at(4.2) == pytest.approx(800.0 + 50 * 1.18, abs=2.0)


def test_replan_failure_keeps_the_plan_and_reports_an_error(online, planner, reference):
    feed(online, 1.0)
    plan = planner.replan(online.state(1.0), reference, reference)
    online.accept_plan(plan, 1.0, 0.3)
    online.replan_failed("Clarabel stopped", 1.5)
    st = online.status(1.5)
    assert st.level == "error" and "replan failed" in st.message
    assert online._choose(1.5)[0] is plan                    # still the latest good plan
    feed(online, 40.0)
    online.setpoint(40.0)
    assert online.fallback_active and "older" in online.fallback_reason


def test_out_of_range_command_is_replaced(online, reference):
    feed(online, 1.0)
    import dataclasses
    bad = dataclasses.replace(reference, F_m_N=reference.F_m_N * 0 + 1e9)
    online.accept_plan(bad, 1.0, 0.1)
    c = online.setpoint(1.0)
    check_command(online, c, online.position_at(1.0))
    assert c.F_m_N == 0.0


def test_a_reading_just_over_the_envelope_is_held_to_it(online, reference):
    """A plan's force read between nodes crosses the convex power-limited envelope a little
    (0.2 % at 60-66 m/s): held to the envelope, not replaced by the safe command (which
    brakes the car to 60 % of v_max); 2 % past it here, regenerating."""
    import dataclasses
    feed(online, 1.0)
    cfg = online.cfg
    envelope = np.array([float(max_motor_force_N(cfg, g, max(v, 1.0)))
                         for g, v in zip(reference.gamma, reference.v_mps)])
    online.accept_plan(dataclasses.replace(reference, F_m_N=-1.02 * envelope), 1.0, 0.1)
    s = online.position_at(1.0)
    c = online.setpoint(1.0)
    check_command(online, c, s)
    assert c.v_mps == pytest.approx(float(reference.sample(s)["v_mps"]))
    assert c.F_m_N == pytest.approx(-float(max_motor_force_N(cfg, c.gamma, c.v_mps)))
    # a target speed 2 % over v_max is held to it; 20 % over is no plan: the safe command
    v_max = np.array([online.v_max_at(x) for x in reference.d_m + reference.start_m])
    online.accept_plan(dataclasses.replace(reference, v_mps=1.02 * v_max), 1.0, 0.1)
    c = online.setpoint(1.0)
    assert c.v_mps == pytest.approx(online.v_max_at(s)) and c.F_m_N != 0.0
    online.accept_plan(dataclasses.replace(reference, v_mps=1.2 * v_max), 1.0, 0.1)
    assert online.setpoint(1.0).v_mps == pytest.approx(0.6 * online.v_max_at(s))


def test_invalid_inputs_never_raise(online):
    for t in (TrackPosition(1, float("inf"), 3), TrackPosition(1, 5, -3),
              TrackPosition(1, 1e9, 3)):
        assert online.on_position(t, 1.0) is not None
    assert online.on_battery(BatteryReading(1, float("nan"), 1, 1), 1.0) is not None
    assert online.on_temperature(NodeTemperature(1, "xx", 50.0), 1.0) is not None
    assert online.on_temperature(NodeTemperature(1, "wd", 1e4), 1.0) is not None
    assert isinstance(online.status(1.0).message, str)


def test_replanner_errors_are_lap_planner_errors(planner, reference):
    bad = VehicleState(s_m=0.0, v_mps=50.0, theta_degC=np.full(6, 400.0), energy_J=1.0)
    with pytest.raises(LapPlannerError):
        planner.replan(bad, reference, reference)


# ---- motor protection: the derate below every plan ---------------------------------------------

def _at_force(reference, sign):
    """A lap position [m] where the reference drives (sign 1) or regenerates (-1) hard."""
    i = int(np.argmax(sign * reference.F_m_N))
    return float(reference.d_m[i])


def _ew(core, t, degC, s):
    """Every input fresh at ``t``, the car standing at ``s``, the end-windings at ``degC``."""
    feed(core, t, s=s, v=0.1, skip=("ew",))
    core.on_temperature(NodeTemperature(t, "ew", degC), t)


@pytest.mark.parametrize("sign", [1, -1])
def test_force_is_derated_as_a_node_nears_its_limit(online, reference, sign):
    """Full force at the planning limit (limit - margin), none at the limit, linear between;
    regeneration is derated too (the driver brakes mechanically for the rest)."""
    cfg = online.cfg
    limit = cfg.thermal.limit_degC.ew
    margin = float(tn.margins_degC(cfg.thermal)[NODE_NAMES.index("ew")])
    s = _at_force(reference, sign)
    feed(online, 1.0, s=s, v=0.1)
    full = command_at(cfg, reference, s)
    assert online.setpoint(1.0, s_m=s) == full and online.derate == 1.0
    for t, (degC, k) in enumerate([(limit - margin, 1.0), (limit - margin / 2, 0.5),
                                   (limit, 0.0), (limit + 3.0, 0.0)]):
        _ew(online, 1.2 + t, degC, s)               # more than a second apart: no rate
        _ew(online, 1.4 + t, degC, s)               # steady
        c = online.setpoint(1.4 + t, s_m=s)
        assert online.derate == pytest.approx(k, abs=1e-9)
        assert c.F_m_N == pytest.approx(k * full.F_m_N) and sign * c.F_m_N >= 0
        assert c.torque_Nm == pytest.approx(k * full.torque_Nm)
        assert (c.gamma, c.v_mps) == (full.gamma, full.v_mps)
    st = online.status(4.4).values
    assert float(st["derate"]) == 0.0 and st["derated_setpoints"] == 3


def test_a_rising_temperature_is_derated_earlier_and_the_derate_can_be_off(online, reference):
    cfg = online.cfg
    limit = cfg.thermal.limit_degC.ew
    s = _at_force(reference, 1)
    _ew(online, 1.0, limit - 0.6, s)
    _ew(online, 1.1, limit - 0.6, s)
    online.setpoint(1.1, s_m=s)
    assert online.derate == 1.0                      # steady 0.6 below: beyond the margin
    _ew(online, 1.2, limit - 0.5, s)                 # rising at 1 degC/s
    online.setpoint(1.2, s_m=s)
    lookahead = cfg.planner.derate_lookahead_s
    margin = float(tn.margins_degC(cfg.thermal)[NODE_NAMES.index("ew")])
    assert online.derate == pytest.approx((0.5 - 1.0 * lookahead) / margin, abs=1e-6)
    off = OnlinePlanner(cfg=override(cfg, planner__thermal_derate=False),
                        lap_length_m=online.lap_length_m, v_max_at=online.v_max_at)
    off.accept_reference(reference)
    feed(off, 1.0, s=s, v=0.1, theta=limit + 5.0)
    assert off.setpoint(1.0, s_m=s) == command_at(cfg, reference, s) and off.derate == 1.0


def test_drive_is_held_to_what_keeps_the_car_at_v_max(online, reference):
    """Where the reference drives, on a stretch whose v_max is 30 m/s: far below it the
    plan's force; at it the force that holds the speed against the drag (the plant, given
    it, neither speeds up nor brakes); over it no drive; braking untouched; 0 = off."""
    from lap_planner.core.models.vehicle import drag_force_N
    from lap_planner.core.plant import Plant, PlantState
    cfg = override(online.cfg, planner__vmax_hold_s=0.25)
    tau = cfg.planner.vmax_hold_s
    core = OnlinePlanner(cfg=cfg, lap_length_m=online.lap_length_m, v_max_at=online.v_max_at,
                         track_v_max_at=lambda s: 30.0)
    core.accept_reference(reference)
    s = _at_force(reference, 1)
    full = command_at(cfg, reference, s)
    eta = cfg.drivetrain_efficiency
    given = {}
    for t, (v, force) in enumerate([
            (10.0, full.F_m_N),
            (30.0, float(drag_force_N(cfg, cfg.mass_kg, 30.0, 0.0)) / eta),
            (29.9, (float(drag_force_N(cfg, cfg.mass_kg, 29.9, 0.0))
                    + cfg.mass_kg * 0.1 / tau) / eta),
            (31.0, 0.0)]):
        feed(core, 1.0 + 0.1 * t, s=s, v=v)            # (the car standing still: no jump)
        c = core.setpoint(1.0 + 0.1 * t, s_m=s)
        assert c.F_m_N == pytest.approx(min(force, full.F_m_N), rel=1e-9, abs=1e-9)
        assert c.torque_Nm == pytest.approx(full.torque_Nm * c.F_m_N / full.F_m_N)
        assert (c.gamma, c.v_mps) == (full.gamma, full.v_mps)
        given[v] = c
    held = given[30.0]
    state = PlantState(t_s=0.0, s_m=s, v_mps=30.0, theta_degC=np.full(6, 80.0),
                       energy_J=40e6)
    out = Plant(cfg).step(state, held.F_m_N, held.gamma, held.v_mps, lambda x: 30.0, 0.0, 0.01)
    assert state.v_mps == pytest.approx(30.0, abs=1e-6) and out.brake_W == 0.0
    brake = _at_force(reference, -1)
    feed(core, 6.0, s=brake, v=31.0)
    assert core.setpoint(6.0, s_m=brake) == command_at(cfg, reference, brake)
    off = OnlinePlanner(cfg=override(cfg, planner__vmax_hold_s=0.0),
                        lap_length_m=online.lap_length_m, v_max_at=online.v_max_at,
                        track_v_max_at=lambda s: 30.0)
    off.accept_reference(reference)
    feed(off, 1.0, s=s, v=31.0)
    assert off.setpoint(1.0, s_m=s) == full


def test_replans_read_a_temperature_factor_at_the_last_plans_temperatures(cfg):
    """With the windings' copper factor the reference is Algorithm 1's fixed point, so a
    replan from the reference's own state, reading the factor at the reference's
    temperatures, reproduces it; a replan that read it at the planning limits (no previous
    temperatures) would charge the same lap more heat and plan it slower."""
    from conftest import copper_factor
    hot = Replanner(copper_factor(override(cfg, track__name="short", planner__ds_m=20.0,
                                           planner__far_ds_m=0.0)))
    ref = hot.reference()
    plan = hot.replan(state_on(ref, 0.0), ref, ref)
    assert plan.lap_time_s == pytest.approx(ref.lap_time_s, rel=2e-3)
    lim = tn.limits_degC(hot.cfg.thermal)
    assert np.all(plan.theta_degC.max(axis=1) <= lim)
    from dataclasses import replace
    at_limits = replace(ref, theta_degC=np.broadcast_to(lim[:, None], ref.theta_degC.shape))
    assert hot.replan(state_on(ref, 0.0), at_limits, ref).lap_time_s > plan.lap_time_s + 0.05


def test_replans_price_their_energy_on_the_diagnostics(cfg, online):
    """A replan's duals (vbar held, over its horizon): with scarce energy one more MJ in the
    battery now is worth lap time, as a finite difference of two replans says; a limit that
    does not bind over the horizon (the long-run end state binds instead) is worth 0; the
    planner's status carries them."""
    scarce = Replanner(override(cfg, track__name="short", planner__ds_m=20.0,
                                planner__far_ds_m=0.0, battery__energy_budget_J=8e6))
    ref = scarce.reference()
    plan = scarce.replan(state_on(ref, 800.0), ref, ref)
    more, less = (scarce.replan(state_on(ref, 800.0, de=d), ref, ref) for d in (1e5, -1e5))
    prices = plan.prices
    assert prices.energy_s_per_MJ < -0.1
    assert prices.energy_s_per_MJ == pytest.approx((more.lap_time_s - less.lap_time_s) / 0.2,
                                                   rel=0.05)
    assert np.all(prices.limit_s_per_K == 0.0)
    feed(online, 1.0)
    online.accept_plan(plan, 1.0, 0.3)
    values = online.status(1.0).values
    assert float(values["energy_s_per_MJ"]) == pytest.approx(prices.energy_s_per_MJ,
                                                             rel=1e-5)   # 6 digits
    assert float(values["limit_s_per_K_pm"]) == 0.0


def test_replans_price_power_and_vmax_per_metre_as_two_replans_say(cfg):
    """The latched plan's per-node prices (race strategy issue, item 2, per replan): summed
    over the metres a change covers, the horizon's change, as a finite difference of two
    replans from the same state says: 0.5 kW more or less per motor everywhere, and v_max
    0.2 m/s higher or lower over 100 m of the slowest corner ahead. Both are the duals of
    Problem 3 at its vbar (the replan's own fixed point): close, not exact."""
    scarce = override(cfg, track__name="short", planner__ds_m=20.0, planner__far_ds_m=0.0,
                      battery__energy_budget_J=8e6)
    rp = Replanner(scarce)
    ref = rp.reference()
    assert ref.prices is not None and ref.prices.vmax_s_per_mpsm.size == ref.d_m.size
    state = state_on(ref, 800.0)
    plan = rp.replan(state, ref, ref)
    prices = plan.prices
    cell = np.diff(np.append(plan.d_m, plan.d_m[-1] + rp.track.cell_m[-1]))
    assert prices.power_s_per_kWm.shape == prices.vmax_s_per_mpsm.shape == plan.d_m.shape
    assert np.all(prices.power_s_per_kWm <= 0) and np.all(prices.vmax_s_per_mpsm <= 0)

    def horizon_time(planner):
        return planner.replan(state, ref, ref).lap_time_s

    d = 500.0        # W per motor; 2 kW moves the knee of the torque line and the first
    #                  piece by 12 rad/s, enough to bend the difference by 1.6 %
    power = [horizon_time(Replanner(more_power(rp.cfg, k))) for k in (d, -d)]
    predicted = np.sum(prices.power_s_per_kWm * cell) * scarce.motor.count * d / 1e3
    assert predicted < -0.005                  # -0.0121 s against -0.0130 s (2026-12-23)
    assert predicted == pytest.approx((power[0] - power[1]) / 2, rel=0.1)
    # the slowest corner of the horizon, where the plan runs at v_max
    ahead = (plan.d_m > 100.0) & (plan.d_m < plan.d_m[-1] - 100.0)
    nodes = (plan.s_m / rp.track.cell_m[0]).round().astype(int) % rp.track.n_points
    apex = int(np.flatnonzero(ahead)[np.argmin(rp.v_max_mps[nodes][ahead])])
    corner = nodes[apex - 2:apex + 3]
    assert np.sum(prices.vmax_s_per_mpsm[apex - 2:apex + 3]) < 0
    laps = []
    for k in (0.2, -0.2):
        bumped = Replanner(rp.cfg)               # the reference's ratio, v_max moved
        bumped.v_max_mps = rp.v_max_mps.copy()
        bumped.v_max_mps[corner] += k
        laps.append(horizon_time(bumped))
    predicted = np.sum((prices.vmax_s_per_mpsm * cell)[apex - 2:apex + 3]) * 0.2
    assert predicted < -0.05                   # -0.0726 s against -0.0714 s
    assert predicted == pytest.approx((laps[0] - laps[1]) / 2, rel=0.05, abs=1e-3)

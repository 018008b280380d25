"""A race on one energy budget (``battery.stint_budget_J``, race strategy issue, item 4): the
plant's battery is never refilled at the line, the replans' battery runs through it and ends
on the stint plan's energy, the stint plans keep a reserve back until the flag, and the
planner learns how much more the car draws than its plans predict. Also what every replan
now keeps: its first node no faster than the car can be there, and a car that has not reached
a new plan's first node follows the plan before it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from conftest import run_cli
from lap_planner.core.errors import ConfigError
from lap_planner.core.estimation import ConsumptionEstimator
from lap_planner.core.models.battery import RaceEnergy
from lap_planner.core.online import OnlinePlanner
from lap_planner.core.params import NODE_NAMES, load_config, with_overrides
from lap_planner.core.receding import Replanner
from lap_planner.core.signals import (BatteryReading, NodeTemperature, TrackPosition,
                                      VehicleState, command_at)
from lap_planner.core.simulation import Simulation
from lap_planner.core.track import load_track

BUDGET_J = 36e6            # four laps of the short track at about 9 MJ: it binds


@pytest.fixture(scope="module")
def race():
    cfg = with_overrides(load_config(None), {"track.name": "short", "planner.stint_laps": 4,
                                             "battery.stint_budget_J": BUDGET_J})
    r = Replanner(cfg)
    ref = r.reference()
    r.fix_ratio(ref.design_ratio)
    return r, ref


def test_one_budget_needs_a_race_planned_as_a_stint(capsys):
    with pytest.raises(ConfigError, match="battery.stint_budget_J .* planner.stint_laps = 0"):
        with_overrides(load_config(None), {"battery.stint_budget_J": BUDGET_J})
    per_lap = load_config(None)
    assert RaceEnergy.of(per_lap) == RaceEnergy(per_lap.battery.energy_budget_J, True)
    for argv, names in ((["--stint-energy-mj", "30"], "with --stint"),
                        (["--stint", "--stint-energy-mj", "-1"], "> 0 MJ"),
                        (["--stint", "--stint-energy-mj", "nan"], "> 0 MJ")):
        code, _, err = run_cli(["race", "--out", "/tmp/never", "--track", "short", *argv],
                               capsys)
        err = err.strip().splitlines()
        assert code == 2 and len(err) == 1 and "--stint-energy-mj" in err[0] \
            and names in err[0], err


def test_the_plants_battery_is_not_refilled_at_the_line(race):
    r, ref = race
    cfg = r.cfg
    sim = Simulation(cfg, load_track("short", cfg.track.ds_m, cfg.track.curvature_smoothing_m))
    assert sim.state.energy_J == BUDGET_J
    while sim.completed_laps < 2:
        sim.step(command_at(cfg, ref, sim.lap_position_m))
    lap1, lap2 = sim.laps
    used = lap1.energy_used_J + lap2.energy_used_J
    assert 5e6 < lap2.energy_used_J < 15e6
    assert sim.state.energy_J == pytest.approx(BUDGET_J - used, abs=1e5)   # to the step's draw
    assert sim.energy_min_J <= sim.state.energy_J + 1e-6
    # its state of energy is read against the race's pack: half the budget is half full
    assert sim.plant.battery.ocv_V(0.5 * BUDGET_J) == pytest.approx(
        Simulation(load_config(None), sim.track).plant.battery.ocv_V(25e6))


def test_a_replan_over_the_line_draws_on_what_is_left_of_the_budget(race):
    r, ref = race
    s = r.lap_length_m - 300.0                           # the line 300 m ahead
    at = ref.sample(s)
    state = VehicleState(s_m=s, v_mps=float(at["v_mps"]), theta_degC=at["theta_degC"],
                         energy_J=12e6, lap=1)
    targets = r.stint(state, 3)                          # laps 2-4 from here, as if at the line
    assert targets.E_b_J[0, 0] == pytest.approx(12e6, rel=1e-6)
    reserve = r.cfg.planner.stint_reserve_fraction * BUDGET_J
    assert targets.E_b_J[-1, -1] >= reserve - 1e3
    assert np.all(np.diff(targets.E_b_J.reshape(-1)[:-1]) < 5e5)   # never refilled
    plan = r.replan(state, ref, ref, targets)
    assert 0 in plan.s_m.round(6) or np.any(np.diff(plan.s_m) < 0)   # it crosses the line
    assert np.all(np.diff(plan.E_b_J) < 5e5)                         # ... without a refill
    assert plan.E_end_J >= -1e3
    # a car that draws 20 % more than its plans predict plans with less
    thrifty = r.replan(dataclasses.replace(state, energy_scale=1.2), ref, ref, targets)
    assert thrifty.lap_time_s > plan.lap_time_s


@pytest.mark.parametrize("iterations", [1, 2])
def test_a_plan_made_with_a_consumption_scale_is_in_the_batterys_terms(race, iterations):
    """A replan of a car that draws k times what the model says plans in the model's terms
    and publishes the battery's: its first node is the measured energy, its drop k times
    the model's, and the estimator reads the model's drop back (it learns k, not k / k).
    Whatever the Problem 3 solves per replan (the solve loop once reused k as its count)."""
    r, ref = race
    cfg = with_overrides(r.cfg, {"planner.replan_iterations": iterations})
    rr = Replanner(cfg)
    rr.fix_ratio(ref.design_ratio)
    at = ref.sample(600.0)
    state = VehicleState(s_m=600.0, v_mps=float(at["v_mps"]), theta_degC=at["theta_degC"],
                         energy_J=20e6, lap=1, energy_scale=1.15)
    plan = rr.replan(state, ref, ref)
    assert plan.energy_scale == 1.15
    assert plan.E_b_J[0] == pytest.approx(20e6, rel=1e-9)
    unit = rr.replan(dataclasses.replace(state, energy_scale=1.0), ref, ref)
    assert unit.energy_scale == 1.0 and unit.E_b_J[0] == pytest.approx(20e6, rel=1e-9)
    est = ConsumptionEstimator(prior_J=1.0)
    s0, s1 = float(plan.s_m[0]), float(plan.s_m[len(plan.s_m) // 2])
    drop = float(plan.sample(s0)["E_b_J"]) - float(plan.sample(s1)["E_b_J"])
    est.stretch(plan, s0, 20e6)
    est.stretch(None, s1, 20e6 - drop)                 # the car drew what the plan said
    assert est.scale == pytest.approx(1.15, rel=1e-3)


def test_the_grid_state_is_the_starts_and_a_race_off_it_is_told(race):
    """The first stint plan is made before the start from the grid state: at the line at the
    configured start speed, cold, the race's battery full; a first measured state off it (a
    warm motor, another speed, less energy) is named, one within the tolerance is not."""
    r, _ = race
    grid = r.grid_state()
    assert (grid.s_m, grid.lap, grid.energy_J) == (0.0, 0, BUDGET_J)
    assert grid.v_mps == min(r.cfg.planner.start_speed_mps, r.v_max_at(0.0))
    assert np.all(grid.theta_degC == r.cfg.thermal.coolant_temperature_degC)
    assert r.off_grid(dataclasses.replace(grid, v_mps=grid.v_mps + 1.0,
                                          theta_degC=grid.theta_degC + 1.0)) is None
    warm = grid.theta_degC.copy()
    warm[5] += 10.0
    assert "ew at" in r.off_grid(dataclasses.replace(grid, theta_degC=warm))
    assert "speed" in r.off_grid(dataclasses.replace(grid, v_mps=grid.v_mps - 10.0))
    assert "battery" in r.off_grid(dataclasses.replace(grid, energy_J=0.9 * BUDGET_J))


def test_the_last_lap_is_planned_to_the_flag(race):
    r, ref = race
    at = ref.sample(500.0)
    state = VehicleState(s_m=500.0, v_mps=float(at["v_mps"]), theta_degC=at["theta_degC"],
                         energy_J=8e6, lap=3)
    targets = r.stint(dataclasses.replace(state, s_m=0.0), 1)
    assert targets.is_last(3) and not targets.is_last(2)
    core = OnlinePlanner(cfg=r.cfg, lap_length_m=r.lap_length_m, v_max_at=r.v_max_at)
    core.accept_stint(targets)
    core.laps_done = 3
    assert not core.race_over()
    core.laps_done = 4                                   # past the flag: no more replans
    assert core.race_over()
    plan = r.replan(state, ref, ref, targets)
    assert not plan.closed and plan.s_m[-1] > plan.s_m[0]           # it stops at the line
    assert plan.d_m[-1] < r.lap_length_m - 500.0
    assert Replanner.to_flag(np.array([7, 8, 9, 0, 1])).tolist() == [7, 8, 9, 0, 1]  # < 4 left
    assert Replanner.to_flag(np.array([5, 6, 7, 8, 0, 1])).tolist() == [5, 6, 7, 8]
    assert Replanner.to_flag(np.arange(5)).tolist() == [0, 1, 2, 3, 4]   # no line ahead


def test_a_replan_starts_no_faster_than_the_car_can_be_at_its_first_node(race):
    r, ref = race
    i = int(np.argmax(ref.v_mps))
    s = float(ref.s_m[i]) - 5.0                          # the fastest node 5 m ahead
    at = ref.sample(s)
    slow = VehicleState(s_m=s, v_mps=20.0, theta_degC=at["theta_degC"], energy_J=20e6, lap=1)
    plan = r.replan(slow, ref, ref)
    hi = r.reachable_mps(r.cfg, slow, ref, float(plan.s_m[0]))
    assert 20.0 < hi < 25.0                              # 5 m of the motor's envelope
    assert plan.v_mps[0] <= hi * (1 + 1e-4)
    assert ref.v_mps[i] > 2 * hi                         # where the free start would be


def test_the_consumption_estimate_learns_the_ratio_and_ignores_bad_readings(race):
    r, ref = race
    est = ConsumptionEstimator()
    assert est.scale == 1.0
    energy = 30e6
    for k in range(30):                     # stretches of 300 m within the lap, 20 % more drawn
        s = 300.0 * (k % 8)
        est.stretch(ref, s, energy)
        planned = float(ref.sample(s)["E_b_J"]) - float(ref.sample(s + 300.0)["E_b_J"])
        energy -= 1.2 * planned
        est.stretch(None, s + 300.0, energy)
    assert est.scale == pytest.approx(1.2, abs=0.02)
    est.stretch(ref, s, math.nan)                         # a NaN closes nothing
    est.stretch(ref, s + 100.0, math.nan)
    assert est.scale == pytest.approx(1.2, abs=0.02)
    est.stretch(ref, 0.0, 1e12)                          # an absurd jump is left out
    est.stretch(None, 300.0, 0.0)
    assert est.scale == pytest.approx(1.2, abs=0.02)
    est.reset()
    assert est.scale == 1.0
    # the planner of a race on one budget keeps one and reports it
    core = OnlinePlanner(cfg=r.cfg, lap_length_m=r.lap_length_m, v_max_at=r.v_max_at)
    per_lap = OnlinePlanner(cfg=load_config(None), lap_length_m=1.0, v_max_at=lambda s: 1.0)
    assert core.consumption is not None and per_lap.consumption is None
    core.accept_reference(ref)
    core.on_position(TrackPosition(1.0, 100.0, 50.0), 1.0)
    core.on_battery(BatteryReading(1.0, 30e6, 700.0, 100.0), 1.0)
    assert core.status(1.0).values["energy_scale"] == "1"


def test_a_car_short_of_a_new_plans_start_follows_the_plan_before(race):
    r, ref = race
    core = OnlinePlanner(cfg=r.cfg, lap_length_m=r.lap_length_m, v_max_at=r.v_max_at)
    core.accept_reference(ref)
    t = 1.0
    core.on_position(TrackPosition(t, 1000.0, 40.0), t)
    core.on_battery(BatteryReading(t, 30e6, 700.0, 100.0), t)
    for n, th in zip(NODE_NAMES, ref.sample(1000.0)["theta_degC"]):
        core.on_temperature(NodeTemperature(t, n, float(th)), t)
    state = core.state(t)
    plan = r.replan(state, ref, ref)
    core.accept_plan(plan, t, 0.0, planned_from_s=t)
    assert plan.start_m > 1000.0 and not plan.covers(1000.0) and ref.covers(1000.0)
    assert plan.covers(plan.start_m + 1.0)
    behind = core.setpoint(t, 1000.0)                    # short of its first node
    assert behind.F_m_N == pytest.approx(command_at(r.cfg, ref, 1000.0).F_m_N)
    on = core.setpoint(t, plan.start_m + 1.0)
    assert on.F_m_N == pytest.approx(command_at(r.cfg, plan, plan.start_m + 1.0).F_m_N)


def test_drive_is_derated_inside_the_reserve_and_regeneration_is_not(race):
    r, ref = race
    core = OnlinePlanner(cfg=r.cfg, lap_length_m=r.lap_length_m, v_max_at=r.v_max_at)
    core.accept_reference(ref)
    reserve = r.cfg.planner.stint_reserve_fraction * BUDGET_J
    drive = float(ref.s_m[int(np.argmax(ref.F_m_N))])           # full drive there
    regen = float(ref.s_m[int(np.argmin(ref.F_m_N))])           # braking with the motor
    for energy, factor in ((2 * reserve, 1.0), (0.5 * reserve, 1 / 3), (0.2 * reserve, 0.0)):
        t = 10.0
        slow = 0.5 * float(ref.sample(drive)["v_mps"])      # (well below v_max: no hold)
        core.on_position(TrackPosition(t, drive, slow), t)
        core.on_battery(BatteryReading(t, energy, 700.0, 100.0), t)
        for n, th in zip(NODE_NAMES, ref.sample(drive)["theta_degC"]):
            core.on_temperature(NodeTemperature(t, n, float(th)), t)
        assert core.energy_factor() == pytest.approx(factor)
        cmd = core.setpoint(t, drive)
        assert cmd.F_m_N == pytest.approx(factor * command_at(r.cfg, ref, drive).F_m_N)
        assert core.setpoint(t, regen).F_m_N == pytest.approx(
            command_at(r.cfg, ref, regen).F_m_N)                 # < 0: untouched
    per_lap = OnlinePlanner(cfg=load_config(None), lap_length_m=1.0, v_max_at=lambda s: 1.0)
    assert per_lap.energy_factor() == 1.0


def test_what_a_neutralisation_saved_and_what_the_laps_after_drew_is_accounted():
    """summary.json's neutralisation energy: the laps it touched against the stint plan they
    were raced to before it, the laps after against the same plan; none without a plan made
    before it or a lap after it."""
    from lap_planner.ros.race import neutralisation_energy
    plans = {0: ([70.0] * 3, [9e6, 9e6, 8e6]), 1: ([70.0] * 2, [9.5e6, 9.5e6])}
    laps = [{"number": k + 1, "lap_time_s": t, "energy_used_J": e}
            for k, (t, e) in enumerate([(75.0, 7e6), (72.0, 9.6e6), (72.0, 9.4e6)])]
    yellow = {"at_s": 30.0, "until_s": 60.0, "start_energy_J": 20e6, "end_energy_J": 19e6}
    e = neutralisation_energy(yellow, plans, laps)
    assert e["plan_before_from_lap"] == 1 and e["used_J"] == 1e6
    assert e["saved_J"] == pytest.approx(9e6 - 7e6)
    assert [a["lap"] for a in e["laps_after"]] == [2, 3]
    assert [a["planned_J"] for a in e["laps_after"]] == [9.5e6, 9.5e6]   # the plan after
    assert e["used_after_J"] == pytest.approx((9.6e6 - 9e6) + (9.4e6 - 8e6))
    # over the line into lap 2: both laps touched, one after
    across = dict(yellow, until_s=80.0)
    e = neutralisation_energy(across, plans, laps)
    assert e["saved_J"] == pytest.approx((9e6 - 7e6) + (9e6 - 9.6e6))
    assert [a["lap"] for a in e["laps_after"]] == [3]
    assert neutralisation_energy(dict(yellow, until_s=150.0), plans, laps) is None  # no lap after
    assert neutralisation_energy(yellow, {1: plans[1]}, laps) is None   # no plan before it


def test_the_consumption_estimate_counts_the_plan_before_up_to_a_new_plans_first_node(race):
    """A replan starts at the first node ahead of the car, which follows the plan before up
    to it: a stretch opened short of the new plan's start counts the plan before's drop there
    (a car that draws exactly what it follows is at scale 1; counted on the new plan alone,
    its nil drop behind its start made the car seem to draw more than planned)."""
    r, ref = race
    at = ref.sample(610.0)
    state = VehicleState(s_m=610.0, v_mps=float(at["v_mps"]), theta_degC=at["theta_degC"],
                         energy_J=20e6, lap=1)
    plan = r.replan(state, ref, ref)
    assert plan.start_m > 610.0 and not plan.periodic
    s1 = plan.start_m + 150.0
    e = lambda p, s: float(p.sample(s)["E_b_J"])                     # noqa: E731
    drawn = (e(ref, 610.0) - e(ref, plan.start_m)) + (e(plan, plan.start_m) - e(plan, s1))
    est = ConsumptionEstimator(prior_J=1.0)
    est.stretch(plan, 610.0, 20e6, prior=ref)
    est.stretch(None, s1, 20e6 - drawn)
    assert est.scale == pytest.approx(1.0, rel=1e-3)
    assert ConsumptionEstimator.planned_drop(plan, ref, 610.0, s1) == pytest.approx(drawn)
    # the next plan taken before the car reached this one's start: all on the plan before
    short = 0.5 * (610.0 + plan.start_m)
    assert ConsumptionEstimator.planned_drop(plan, ref, 610.0, short) == pytest.approx(
        e(ref, 610.0) - e(ref, short))
    # on or past the start the plan before has no part
    assert ConsumptionEstimator.planned_drop(plan, None, plan.start_m, s1) == pytest.approx(
        e(plan, plan.start_m) - e(plan, s1))

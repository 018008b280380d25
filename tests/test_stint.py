"""`lap-planner stint`: N laps planned together, the network's temperatures carried across
the lines. What the design guarantees: one stacked lap is the cold-start lap; a stint is no
faster than N laps that each start cold (a cooler start is never slower: the network is
monotone) and no slower than N long-run laps (a feasible stint), nor than the laps planned
one at a time to the long run's start state; every lap keeps its energy, or the stint its
budget; the network is continuous across the lines and its re-simulation holds the limits."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from conftest import run_cli
from lap_planner.core.errors import ConfigError
from lap_planner.core.models import thermal as tn
from lap_planner.core.params import NODE_NAMES, load_config
from lap_planner.core.scp import solve_lap
from lap_planner.core.stint import neutralisation_table, plan_stint
from lap_planner.core.track import load_track
from lap_planner.report.files import NEUTRALISATION_COLUMNS, STINT_COLUMNS

DS_M = 30.0


@pytest.fixture(scope="module")
def short():
    return load_track("short", DS_M), load_config(None)


@pytest.fixture(scope="module")
def stints(short):
    track, cfg = short
    return {m: plan_stint(track, cfg, 3, m) for m in ("stacked", "independent")}


def test_one_stacked_lap_is_the_cold_start_lap(short):
    track, cfg = short
    stint = plan_stint(track, cfg, 1, "stacked")
    lap = solve_lap(track, cfg, "cold-start")
    assert stint.total_time_s == pytest.approx(lap.solution.lap_time_s, rel=1e-7)
    assert stint.laps[0].energy_used_J == pytest.approx(lap.solution.energy_used_J, rel=1e-6)
    np.testing.assert_allclose(stint.lap.temperatures_degC, lap.temperatures_degC, atol=1e-3)


@pytest.mark.slow
def test_a_stint_lies_between_cold_laps_and_long_run_laps_and_beats_independent_laps(
        short, stints):
    track, cfg = short
    cold = solve_lap(track, cfg, "cold-start").solution.lap_time_s
    run = solve_lap(track, cfg, "long-run").solution.lap_time_s
    stacked, independent = stints["stacked"], stints["independent"]
    assert stacked.converged and independent.converged
    assert 3 * cold - 1e-6 <= stacked.total_time_s <= 3 * run + 1e-6
    assert stacked.total_time_s <= independent.total_time_s + 1e-6
    # the laps get slower as the motor heats; the independent plan pays for ending every lap
    # at the long run's state (measured 4 % on this track)
    times = [lap.lap_time_s for lap in stacked.laps]
    assert times[0] <= times[1] + 1e-6
    assert independent.total_time_s > 1.01 * stacked.total_time_s


@pytest.mark.parametrize("method", ["stacked", "independent"])
def test_the_network_is_carried_across_the_lines_and_holds_its_limits(stints, short, method):
    track, cfg = short
    stint = stints[method]
    n = track.n_points
    laps = stint.laps
    coolant = cfg.thermal.coolant_temperature_degC
    np.testing.assert_allclose(laps[0].start_temperature_degC, coolant)
    for before, after in zip(laps, laps[1:]):
        np.testing.assert_array_equal(before.end_temperature_degC, after.start_temperature_degC)
    # the plan's own network is continuous at the lines too (no lap restarts it)
    planned = stint.lap.planned_temperatures_degC
    assert planned.shape == (6, 3 * n + 1)
    np.testing.assert_allclose(planned[:, 0], coolant, atol=1e-6)
    limit = tn.limits_degC(cfg.thermal)
    assert np.all(np.max(stint.lap.temperatures_degC, axis=1) <= limit)
    # later laps start hot: the stint is not three cold laps
    hot = laps[1].start_temperature_degC
    assert np.all(hot > coolant + 1.0) and hot[NODE_NAMES.index("ew")] > coolant + 50.0
    for lap in laps:
        assert lap.energy_used_J <= cfg.battery.energy_budget_J * (1 + 1e-6)
    assert stint.lap_index.tolist() == [1] * n + [2] * n + [3] * n


@pytest.mark.slow
def test_a_stint_budget_binds_and_is_spread_over_the_laps(short, stints):
    track, cfg = short
    per_lap = [lap.energy_used_J for lap in stints["stacked"].laps]
    budget = 0.85 * sum(per_lap)                       # less than the laps take when free
    stint = plan_stint(track, cfg, 3, "stacked", stint_budget_J=budget)
    used = sum(lap.energy_used_J for lap in stint.laps)
    assert used == pytest.approx(budget, rel=2e-3)
    assert used <= budget * (1 + 1e-6)
    assert stint.total_time_s > stints["stacked"].total_time_s
    assert all(lap.energy_used_J > 0.2 * budget for lap in stint.laps)
    assert stint.lap.solution.sensitivities.energy_s_per_MJ < 0


CAP_MPS = 80.0 / 3.6


@pytest.mark.slow
def test_a_neutralisation_caps_its_lap_cools_the_motor_and_leaves_energy_for_later(short,
                                                                                  stints):
    track, cfg = short
    n = track.n_points
    budget = 0.85 * sum(lap.energy_used_J for lap in stints["stacked"].laps)
    planned = plan_stint(track, cfg, 3, "stacked", stint_budget_J=budget)
    cases = neutralisation_table(track, cfg, planned, CAP_MPS, budget)
    assert [c.lap for c in cases] == [1, 2, 3]
    ew = NODE_NAMES.index("ew")
    for c in cases:
        sub, k = c.stint, c.lap
        assert len(sub.laps) == 3 - k + 1 and sub.converged
        v = sub.lap.solution.profile.v_mps
        assert np.max(v[:n]) <= CAP_MPS * (1 + 1e-6)          # the cap holds on its lap
        assert k == 3 or np.max(v[n:]) > 1.5 * CAP_MPS          # and only there
        # it starts where the plan is at that line, and the motor cools under the cap
        np.testing.assert_allclose(sub.laps[0].start_temperature_degC,
                                   planned.laps[k - 1].start_temperature_degC, atol=0.5)
        assert sub.laps[0].end_temperature_degC[ew] < \
            planned.laps[k - 1].end_temperature_degC[ew] - 30.0
        assert c.total_time_s > planned.total_time_s
        used = sum(x.energy_used_J for x in planned.laps[:k - 1]) + \
            sum(x.energy_used_J for x in sub.laps)
        assert used <= budget * (1 + 1e-6)
        assert sub.laps[0].energy_used_J < 0.3 * planned.laps[k - 1].energy_used_J
        if k < 3:        # the laps after it spend some of what the slow lap saved (as much
            after = sum(x.energy_used_J for x in sub.laps[1:])     # as their power allows)
            assert after > sum(x.energy_used_J for x in planned.laps[k:]) + 1e6


def test_bad_requests_are_config_errors(short):
    track, cfg = short
    with pytest.raises(ConfigError, match="stacked"):
        plan_stint(track, cfg, 2, "independent", stint_budget_J=20e6)
    with pytest.raises(ConfigError, match="allowed: 1 to 100"):
        plan_stint(track, cfg, 0)
    with pytest.raises(ConfigError, match="ew = 250"):
        plan_stint(track, cfg, 1, start_degC=[60, 60, 60, 60, 60, 250])
    with pytest.raises(ConfigError, match="method"):
        plan_stint(track, cfg, 1, "greedy")


def test_the_stint_command_writes_its_files(tmp_path, capsys):
    code, out, err = run_cli(["stint", "--laps", "2", "--track", "short", "--ds-m", "30",
                              "--start-degC", "pm=80,rt=75", "--out", tmp_path], capsys)
    assert code == 0, err
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["converged"] and data["method"] == "stacked"
    assert len(data["laps"]) == 2
    assert data["total_time_s"] == pytest.approx(sum(x["lap_time_s"] for x in data["laps"]))
    assert data["laps"][0]["start_temperature_degC"]["pm"] == pytest.approx(80.0)
    assert data["laps"][0]["end_temperature_degC"] == data["laps"][1]["start_temperature_degC"]
    assert set(data["laps"][0]) >= {"lap_time_s", "energy_used_J", "start_temperature_degC",
                                    "end_temperature_degC"}
    assert data["solve_time_s"] > 0 and data["energy_budget_J"] == 50e6
    with open(tmp_path / "profile.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == STINT_COLUMNS
    n = data["track"]["n_points"]
    assert len(rows) == 2 * n and {r["lap"] for r in rows} == {"1", "2"}
    s = np.array([float(r["s_m"]) for r in rows])
    assert np.all(np.diff(s) > 0) and s[-1] > data["track"]["length_m"]
    assert (tmp_path / "plot.png").read_bytes()[:4] == b"\x89PNG"
    assert "stint " in out and "lap 2:" in out


@pytest.mark.parametrize("argv, names", [
    (["--laps", "0"], "--laps"),
    (["--laps", "2", "--start-degC", "pm=hot"], "--start-degC"),
    (["--laps", "2", "--start-degC", "magnet=80"], "--start-degC"),
    (["--laps", "2", "--energy-mj", "9", "--stint-energy-mj", "20"], "--stint-energy-mj"),
    (["--laps", "2", "--stint-energy-mj", "20", "--method", "independent"], "stacked"),
    (["--laps", "2", "--stint-energy-mj", "-1"], "--stint-energy-mj"),
    (["--laps", "2", "--thermal", "long-run"], "--thermal"),
    (["--laps", "101"], "--laps"),
    (["--laps", "2", "--neutralisation-table", "--neutralisation-kph", "5"],
     "--neutralisation-kph"),
    (["--laps", "2", "--neutralisation-table", "--method", "independent"], "stacked"),
])
def test_bad_stint_input_exits_2_with_one_line(tmp_path, capsys, argv, names):
    code, out, err = run_cli(["stint", "--track", "short", "--ds-m", "30", "--out", tmp_path]
                             + argv, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and names in lines[0] and "Traceback" not in err


@pytest.mark.slow
def test_the_neutralisation_table_is_written(tmp_path, capsys):
    code, out, err = run_cli(["stint", "--laps", "2", "--track", "short", "--ds-m", "30",
                              "--neutralisation-table", "--neutralisation-kph", "100",
                              "--out", tmp_path], capsys)
    assert code == 0, err
    with open(tmp_path / "neutralisation.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == NEUTRALISATION_COLUMNS
    assert [(r["neutralised_lap"], r["lap"]) for r in rows] == [("1", "1"), ("1", "2"),
                                                                 ("2", "2")]
    data = json.loads((tmp_path / "summary.json").read_text())
    block = data["neutralisation"]
    assert block["cap_mps"] == pytest.approx(100 / 3.6)
    for case in block["cases"]:
        assert case["time_lost_s"] > 0
        assert case["stint_time_s"] == pytest.approx(data["total_time_s"]
                                                     + case["time_lost_s"])
    assert "neutralisation on lap 2 (100 km/h)" in out


def test_node_names_are_the_summary_keys(stints):
    stint = stints["stacked"]
    assert stint.laps[0].max_temperature_degC.shape == (len(NODE_NAMES),)


def test_a_capped_track_brakes_into_its_cap(short):
    track, cfg = short
    free = track.v_max_mps(cfg.vehicle, cfg.mass_kg)
    cap = np.full(track.n_points, np.inf)
    cap[45:60] = 15.0
    capped = track.capped(cap)
    v = capped.v_max_mps(cfg.vehicle, cfg.mass_kg)
    assert np.all(v[45:60] <= 15.0 + 1e-12) and np.all(v <= free + 1e-12)
    brake = 2.0 * cfg.vehicle.max_deceleration_mps2 * track.cell_m
    assert np.all(v ** 2 <= np.roll(v, -1) ** 2 + brake + 1e-9)   # it can slow down for it
    assert np.any(v[40:45] < free[40:45] - 10.0) and v[70] == pytest.approx(free[70])
    with pytest.raises(ValueError, match="positive"):
        track.capped(np.zeros(track.n_points))


# -- the online stint strategy (race strategy issue, item 4) -----------------------------------

@pytest.fixture(scope="module")
def replanner():
    from lap_planner.core.params import with_overrides
    from lap_planner.core.receding import Replanner
    r = Replanner(with_overrides(load_config(None), {"track.name": "short"}))
    return r, r.reference()


def test_a_stint_plan_from_the_line_gives_each_lap_its_targets(replanner):
    from lap_planner.core.signals import VehicleState
    r, ref = replanner
    n = r.track.n_points
    state = VehicleState(s_m=2.0, v_mps=50.0, theta_degC=np.array([70, 70, 70, 66, 75, 150.0]),
                         energy_J=50e6, lap=2)
    targets = r.stint(state, 3)
    assert targets.first_lap == 2 and targets.laps == 3
    assert targets.theta_degC.shape == (3, 6, n + 1) and targets.E_b_J.shape == (3, n + 1)
    np.testing.assert_allclose(targets.sample(2, 0.0)["theta_degC"], state.theta_degC,
                               atol=1e-6)
    # lap 3's end is lap 4's start; energies restart at every line
    np.testing.assert_allclose(targets.sample(2, r.lap_length_m)["theta_degC"],
                               targets.sample(3, 0.0)["theta_degC"])
    assert targets.sample(3, 0.0)["E_b_J"] == pytest.approx(50e6)
    assert targets.E_end_J(2) == pytest.approx(50e6 - targets.energy_J[0], rel=1e-6)
    # after the flag: nothing to keep
    limits = tn.planning_limits_degC(r.cfg.thermal)
    np.testing.assert_array_equal(targets.sample(5, 100.0)["theta_degC"], limits)
    assert targets.E_end_J(5) == 0.0
    # the bound a horizon ends on: never below the long run's; the plan's own (if hotter)
    # only for a node it takes to its limit later; the long run's after the flag
    sustainable = ref.sample(500.0)["theta_degC"]
    end, start = targets.sample(3, 500.0), targets.sample(2, 500.0)
    bound = targets.end_temperature_degC(3, end, start, start["theta_degC"], sustainable)
    assert np.all(bound >= sustainable - 1e-12) and np.all(bound <= limits + 1e-12)
    binds = targets.binds[1]
    np.testing.assert_allclose(bound[~binds], sustainable[~binds])
    np.testing.assert_allclose(bound[binds], np.maximum(end["theta_degC"], sustainable)[binds])
    hotter = targets.end_temperature_degC(3, end, start, start["theta_degC"] + 2.0, sustainable)
    assert np.all(hotter[binds] >= bound[binds])
    np.testing.assert_allclose(targets.end_temperature_degC(5, end, start, start["theta_degC"],
                                                            sustainable), sustainable)


@pytest.mark.slow
def test_a_race_on_one_budget_keeps_its_reserve_all_the_way_to_the_flag():
    """The last lap of a race on one 24 MJ budget, replanned from 300 m with a little less
    than the stint plan from the line gave the car there: neither the stint plan nor the
    replan to the flag takes the battery under the reserve the stint plans keep
    (``planner.stint_reserve_fraction``) anywhere, not only at the flag. (Without the floor
    the stint plan went 0.25 MJ below empty before the line and won it back by braking with
    the motors into the first corner; the race's last-lap replans planned 0.24 MJ before the
    line for a 0.36 MJ reserve, and a car drawing a little more came within 0.12 MJ of empty.)
    From the last cell before the flag nothing is left to plan."""
    from lap_planner.core.params import with_overrides
    from lap_planner.core.receding import Replanner
    from lap_planner.core.signals import VehicleState
    cfg = with_overrides(load_config(None), {"track.name": "short", "planner.stint_laps": 3,
                                             "battery.stint_budget_J": 24e6})
    r = Replanner(cfg)
    ref = r.reference()
    warm = np.array([73.0, 72.5, 72.5, 67.5, 77.0, 160.0])
    line = VehicleState(s_m=0.0, v_mps=50.0, theta_degC=warm, energy_J=5.5e6, lap=2)
    targets = r.stint(line, 1)
    reserve = cfg.planner.stint_reserve_fraction * 24e6
    # (the line comes after braking into the first corner: the flag finds a little more)
    assert targets.E_b_J.min() == pytest.approx(reserve, rel=1e-4)
    assert targets.E_end_J(2) > reserve
    at = float(targets.sample(2, 300.0)["E_b_J"]) - 0.1e6
    plan = r.replan(VehicleState(s_m=300.0, v_mps=55.0, theta_degC=warm, energy_J=at, lap=2),
                    ref, ref, targets)
    assert not plan.closed and plan.start_m + plan.d_m[-1] < r.lap_length_m   # to the flag
    least = min(plan.E_b_J.min(), plan.E_end_J)
    assert reserve * (1 - 1e-4) <= least < reserve + 0.02e6     # and spends the rest
    last = VehicleState(s_m=r.lap_length_m - 0.5 * r.track.cell_m[-1], v_mps=50.0,
                        theta_degC=warm, energy_J=reserve, lap=2)      # in the last cell
    assert r.replan(last, plan, ref, targets) is None


@pytest.mark.slow
def test_a_replan_ends_on_the_stint_plan_and_lets_a_binding_node_run_hotter():
    """(The end-windings' limit at 190 degC: at the defaults' 200 the short track's stint
    keeps them at 193.7 degC at most, under their planning limit.)"""
    from lap_planner.core.params import with_overrides
    from lap_planner.core.receding import Replanner
    from lap_planner.core.signals import VehicleState
    r = Replanner(with_overrides(load_config(None), {"track.name": "short",
                                                      "thermal.limit_degC.ew": 190.0}))
    ref = r.reference()
    state = VehicleState(s_m=0.0, v_mps=40.0, theta_degC=np.full(6, 60.0), energy_J=50e6)
    targets = r.stint(state, 10)
    ew = NODE_NAMES.index("ew")
    k = int(np.argmax(targets.binds[:, ew]))           # a lap from which ew binds
    assert targets.binds[k:, ew].all() and not targets.binds[:, NODE_NAMES.index("pm")].any()
    at = targets.sample(k, 1500.0)
    hot = VehicleState(s_m=1500.0, v_mps=float(at["v_mps"]), theta_degC=at["theta_degC"],
                       energy_J=float(at["E_b_J"]), lap=k)
    plan = r.replan(hot, ref, ref, targets)
    rule = r.replan(hot, ref, ref)
    end = targets.end_temperature_degC(k + 1, targets.sample(k + 1, plan.s_m[-1]),
                                       targets.sample(k, 1500.0), hot.theta_degC,
                                       ref.sample(plan.s_m[-1])["theta_degC"])
    assert np.all(plan.theta_degC[:, -1] <= end + 1.0)
    assert plan.lap_time_s <= rule.lap_time_s + 1e-3     # more room, never slower


def test_the_planner_counts_laps_over_the_line():
    from lap_planner.core.online import OnlinePlanner
    from lap_planner.core.signals import TrackPosition
    cfg = load_config(None)
    core = OnlinePlanner(cfg=cfg, lap_length_m=1000.0, v_max_at=lambda s: 80.0)
    t = 0.0
    for _ in range(3):
        for s in np.arange(0.0, 1000.0, 20.0):
            core.on_position(TrackPosition(stamp_s=t, s_m=float(s), v_mps=50.0), t)
            t += 0.4
    assert core.laps_done == 2
    core.on_position(TrackPosition(stamp_s=t, s_m=5.0, v_mps=50.0), t)
    assert core.laps_done == 3


# -- neutralisations online (race strategy issue, item 5) --------------------------------------

def test_a_race_control_schedule_is_read_and_bad_entries_are_named(tmp_path):
    from lap_planner.core.race_control import SpeedCap, load_race_control
    good = tmp_path / "rc.yaml"
    good.write_text("- {at_s: 40, until_s: 90, cap_kph: 80}\n"
                    "- {at_s: 150, until_s: 170, cap_mps: 15, start_m: 1200, end_m: 1800}\n")
    sched = load_race_control(str(good), 95.0)
    assert sched.cap_at(39.9) is None and sched.cap_at(100.0) is None
    assert sched.cap_at(40.0) == SpeedCap(80 / 3.6)
    assert sched.cap_at(160.0) == SpeedCap(15.0, 1200.0, 1800.0)
    for text, said in [("- {at_s: 40, until_s: 30, cap_kph: 80}", "until_s"),
                       ("- {at_s: 40, until_s: 90}", "cap_kph"),
                       ("- {at_s: 40, until_s: 90, cap_kph: 80, cap_mps: 20}", "one of"),
                       ("- {at_s: 40, until_s: 90, cap_kph: 1}", "allowed: 5"),
                       ("- {at_s: .nan, until_s: 90, cap_kph: 80}", "at_s"),
                       ("- {at_s: 40, until_s: 90, cap_kph: 80, start_m: 500, end_m: 100}",
                        "stretch"),
                       ("{at_s: 40}", "a list")]:
        bad = tmp_path / "bad.yaml"
        bad.write_text(text + "\n")
        with pytest.raises(ConfigError, match=said) as err:
            load_race_control(str(bad), 95.0)
        assert str(bad) in str(err.value)


def test_a_replan_under_a_cap_keeps_it_and_brakes_into_a_slow_zone(replanner):
    from lap_planner.core.race_control import SpeedCap
    from lap_planner.core.signals import VehicleState
    r, ref = replanner
    hot = np.array([90.0, 90, 90, 70, 90, 170])
    free = r.replan(VehicleState(s_m=500.0, v_mps=60.0, theta_degC=hot, energy_J=45e6), ref,
                    ref)
    full = r.replan(VehicleState(s_m=500.0, v_mps=60.0, theta_degC=hot, energy_J=45e6,
                                 speed_cap=SpeedCap(80 / 3.6)), ref, ref)
    assert np.max(full.v_mps) <= 80 / 3.6 * (1 + 1e-6)
    assert full.lap_time_s > free.lap_time_s + 30.0
    ew = NODE_NAMES.index("ew")
    assert full.theta_degC[ew, -1] < free.theta_degC[ew, -1] - 20.0     # it cools
    zone = SpeedCap(15.0, 1200.0, 1800.0)
    part = r.replan(VehicleState(s_m=500.0, v_mps=60.0, theta_degC=hot, energy_J=45e6,
                                 speed_cap=zone), ref, ref)
    inside = zone.covers(part.s_m)
    assert np.max(part.v_mps[inside]) <= 15.0 * (1 + 1e-5)     # to the solver tolerance
    assert np.max(part.v_mps[~inside]) > 40.0
    before = np.flatnonzero(inside)[0] - 1               # braking into it, at most a_brake
    dv2 = part.v_mps[before] ** 2 - part.v_mps[before + 1] ** 2
    ds = part.d_m[before + 1] - part.d_m[before]
    assert dv2 <= 2 * r.cfg.vehicle.max_deceleration_mps2 * ds * (1 + 1e-6)
    # each plan says which cap it keeps, and the planner's status says it exactly (what
    # replay --compare replans with: a cap may reach a busy planner after its stamp)
    from lap_planner.core.online import OnlinePlanner
    from lap_planner.core.race_control import parse_cap
    assert free.speed_cap is None and full.speed_cap == SpeedCap(80 / 3.6)
    core = OnlinePlanner(cfg=r.cfg, lap_length_m=r.lap_length_m, v_max_at=r.v_max_at)
    for plan in (part, free, full):
        core.accept_plan(plan, 12.0, 0.5, planned_from_s=11.5)
        assert parse_cap(core.status(12.0).values["planned_speed_cap"]) == plan.speed_cap
    with pytest.raises(ValueError):
        parse_cap("22.0,0")


def test_the_planner_takes_a_speed_cap_and_its_setpoints_keep_it():
    from lap_planner.core.online import CAP_MARGIN_MPS, OnlinePlanner
    from lap_planner.core.race_control import SpeedCap
    from lap_planner.core.signals import Command, TrackPosition
    cfg = load_config(None)
    core = OnlinePlanner(cfg=cfg, lap_length_m=3000.0, v_max_at=lambda s: 80.0)
    assert core.on_speed_cap(SpeedCap(22.0), 1.0) and core.speed_cap == SpeedCap(22.0)
    assert not core.on_speed_cap(SpeedCap(22.0), 1.5)          # no change: no replan
    for bad in (SpeedCap(1.0), SpeedCap(float("nan")), SpeedCap(20.0, 500.0, 100.0),
                SpeedCap(20.0, 5000.0)):
        assert not core.on_speed_cap(bad, 2.0) and core.speed_cap == SpeedCap(22.0)
    assert "speed cap rejected" in core.status(2.0).message
    core.on_position(TrackPosition(stamp_s=2.0, s_m=100.0, v_mps=30.0), 2.0)
    cmd = Command(s_m=100.0, F_m_N=4000.0, torque_Nm=300.0, gamma=4.0, v_mps=60.0,
                  omega_m_radps=900.0)
    capped = core._capped(cmd, 100.0)
    assert capped.v_mps == pytest.approx(22.0 - CAP_MARGIN_MPS) and capped.F_m_N <= 0.0
    assert capped.omega_m_radps == pytest.approx(cmd.omega_m_radps / 60.0 * capped.v_mps)
    core.on_position(TrackPosition(stamp_s=2.1, s_m=103.0, v_mps=15.0), 2.1)
    assert core._capped(cmd, 103.0).F_m_N == 4000.0                  # below it: drive
    assert core.state(2.1) is None or core.state(2.1).speed_cap == SpeedCap(22.0)
    assert core.on_speed_cap(None, 3.0) and core.speed_cap is None
    assert core._capped(cmd, 103.0) == cmd


def test_the_simulated_car_slows_to_the_cap_and_its_limiter_holds_it():
    from lap_planner.core.race_control import Neutralisation, RaceControlSchedule, SpeedCap
    from lap_planner.core.signals import Command
    from lap_planner.core.simulation import Simulation
    cfg = load_config(None)
    track = load_track("short", 10.0)
    cap = 20.0
    sim = Simulation(cfg, track, race_control=RaceControlSchedule(
        (Neutralisation(5.0, 40.0, SpeedCap(cap)),)))
    flat_out = Command(s_m=0.0, F_m_N=6000.0, torque_Nm=300.0, gamma=4.0, v_mps=200.0,
                       omega_m_radps=1000.0)
    top_inside = 0.0
    while sim.state.t_s < 45.0:
        sim.step(flat_out)                       # a planner that ignores race control
        rec = sim.neutralisations.get(0)
        if rec is not None and rec.settle_s is not None and sim.state.t_s < 40.0:
            top_inside = max(top_inside, sim.state.v_mps)
    rec = sim.neutralisations[0]
    assert rec.settle_s is not None and rec.settle_s < 10.0
    assert rec.max_speed_mps <= cap and top_inside <= cap
    assert rec.end_temperature_degC and rec.start_temperature_degC
    assert sim.state.v_mps > cap                 # after it, free again
    # the safe driver (no setpoints) keeps the cap too
    sim2 = Simulation(cfg, track, race_control=RaceControlSchedule(
        (Neutralisation(0.0, 30.0, SpeedCap(15.0)),)))
    while sim2.state.t_s < 20.0:
        sim2.step(None)
    assert sim2.neutralisations[0].max_speed_mps <= 15.0

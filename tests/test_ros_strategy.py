"""Closed-loop races of the strategy layer and the thermal safety over localhost-only DDS:
a hotter plant, a stint, one budget, neutralisations (split from test_ros.py so that the two
pytest-xdist workers share the races: ``--dist loadfile`` keeps a module on one worker).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import compare_replay, domain, survivors
from lap_msgs_py import topics
from lap_planner.core.params import NODE_NAMES
from lap_planner.ros.race import ros_environment

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _hotter_plant_race(tmp_path, cfg, offset: int, scale: float = 1.15, **planner) -> dict:
    """2 laps of the short track in lockstep against a plant whose end-winding and magnet
    losses are ``scale`` times anything identified (``plant.loss_scale``), from 50 K warm, with
    the planner settings ``planner``; asserts no plant node went above its limit (limit +
    0.0) and nothing outlived the race; the summary."""
    from conftest import default_yaml_data, write_yaml
    data = default_yaml_data()
    p = data["/**"]["ros__parameters"]
    p["plant"]["loss_scale"].update(pm=scale, ew=scale)
    p["planner"].update(planner)
    p["simulator"].update(lockstep=True, start_temperature_rise_K=50.0)
    config = write_yaml(tmp_path / "hot.yaml", data)
    env = ros_environment(domain(offset), tmp_path)
    proc = subprocess.run([sys.executable, "-m", "lap_planner", "race", "--laps", "2",
                           "--track", "short", "--out", str(tmp_path), "--config",
                           str(config)], env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not survivors(env["ROS_DOMAIN_ID"])
    s = json.loads((tmp_path / "summary.json").read_text())
    for n in NODE_NAMES:
        assert s["plant_max_temperature_degC"][n] <= getattr(cfg.plant.thermal.limit_degC, n)
    return s


@pytest.mark.slow
def test_hotter_plant_is_learnt_and_kept_within_its_limits(tmp_path, cfg):
    """The planner's estimator finds the extra end-winding heat and no plant node goes above
    its limit. Without the estimator and the derate the same race takes the end-windings to
    200.95 degC (measured, README)."""
    s = _hotter_plant_race(tmp_path, cfg, 13)
    est = s["estimator"]
    assert 1.10 <= est["loss_scale"]["ew"] <= 1.25 and est["loss_scale_sd"]["ew"] < 0.05
    assert s["plant_max_temperature_degC"]["ew"] > 160.0     # it did run hot (110 at start)
    assert all(v is not None for v in s["prediction_error_degC"].values())
    # thermal replay: the model fitted offline to this race's own log agrees with what the
    # estimator had learnt by its end (measured on these 2 laps: every node within 1.8
    # combined sds, the end-windings 1.142 against 1.147 +- 0.007), and explains the log
    # better than the identified model does
    out = tmp_path / "replay"
    proc = subprocess.run([sys.executable, "-m", "lap_planner", "identify", "--log",
                           str(tmp_path / "race.mcap"), "--out", str(out)],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    fit = json.loads((out / "identification.json").read_text())
    assert fit["online_estimate"]["loss_scale"] == est["loss_scale"]
    assert all(v < 3.0 for v in fit["agreement_sd"].values()), fit["agreement_sd"]
    assert 1.10 <= fit["loss_scale"]["ew"] <= 1.25
    assert (fit["temperature_rmse_per_node_degC"]["ew"]
            < 0.5 * fit["temperature_rmse_identified_per_node_degC"]["ew"])


@pytest.mark.slow
def test_hotter_plant_without_the_estimator_is_held_by_the_derate(tmp_path, cfg):
    """A plant 40 % hotter (pm, ew) with the estimator off: the plans are too hot (this race
    with ``planner.thermal_derate: false`` too: end-windings 210.20 degC, measured), the
    motor protection below them holds every node at or under its limit (measured 199.58 degC,
    470 setpoints derated) and says how often it acted."""
    s = _hotter_plant_race(tmp_path, cfg, 14, scale=1.4, estimate_losses=False)
    assert s["derated_setpoints"] > 0


@pytest.mark.slow
def test_a_race_planned_as_a_stint_reports_planned_against_achieved(tmp_path, cfg):
    """``lap-planner race --stint``: the planner plans the race as a stint from the grid
    before the start and again at the lines (a second worker), each replan ends on that
    plan's targets; the summary sets each lap's planned time beside the achieved one.
    Lockstep, 3 laps of the short track: no plant node above its limit, each lap set against
    the latest plan made at or before its start. The gap itself is measured, not asserted
    tightly: it is the plant against the model (the long-run rule's reference lap is 72.9 s,
    its laps 72.4-72.8 s; measured 0.9 % with the grid's plan, 1.5-3.6 % when the first plan
    came from the first state, late on a busy machine); 10 % catches a plan that is not
    one."""
    from conftest import default_yaml_data, write_yaml
    data = default_yaml_data()
    data["/**"]["ros__parameters"]["simulator"]["lockstep"] = True
    config = write_yaml(tmp_path / "lockstep.yaml", data)
    env = ros_environment(domain(22), tmp_path)
    proc = subprocess.run([sys.executable, "-m", "lap_planner", "race", "--laps", "3",
                           "--track", "short", "--stint", "--out", str(tmp_path), "--config",
                           str(config)], env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not survivors(env["ROS_DOMAIN_ID"]), "a process of the race outlived it"
    s = json.loads((tmp_path / "summary.json").read_text())
    for n in NODE_NAMES:
        assert s["plant_max_temperature_degC"][n] <= getattr(cfg.plant.thermal.limit_degC, n)
    st = s["stint"]
    # the race starts on the grid's stint plan (made before the start, whatever the load);
    # the re-solves at the lines run in a worker of their own below the nodes' priority and
    # may come a lap late on a busy machine, but at least one comes in three laps
    assert st["plans"] >= 2 and st["planned_from_lap"] == 1
    made = [row["plan_from_lap"] for row in st["laps"]]
    assert made[0] == 1 and made == sorted(made) and all(
        m <= row["lap"] for m, row in zip(made, st["laps"])) and made[-1] > 1
    for row in st["laps"]:
        assert abs(row["achieved_s"] / row["planned_s"] - 1) < 0.10, st["laps"]
    assert st["achieved_total_s"] == pytest.approx(sum(lap["lap_time_s"] for lap in s["laps"]))
    assert st["gap_percent"] == pytest.approx(
        100 * (st["achieved_total_s"] / st["planned_total_s"] - 1))
    assert s["fallbacks"] == 0 and s["replan_failures"] == 0
    assert "stint strategy:" in proc.stdout
    # replay --compare makes the stint plans again from the states they were made from
    report = compare_replay(tmp_path / "race.mcap", "--config", tmp_path / "config.yaml")
    assert report["stint_plans"] == st["plans"] and report["replan_failures"] == 0
    assert report["within_tolerance"], json.dumps(report)


@pytest.mark.slow
def test_a_race_on_one_budget_keeps_energy_for_the_flag(tmp_path, cfg):
    """Two laps of the short track planned as a stint on one 18.5 MJ budget, which binds (the
    laps draw about 22 MJ on a budget per lap): the plant's battery is never refilled, never
    empty before the flag, the laps draw what the budget held less what is left, every node
    below its limit; the summary and the output report it."""
    env = ros_environment(domain(32), tmp_path)
    proc = subprocess.run([sys.executable, "-m", "lap_planner", "race", "--laps", "2",
                           "--track", "short", "--stint", "--stint-energy-mj", "18.5",
                           "--out", str(tmp_path)], env=env, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not survivors(env["ROS_DOMAIN_ID"]), "a process of the race outlived it"
    s = json.loads((tmp_path / "summary.json").read_text())
    b = s["battery"]
    assert b["capacity_J"] == 18.5e6 and not b["refilled_at_line"]
    assert 0.0 < b["min_energy_J"] <= b["end_energy_J"] + 1e-6 < 0.1 * 18.5e6
    drawn = sum(lap["energy_used_J"] for lap in s["laps"])
    assert drawn == pytest.approx(18.5e6 - b["end_energy_J"], rel=1e-3)
    for n in NODE_NAMES:
        assert s["plant_max_temperature_degC"][n] <= getattr(cfg.plant.thermal.limit_degC, n)
    # (the first stint plan is the grid's, made before the start; the re-solves at the lines
    # come from a worker below the nodes' priority and may come late on a busy machine)
    assert "MJ left at the flag" in proc.stdout


@pytest.mark.slow
def test_the_energy_a_neutralisation_saves_is_spent_by_the_laps_after_it(tmp_path, cfg):
    """Three laps of the short track on one 24 MJ budget (it binds: the laps draw about 30 MJ
    on a budget per lap) with a yellow at 100 km/h from 30 to 60 s: the laps it touched draw
    less than the stint plan made before it gave them, the laps after draw most of that on
    top of the same plan (the stint re-solves at the lines, the replans' battery through
    them), and the flag comes with little left; never empty, every node under its limit, the
    summary and the output report it."""
    schedule = tmp_path / "race_control.yaml"
    schedule.write_text("- {at_s: 30.0, until_s: 60.0, cap_kph: 100}\n")
    env = ros_environment(domain(33), tmp_path)
    proc = subprocess.run([sys.executable, "-m", "lap_planner", "race", "--laps", "3",
                           "--track", "short", "--stint", "--stint-energy-mj", "24",
                           "--race-control", str(schedule), "--out", str(tmp_path)],
                          env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not survivors(env["ROS_DOMAIN_ID"]), "a process of the race outlived it"
    s = json.loads((tmp_path / "summary.json").read_text())
    for n in NODE_NAMES:
        assert s["plant_max_temperature_degC"][n] <= getattr(cfg.plant.thermal.limit_degC, n)
    b = s["battery"]
    assert 0.0 < b["min_energy_J"] and b["end_energy_J"] < 0.05 * 24e6
    (rec,) = s["neutralisations"]
    e = rec["energy"]
    assert e["plan_before_from_lap"] == 1 and [a["lap"] for a in e["laps_after"]] == [2, 3]
    assert 0.0 < e["used_J"] < e["saved_J"]        # 30 s at 100 km/h: it draws, and saves more
    # (what is saved depends on where the replans land, a 5x race: 0.95-1.11 MJ in three runs
    # with the planner on 10 m, 1.32 MJ on 30 m; half a megajoule is what no run came near)
    assert e["saved_J"] > 0.5e6 and e["used_after_J"] > 0.5 * e["saved_J"], e
    assert "saved against the stint plan from lap 1" in proc.stdout


@pytest.mark.slow
def test_a_neutralisation_is_replanned_at_once_kept_and_cools_the_motor(tmp_path, cfg):
    """A full course yellow (80 km/h from 40 to 100 s) replayed by the simulator on
    /race_control/speed_cap: the planner starts a replan as soon as it has the cap (at once,
    or as the replan then running ends), its setpoints keep under the cap, the car is at the
    cap within seconds and never above it after, the motor cools, no node above its limit;
    ``replay --compare`` reproduces the race's setpoints."""
    from conftest import default_yaml_data, write_yaml
    from lap_planner.ros.log_analysis import analyse, read_log
    data = default_yaml_data()
    data["/**"]["ros__parameters"]["simulator"]["lockstep"] = True
    config = write_yaml(tmp_path / "lockstep.yaml", data)
    schedule = tmp_path / "race_control.yaml"
    schedule.write_text("- {at_s: 40.0, until_s: 100.0, cap_kph: 80}\n")
    env = ros_environment(domain(23), tmp_path)
    proc = subprocess.run([sys.executable, "-m", "lap_planner", "race", "--laps", "2",
                           "--track", "short", "--race-control", str(schedule), "--out",
                           str(tmp_path), "--config", str(config)], env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not survivors(env["ROS_DOMAIN_ID"]), "a process of the race outlived it"
    s = json.loads((tmp_path / "summary.json").read_text())
    for n in NODE_NAMES:
        assert s["plant_max_temperature_degC"][n] <= getattr(cfg.plant.thermal.limit_degC, n)
    (rec,) = s["neutralisations"]
    cap = 80.0 / 3.6
    assert rec["cap_mps"] == pytest.approx(cap) and rec["settle_s"] < 5.0
    assert rec["max_speed_mps"] <= cap
    ew = NODE_NAMES.index("ew")
    assert rec["end_temperature_degC"][ew] < rec["start_temperature_degC"][ew] - 10.0
    log = read_log(tmp_path / "race.mcap", cfg.battery.energy_budget_J, 3000.0)
    caps = [r.item for r in log.of(topics.SPEED_CAP)]
    assert [c is None for _, c in caps] == [True, False, True]        # green, yellow, green
    t_cap = caps[1][0]
    assert 40.0 <= t_cap < 40.1
    replans = analyse(log).replans
    before = [r for r in replans if r.planned_from_s < t_cap]
    after = [r for r in replans if r.planned_from_s >= t_cap]
    running_until = max([t_cap] + [r.accepted_s for r in before if r.accepted_s > t_cap])
    assert after and after[0].planned_from_s <= running_until + 0.1
    # setpoints under the cap from then on (target speed, and no drive above it)
    for stamp, cmd in (r.item for r in log.of(topics.SETPOINT)):
        if t_cap + 0.1 < stamp < 100.0:
            assert cmd.v_mps < cap
    assert "neutralisation 40-100 s at 80 km/h" in proc.stdout
    # replay --compare feeds race control's caps to the planner it checks: the same setpoints
    # (without them: 2,172 N and 13.4 m/s rms on such a race)
    report = compare_replay(tmp_path / "race.mcap")
    assert report["within_tolerance"], json.dumps(report)

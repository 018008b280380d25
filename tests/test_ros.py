"""Closed loop with real processes over localhost-only DDS: race, faults, crash, replay, build.

Every test gives its processes a ROS_DOMAIN_ID of its own (``ros_environment``) and the Fast
DDS profile that keeps traffic on UDP over 127.0.0.1 (no shared memory: README "DDS on this
machine").
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from nav_msgs.msg import Odometry

from conftest import REPO, domain, override
from lap_msgs_py import topics
from lap_planner.core.faults import Fault, FaultSchedule, dump_faults
from lap_planner.core.models.motor import max_motor_force_N
from lap_planner.core.params import NODE_NAMES
from lap_planner.core.scp import solve_lap
from lap_planner.core.track import load_track, max_speed_profile
from lap_planner.ros import convert
from lap_planner.ros.bag import (LogWriter, check_log, deserialize, iter_log, log_metadata,
                                 recover)
from lap_planner.ros.race import (node_command, ros_environment, start, write_params_file)

pytestmark = [pytest.mark.ros, pytest.mark.slow]

RATES_HZ = {topics.SETPOINT: 50.0, topics.TRACK_POSITION: 50.0, topics.BATTERY: 10.0,
            topics.CLOCK: 100.0, **{topics.temperature_topic(n): 10.0 for n in NODE_NAMES}}


def test_the_scripts_domain_is_never_a_test_domain():
    """The entry scripts give the test process a domain of its own; were it one of the tests'
    (``domain``), whatever the test process starts would count as a race's survivor."""
    root = Path(__file__).resolve().parents[1]
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    seen = set()
    for _ in range(8):                  # $$ differs per shell
        out = subprocess.run(["bash", "-c", f"source {root}/scripts/env.sh; echo $ROS_DOMAIN_ID"],
                             env=env, capture_output=True, text=True, check=True).stdout
        seen.add(int(out))
    assert all(not 110 <= d < 190 and 0 <= d <= 232 for d in seen), seen
    assert {domain(k) for k in range(200)} <= set(range(110, 190))


# A DDS participant that talks to the others on the race's settings until it has heard from
# ``want`` of them, then prints the local address of every socket it holds and its threads.
DDS_PROBE = r"""
import glob, json, os, sys, time
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node(f"probe_{os.getpid()}")
pub = node.create_publisher(String, "/probe", 10)
heard = set()
node.create_subscription(String, "/probe", lambda m: heard.add(m.data), 10)
deadline = time.monotonic() + 60.0
while time.monotonic() < deadline and len(heard - {str(os.getpid())}) < int(sys.argv[1]):
    pub.publish(String(data=str(os.getpid())))
    rclpy.spin_once(node, timeout_sec=0.05)
for _ in range(40):                             # let the others hear this one too
    pub.publish(String(data=str(os.getpid())))
    rclpy.spin_once(node, timeout_sec=0.05)
def target(fd):
    try:
        return os.readlink(fd)
    except OSError:                             # the listing's own descriptor, gone
        return ""
mine = {t[8:-1] for t in map(target, glob.glob("/proc/self/fd/*")) if t.startswith("socket:[")}
sockets = [(proto, line.split()[1]) for proto in ("udp", "udp6", "tcp", "tcp6")
           for line in open(f"/proc/self/net/{proto}").read().splitlines()[1:]
           if line.split()[9] in mine]
threads = sorted({open(t).read().strip() for t in glob.glob("/proc/self/task/*/comm")})
print(json.dumps({"heard": len(heard - {str(os.getpid())}), "sockets": sockets,
                  "threads": threads}))
"""


def test_dds_stays_on_the_loopback_interface_without_shared_memory(tmp_path, monkeypatch):
    """Four participants on the race's DDS settings (``ros_environment``) find each other and
    exchange messages; every socket each holds is bound to 127.0.0.1 (nothing can be sent off
    this machine) and no Fast DDS shared-memory thread runs in any (a peer SIGKILLed inside a
    shared-memory port froze the others: README "DDS on this machine"). ``scripts/env.sh``
    sets the same; settings that would widen discovery are removed from the environment."""
    from conftest import LOOPBACK
    from lap_planner.ros.race import FOREIGN_DDS_SETTINGS, dds_settings
    for k in FOREIGN_DDS_SETTINGS:          # a peer elsewhere, the deprecated LOCALHOST switch
        monkeypatch.setenv(k, "192.0.2.1" if k == "ROS_STATIC_PEERS" else "1")
    env = ros_environment(domain(31), tmp_path)
    assert not set(FOREIGN_DDS_SETTINGS) & set(env)
    probes = [subprocess.Popen([sys.executable, "-c", DDS_PROBE, "3"], env=env,
                               stdout=subprocess.PIPE, text=True) for _ in range(4)]
    reports = [json.loads(p.communicate(timeout=120)[0]) for p in probes]
    for r in reports:
        assert r["heard"] == 3, r
        assert r["sockets"] and all(proto == "udp" and address.split(":")[0] in LOOPBACK
                                    for proto, address in r["sockets"]), r["sockets"]
        assert not [t for t in r["threads"] if "shm" in t], r["threads"]
    sourced = subprocess.run(["bash", "-c", f"source {REPO}/scripts/env.sh; env -0"],
                             capture_output=True, text=True, check=True).stdout
    shell = dict(line.split("=", 1) for line in sourced.split("\0") if "=" in line)
    for k, v in dds_settings().items():
        assert (Path(shell[k]).resolve() == Path(v).resolve() if "PROFILES" in k
                else shell[k] == v), k
    assert not set(FOREIGN_DDS_SETTINGS) & set(shell)


def survivors(domain_id: str, wait_s: float = 5.0) -> list[int]:
    """Processes other than this one started on ``domain_id`` (what a race or a fault test
    started), after waiting up to ``wait_s`` for them to go."""
    mark = f"ROS_DOMAIN_ID={domain_id}".encode()
    deadline = time.monotonic() + wait_s
    while True:
        alive = []
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
            except OSError:
                continue
            if int(pid) != os.getpid() and mark in env:
                alive.append(int(pid))
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.2)


def open_context(env, args=None):
    """An rclpy context in this test process on ``env``'s localhost-only DDS and domain."""
    import rclpy
    from lap_planner.ros.race import FOREIGN_DDS_SETTINGS, dds_settings
    for k in FOREIGN_DDS_SETTINGS:
        os.environ.pop(k, None)
    for k in ("ROS_DOMAIN_ID", *dds_settings()):
        os.environ[k] = env[k]
    ctx = rclpy.Context()
    rclpy.init(args=args, context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    return ctx


@contextlib.contextmanager
def rclpy_context(env, args=None):
    import rclpy
    ctx = open_context(env, args)
    try:
        yield ctx
    finally:
        rclpy.shutdown(context=ctx)


@pytest.fixture(scope="module")
def race(tmp_path_factory):
    """A 2-lap race in lockstep: the plant waits for each period's setpoint, so every topic's
    count is fixed by design (one setpoint per period), however busy the machine is."""
    from conftest import default_yaml_data, write_yaml
    out = tmp_path_factory.mktemp("race")
    data = default_yaml_data()
    data["/**"]["ros__parameters"]["simulator"]["lockstep"] = True
    config = write_yaml(out / "lockstep.yaml", data)
    env = ros_environment(domain(1), out)
    proc = subprocess.run([sys.executable, "-m", "lap_planner", "race", "--laps", "2",
                           "--track", "short", "--out", str(out), "--config", str(config)],
                          env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not survivors(env["ROS_DOMAIN_ID"]), "a process of the race outlived it"
    return out, json.loads((out / "summary.json").read_text()), proc.stdout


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
    report = _compare(tmp_path / "race.mcap", "--config", tmp_path / "config.yaml")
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
    report = _compare(tmp_path / "race.mcap")
    assert report["within_tolerance"], json.dumps(report)


@pytest.fixture(scope="module")
def short_optimum(cfg):
    return solve_lap(load_track("short", 10.0), cfg, "long-run").solution.lap_time_s


def test_race_completes_within_limits_and_near_the_optimum(race, cfg, short_optimum):
    from lap_planner.ros.log_analysis import analyse, read_log
    out, s, stdout = race
    assert [lap["number"] for lap in s["laps"]] == [1, 2]
    for lap in s["laps"]:
        assert set(lap["max_temperature_degC"]) == set(NODE_NAMES) and lap["energy_used_J"] > 0
    for n in NODE_NAMES:
        assert s["plant_max_temperature_degC"][n] <= getattr(cfg.plant.thermal.limit_degC, n)
    assert abs(s["laps"][1]["lap_time_s"] / short_optimum - 1) < 0.02, (s["laps"], short_optimum)
    assert s["replans"] > 10 and s["fallbacks"] == 0 and s["replan_failures"] == 0
    lat = s["replan_latency_s"]
    assert 0 < lat["p50"] <= lat["p95"] <= lat["max"]
    # lockstep: a replan is in use replan_period_s of simulated time after its state, never
    # sooner, however long it took (the setpoint of that instant waited for it, up to 1.5 s
    # of wall time): what the car drives does not depend on how busy the machine is
    replans = analyse(read_log(out / "race.mcap", cfg.battery.energy_budget_J)).replans
    lags = np.array([r.accepted_s - r.planned_from_s for r in replans])
    period = cfg.planner.replan_period_s
    assert lags.size >= 10 and lags.min() >= period - 1e-6
    assert period - 1e-6 <= np.median(lags) < period + 1.0 / cfg.planner.setpoint_rate_hz
    assert (out / "race.png").stat().st_size > 20_000 and "lap 2:" in stdout
    assert s["topics"] == {t.name: t.type for t in topics.TOPICS}


def test_race_log_opens_in_strict_readers_with_the_configured_rates(race):
    out, s, _ = race
    path = out / "race.mcap"
    from rosbags.highlevel import AnyReader
    with AnyReader([path]) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
        types = {c.topic: c.msgtype for c in r.connections}
        for c, _, raw in r.messages(connections=[c for c in r.connections
                                                 if c.topic == topics.BATTERY]):
            assert 0 < r.deserialize(raw, c.msgtype).percentage <= 1.0
    assert types == {t.name: t.type for t in topics.TOPICS}
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(path, "rb") as f:
        decoded = sum(1 for _ in make_reader(f, decoder_factories=[DecoderFactory()])
                      .iter_decoded_messages())
    assert decoded == sum(counts.values())
    duration = s["simulated_time_s"]
    for topic, rate in RATES_HZ.items():
        assert abs(counts[topic] / (rate * duration) - 1) < 0.05, (topic, counts[topic])
    # Lockstep, the start gate and the publishers' history: the log holds the setpoint of every
    # period the plant waited for (0.02 s, 0.04 s, ...; t = 0 may precede the recorder), but
    # for periods the planner let pass (a stall of 2 s wall, counted by the simulator).
    with AnyReader([path]) as r:
        conn = [c for c in r.connections if c.topic == topics.SETPOINT]
        stamps = [convert.setpoint_from_msg(r.deserialize(raw, c.msgtype))[0]
                  for c, _, raw in r.messages(connections=conn)]
    period = 1.0 / RATES_HZ[topics.SETPOINT]
    waited = {round(k * period, 6) for k in range(1, int(duration / period + 1e-6) + 1)}
    assert len(set(stamps)) == len(stamps)
    assert len(waited - {round(t, 6) for t in stamps}) <= s["lockstep_timeouts"]
    assert counts[topics.DIAGNOSTICS] >= 2.0 * duration * 0.95
    assert counts[topics.PLAN] >= s["replans"]
    meta = log_metadata(path)                        # what produced the log
    assert json.loads(meta["config"])["track"]["name"] == "short" and meta["laps"] == "2"
    assert meta["git_revision"] != "" and "package_version" in meta


def test_replay_publishes_in_order_with_the_original_timing(race, tmp_path):
    out, _, _ = race
    clip = tmp_path / "clip.mcap"                  # the race's 20 s to 28 s, replayed at 2x
    w = LogWriter(clip, {"clip": "20-28 s"})
    for m in iter_log(out / "race.mcap"):
        if 20e9 <= m.log_time_ns < 28e9:
            w.write(m.topic, m.type_name, m.data, m.log_time_ns, m.publish_time_ns)
    w.close()
    env = ros_environment(domain(2), tmp_path)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    with rclpy_context(env) as ctx:
        node = rclpy.create_node("replay_check", context=ctx)
        got = []
        # a reader history that holds the whole clip, as the recorder's does, and the time the
        # replayer sent each message (its DDS source timestamp): what this test process does
        # when, on a busy machine, is not the replayer's timing
        node.create_subscription(Odometry, topics.TRACK_POSITION,
                                 lambda m, info: got.append((info["source_timestamp"] * 1e-9, m)),
                                 topics.with_depth(topics.STREAM, 1000))
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        proc = subprocess.Popen([sys.executable, "-m", "lap_planner", "replay", str(clip),
                                 "--rate", "2", "--wait-s", "20"], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)
        for _ in range(50):
            ex.spin_once(timeout_sec=0.01)
        assert proc.wait(5) == 0, proc.stdout.read().decode()[-2000:]
    stamps = np.array([convert.track_position_from_msg(m).stamp_s for _, m in got])
    sent = np.array([t for t, _ in got])
    assert len(got) == pytest.approx(400, abs=2)             # 8 s at 50 Hz, all delivered
    assert np.all(np.diff(stamps) > 0)                       # in order
    # timing: sent at the log's times at rate 2 within 10 %
    span_log = (stamps[-1] - stamps[0]) / 2.0
    assert abs((sent[-1] - sent[0]) / span_log - 1) < 0.10
    lateness = (sent - sent[0]) - (stamps - stamps[0]) / 2.0
    assert np.max(np.abs(lateness)) < 0.10 * span_log


def _faults_race(cfg, out: Path):
    """One lap on the short track with a fault every 8 s of simulated time, two recorders
    (one killed with SIGKILL mid-race) and a planner killed at 40 s and restarted (half the
    lap left for it to compute its reference plan and replan again, in a worker that runs
    below the nodes' priority on a busy machine)."""
    faulty = override(cfg, track__name="short", simulator__laps=1,
                      simulator__real_time_factor=2.0, simulator__start_temperature_rise_K=50.0)
    params = write_params_file(faulty, out / "config.yaml")
    schedule = out / "faults.yaml"
    schedule.write_text(yaml.safe_dump(dump_faults(FaultSchedule((
        Fault("nan_temperature", 8.0), Fault("battery_stale", 16.0),
        Fault("position_jump", 24.0), Fault("solver_failure", 32.0))))))
    faults = f"fault_schedule:={schedule}"
    env = ros_environment(domain(3), out)
    rec = {}
    for name in ("keeper", "victim"):
        rec[name] = start(f"recorder_{name}", node_command(
            "recorder", None, f"output:={out / (name + '.mcap')}", "use_sim_time:=true",
            "flush_period_s:=0.5"), env, out)
    planner = start("planner", node_command("planner", params, "use_sim_time:=true", faults),
                    env, out)
    sim = start("simulator", node_command("simulator", params, "wait_for_plan_s:=120.0", faults,
                                          "min_subscribers:=3",
                                          f"summary_file:={out / 'sim.json'}"), env, out)
    clock = _ClockWatch(env)
    try:
        clock.wait_until(30.0, timeout=120)
        t_kill_wall = time.time_ns()
        rec["victim"].popen.send_signal(signal.SIGKILL)
        rec["victim"].popen.wait()
        clock.wait_until(40.0, timeout=60)
        planner.popen.send_signal(signal.SIGKILL)
        planner.popen.wait()
        killed_at = clock.now
        # restart only after the setpoints have certainly timed out (in simulated time, so
        # however busy the machine): the simulator's safe driver must take over meanwhile
        clock.wait_until(killed_at + 2 * faulty.simulator.setpoint_timeout_s, timeout=60)
        planner = start("planner_restarted", node_command("planner", params,
                                                          "use_sim_time:=true", faults), env, out)
        assert sim.popen.wait(timeout=180) == 0
    finally:
        clock.close()
        for p in (planner, rec["keeper"], sim):
            p.stop()
    assert not survivors(env["ROS_DOMAIN_ID"]), "a process of the fault race outlived it"
    return faulty, killed_at, t_kill_wall


@pytest.mark.slow
def test_a_killed_race_takes_its_nodes_with_it(tmp_path):
    """``lap-planner race`` killed with SIGKILL (no chance to stop anything): its simulator,
    planner (with its solver worker) and recorder end at once, and the recorder still
    finishes race.mcap (SIGTERM at its parent's death)."""
    env = ros_environment(domain(12), tmp_path)
    race = subprocess.Popen([sys.executable, "-m", "lap_planner", "race", "--laps", "3",
                             "--track", "short", "--out", str(tmp_path)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sim_log = tmp_path / "simulator.log"
    deadline = time.monotonic() + 120
    while not (sim_log.exists() and "lap 1" in sim_log.read_text(errors="replace")):
        assert race.poll() is None and time.monotonic() < deadline, "the race did not start"
        time.sleep(0.5)
    race.send_signal(signal.SIGKILL)
    race.wait()
    assert not survivors(env["ROS_DOMAIN_ID"], wait_s=20.0), "a node outlived its race"
    check_log(tmp_path / "race.mcap")
    assert any(m.topic == topics.SETPOINT for m in iter_log(tmp_path / "race.mcap"))


class _ClockWatch:
    """Follows /clock from this test process (its own rclpy context)."""

    def __init__(self, env):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock
        self.ctx = open_context(env)
        self.node = rclpy.create_node("clock_watch", context=self.ctx)
        self.now = 0.0
        self.node.create_subscription(Clock, topics.CLOCK, self._on, topics.CLOCK_QOS)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def _on(self, msg):
        self.now = convert.clock_from_msg(msg)

    def wait_until(self, t, timeout):
        deadline = time.monotonic() + timeout
        while self.now < t:
            assert time.monotonic() < deadline, f"simulated time stuck at {self.now}"
            self.ex.spin_once(timeout_sec=0.05)

    def close(self):
        import rclpy
        rclpy.shutdown(context=self.ctx)


@pytest.fixture(scope="module")
def faults(cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("faults")
    faulty, killed_at, t_kill_wall = _faults_race(cfg, out)
    return out, faulty, killed_at, t_kill_wall


def _setpoints_and_status(path):
    sps, status = [], []
    for m in iter_log(path):
        if m.topic == topics.SETPOINT:
            sps.append(convert.setpoint_from_msg(deserialize(m)))
        elif m.topic == topics.DIAGNOSTICS:
            status += convert.status_from_msg(deserialize(m))
    return sps, status


def test_faults_keep_setpoints_safe_and_are_reported(faults):
    out, cfg, killed_at, _ = faults
    sps, status = _setpoints_and_status(out / "keeper.mcap")
    track = load_track("short", cfg.planner.ds_m)
    v_max = max_speed_profile(track, cfg.vehicle, cfg.mass_kg)
    t = np.array([s for s, _ in sps])
    # rate held (outside the planner's restart) and never a gap that hands the plant to its
    # safe driver (the simulator's setpoint timeout; a busy machine measured 0.11 s once)
    alive = (t < killed_at - 0.1) | (t > killed_at + 20.0)
    gaps = np.diff(t)
    assert np.max(gaps[alive[1:] & alive[:-1]]) < cfg.simulator.setpoint_timeout_s
    before = t[(t > 1.0) & (t < killed_at - 1.0)]
    assert abs((len(before) - 1) / (before[-1] - before[0]) / 50.0 - 1) < 0.05
    # nothing non-finite or out of range, ever
    for _, c in sps:
        values = (c.F_m_N, c.torque_Nm, c.gamma, c.v_mps, c.omega_m_radps)
        assert all(math.isfinite(x) for x in values)
        assert abs(c.F_m_N) <= 1.001 * float(max_motor_force_N(cfg, c.gamma, max(c.v_mps, 1.0)))
        assert 0 <= c.v_mps <= 1.001 * float(np.max(v_max)) and c.gamma > 0
    # every fault reported on /diagnostics while it lasted
    def reported(text, start, end):
        return any(start <= s.stamp_s <= end and text in s.message and s.level != "ok"
                   for s in status)
    assert reported("temperature pm invalid", 8.0, 12.0)
    assert reported("battery", 16.0, 21.0)
    assert reported("jumped back", 24.0, 28.0)
    # the replan running when the solver fault began fails when it ends (before the planner
    # is killed at 40 s, however long a replan takes on a busy machine)
    assert reported("replan failed", 32.0, 40.0)
    sessions = {s.values.get("session") for s in status}
    assert len(sessions - {None}) == 2                          # the restarted planner
    assert any(s.stamp_s > killed_at and s.values.get("replans", "0") != "0" for s in status)
    # and the plant stayed within its limits
    sim = json.loads((out / "sim.json").read_text())
    assert len(sim["laps"]) == 1
    for n in NODE_NAMES:
        assert sim["plant_max_temperature_degC"][n] <= getattr(cfg.plant.thermal.limit_degC, n)
    assert sim["fallback_starts_s"], "the safe driver took over while the planner restarted"


def test_killed_recorder_is_recovered_up_to_the_last_second(faults):
    out, _, _, t_kill_wall = faults
    res = recover(out / "victim.mcap", out / "victim.recovered.mcap")
    assert not res.complete and res.messages > 1000
    recovered = list(iter_log(out / "victim.recovered.mcap"))
    kept = {(m.topic, m.data) for m in recovered}
    # each topic from the victim's first message of it on (before, it was still discovering
    # that publisher) up to 1 s before the kill
    began = {}
    for m in recovered:
        began.setdefault(m.topic, m.publish_time_ns)
    assert set(began) == {t.name for t in topics.TOPICS}
    wanted = [m for m in iter_log(out / "keeper.mcap")
              if began.get(m.topic, t_kill_wall) < m.publish_time_ns < t_kill_wall - 1_000_000_000
              and m.topic != topics.PLAN]
    missing = [m for m in wanted if (m.topic, m.data) not in kept]
    assert len(wanted) > 1000 and not missing, f"{len(missing)} of {len(wanted)} lost"


def test_sigint_gives_a_finished_file(faults):
    out = faults[0]
    from mcap.reader import make_reader
    with open(out / "keeper.mcap", "rb") as f:
        summary = make_reader(f).get_summary()            # needs the summary and footer
    assert summary is not None and summary.statistics.message_count > 10000
    from rosbags.highlevel import AnyReader
    with AnyReader([out / "keeper.mcap"]) as r:
        assert sum(c.msgcount for c in r.connections) == summary.statistics.message_count


def _compare(log, *args):
    proc = subprocess.run([sys.executable, "-m", "lap_planner", "replay", str(log), "--compare",
                           "--track", "short", *args], capture_output=True, text=True,
                          timeout=600)
    report = json.loads(proc.stdout)
    assert proc.returncode == (0 if report["within_tolerance"] else 1), proc.stderr[-2000:]
    return report


def test_compare_replay_against_the_recorded_race(race):
    report = _compare(race[0] / "race.mcap")
    assert report["setpoints"] > 5000 and report["replans"] > 10
    assert report["within_tolerance"], json.dumps(report)


def test_compare_replay_catches_a_different_planner(race, tmp_path):
    """The regression check fails for a planner that would drive differently (a magnet
    limit 15 K lower)."""
    from conftest import default_yaml_data, write_yaml
    data = default_yaml_data()
    data["/**"]["ros__parameters"]["thermal"]["limit_degC"]["pm"] = 105.0
    report = _compare(race[0] / "race.mcap", "--config", write_yaml(tmp_path / "c.yaml", data))
    assert not report["within_tolerance"] and report["F_m_N_rms"] > 150.0


@pytest.mark.parametrize("node,override,said", [
    ("planner", "vehicle.mass_kg:=-5.0", ["vehicle.mass_kg = -5.0", "> 0 kg"]),
    ("simulator", "simulator.step_s:=0.5", ["simulator.step_s = 0.5", "<= 0.1 s"]),
    ("recorder", "flush_period_s:=1.0", ["parameter output", "required"]),
    ("replayer", "log:=/nonexistent.mcap", ["/nonexistent.mcap"]),
    ("planner", "fault_schedule:=/nonexistent.yaml", ["/nonexistent.yaml", "fault schedule"]),
    ("simulator", "fault_schedule:=/nonexistent.yaml", ["/nonexistent.yaml"]),
    ("simulator", "race_control_schedule:=/nonexistent.yaml",
     ["/nonexistent.yaml", "race control schedule"]),
])
def test_node_with_bad_parameter_exits_2_in_one_line(tmp_path, node, override, said):
    env = ros_environment(domain(4), tmp_path)
    proc = subprocess.run(node_command(node, None, override), env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and all(x in lines[0] for x in said), lines


def test_race_cli_bad_input(tmp_path, capsys):
    from conftest import run_cli
    code, _, err = run_cli(["race", "--laps", "0", "--out", tmp_path], capsys)
    assert code == 2 and "--laps" in err
    code, _, err = run_cli(["race", "--out", tmp_path, "--track", "nowhere"], capsys)
    assert code == 2 and "nowhere" in err and len(err.strip().splitlines()) == 1
    log = tmp_path / "a.mcap"
    LogWriter(log, {}).close()
    code, _, err = run_cli(["replay", log, "--rate", "0"], capsys)
    assert code == 2 and "--rate 0" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli(["replay", tmp_path / "none.mcap"], capsys)
    assert code == 2 and "no such file" in err
    bad = tmp_path / "rc.yaml"
    bad.write_text("- {at_s: 40, until_s: 90, cap_kph: 900}\n")
    code, _, err = run_cli(["race", "--out", tmp_path, "--track", "short", "--race-control",
                            bad], capsys)
    assert code == 2 and "neutralisation 0" in err and len(err.strip().splitlines()) == 1


def test_colcon_build_installs_the_executables(tmp_path):
    ws = tmp_path / "ws"
    (ws / "src").mkdir(parents=True)
    for pkg in ("lap_planner", "lap_msgs_py"):
        (ws / "src" / pkg).symlink_to(REPO / "ros2_ws" / "src" / pkg)
    colcon = Path(sys.executable).with_name("colcon")
    proc = subprocess.run([str(colcon), "build", "--base-paths", "src"], cwd=ws,
                          capture_output=True, text=True, timeout=600,
                          env={**os.environ, "COLCON_HOME": str(tmp_path / "colcon_home")})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    lib = ws / "install" / "lap_planner" / "lib" / "lap_planner"
    for exe in ("planner", "simulator", "recorder", "replayer", "lap-planner"):
        assert (lib / exe).is_file() and os.access(lib / exe, os.X_OK), exe
    share = ws / "install" / "lap_planner" / "share" / "lap_planner"
    assert (share / "config" / "default.yaml").is_file()
    assert (share / "config" / "fastdds_localhost.xml").is_file()
    import xml.etree.ElementTree as ET
    deps = {e.text for e in ET.parse(REPO / "ros2_ws/src/lap_planner/package.xml").getroot()
            if e.tag.endswith("depend")}
    for pkg in ("rclpy", "std_msgs", "sensor_msgs", "nav_msgs", "trajectory_msgs",
                "diagnostic_msgs", "rosgraph_msgs", "builtin_interfaces", "lap_msgs_py"):
        assert pkg in deps, pkg


LOCKSTEP_DOMAINS = {"idle": 15, "run_a": 16, "run_b": 17}


def _lockstep_run(tmp_path, name, periods, respond=True):
    """The simulator in lockstep (no pacing) against a responder in this process that answers
    every setpoint period with one constant command; the positions it published."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from lap_planner.core.signals import Command
    # each run its own domain: a run after another on the same one can match the endpoints
    # the last run left behind (discovery forgets them only when their lease ends)
    env = ros_environment(domain(LOCKSTEP_DOMAINS[name]), tmp_path)
    ctx = open_context(env)
    node = rclpy.create_node("lockstep_driver", context=ctx)
    pub = node.create_publisher(JointState, topics.SETPOINT, topics.STREAM)
    state = {"t": 0.0, "next": 0.02, "positions": []}
    cmd = Command(s_m=0.0, F_m_N=3000.0, torque_Nm=0.0, gamma=3.0, v_mps=60.0, omega_m_radps=0)

    def on_clock(msg):
        state["t"] = convert.clock_from_msg(msg)
        if respond and state["t"] + 1e-9 >= state["next"]:
            pub.publish(convert.setpoint_to_msg(cmd, state["t"]))
            state["next"] += 0.02

    def read_everything():
        node.create_subscription(Clock, topics.CLOCK, on_clock, topics.CLOCK_QOS)
        node.create_subscription(Odometry, topics.TRACK_POSITION, lambda m: state[
            "positions"].append(convert.track_position_from_msg(m)), topics.STREAM)
        # a reader on each of the simulator's other topics too: it starts once every one has
        # one (min_subscribers), not after wait_for_subscribers_s
        from sensor_msgs.msg import BatteryState, Temperature
        node.create_subscription(BatteryState, topics.BATTERY, lambda m: None, topics.STREAM)
        for n in NODE_NAMES:
            node.create_subscription(Temperature, topics.temperature_topic(n), lambda m: None,
                                     topics.STREAM)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    summary = tmp_path / f"{name}.json"
    sim = start(name, node_command("simulator", None, "track.name:=short",
                                   "simulator.lockstep:=true", "simulator.real_time_factor:=0.0",
                                   "min_subscribers:=1", "wait_for_plan_s:=0.0",
                                   f"summary_file:={summary}"), env, tmp_path)
    try:
        # the simulator holds its clock until it has these readers and its setpoint reader a
        # writer; this process reads only once its setpoint writer has the simulator's reader
        # too (each side matches on its own time: a setpoint sent before ours had would be
        # lost, and the lockstep would go on without it)
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)
        read_everything()
        deadline = time.monotonic() + (60 if respond else 4)
        while time.monotonic() < deadline and state["t"] < periods * 0.02:
            ex.spin_once(timeout_sec=0.01)
    finally:
        sim.stop()
        rclpy.shutdown(context=ctx)
    state["timeouts"] = json.loads(summary.read_text())["lockstep_timeouts"]
    return state


def test_lockstep_waits_for_setpoints_and_is_deterministic(tmp_path):
    idle = _lockstep_run(tmp_path, "idle", 100, respond=False)
    assert idle["t"] <= 0.06                      # held: 2 s of wall time per missing setpoint
    a = _lockstep_run(tmp_path, "run_a", 150)
    b = _lockstep_run(tmp_path, "run_b", 150)
    assert a["t"] >= 3.0 and b["t"] >= 3.0
    # every setpoint arrived (the simulator started once the test's publisher had matched)
    assert a["timeouts"] == 0 and b["timeouts"] == 0
    pa = {round(p.stamp_s, 3): p.s_m for p in a["positions"] if p.stamp_s <= 2.9}
    pb = {round(p.stamp_s, 3): p.s_m for p in b["positions"] if p.stamp_s <= 2.9}
    common = sorted(set(pa) & set(pb))
    assert len(common) > 100 and all(pa[t] == pb[t] for t in common)


def test_ros_parameters_from_the_yaml_equal_the_offline_config(tmp_path, cfg):
    """The default YAML as a params file gives every node the offline config, and every
    field is a declared parameter with the dataclass default."""
    import rclpy
    from lap_planner.core.params import default_config_path, iter_fields
    from lap_planner.ros.common import config_from_parameters, declare_config
    env = ros_environment(domain(9), tmp_path)
    # with the file, then with the defaults only
    for args in (["--ros-args", "--params-file", str(default_config_path())], []):
        with rclpy_context(env, args) as ctx:
            node = rclpy.create_node("planner", context=ctx)
            declare_config(node)
            assert config_from_parameters(node) == cfg
            assert all(node.has_parameter(name) for name, _ in iter_fields())


def set_parameter(node, executor, name, value, timeout_s=10.0):
    """What ``ros2 param set /planner NAME VALUE`` gets back (None: no answer)."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    client = node.create_client(SetParameters, "/planner/set_parameters")
    if not client.wait_for_service(timeout_sec=timeout_s):
        return None
    if isinstance(value, bool):
        value = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    else:
        value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
    future = client.call_async(SetParameters.Request(
        parameters=[Parameter(name=name, value=value)]))
    executor.spin_until_future_complete(future, timeout_sec=timeout_s)
    return future.result().results[0] if future.done() else None


class _AdversarialDriver:
    """This test process as the vehicle: /clock at 100 Hz of simulated time (paced by the
    wall clock), a car going round at 50 m/s, and sensors that lie on a schedule."""

    SPEED = 50.0

    def __init__(self, env, cfg):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import BatteryState, JointState, Temperature
        from trajectory_msgs.msg import JointTrajectory
        self.cfg, self.ctx = cfg, open_context(env)
        self.node = rclpy.create_node("adversary", context=self.ctx)
        self.lap = load_track("short", cfg.planner.ds_m).length_m
        pub = self.node.create_publisher
        self.clock = pub(Clock, topics.CLOCK, topics.CLOCK_QOS)
        self.position = pub(Odometry, topics.TRACK_POSITION, topics.STREAM)
        self.battery = pub(BatteryState, topics.BATTERY, topics.STREAM)
        self.temperature = {n: pub(Temperature, topics.temperature_topic(n), topics.STREAM)
                            for n in NODE_NAMES}
        self.setpoints, self.status, self.plans = [], [], 0
        sub = self.node.create_subscription
        sub(JointState, topics.SETPOINT, lambda m: self.setpoints.append(
            (self.wall(), *convert.setpoint_from_msg(m))), topics.STREAM)
        sub(DiagnosticArray, topics.DIAGNOSTICS,
            lambda m: self.status.extend(convert.status_from_msg(m)), topics.STREAM)
        sub(JointTrajectory, topics.PLAN, lambda m: setattr(self, "plans", self.plans + 1),
            topics.LATCHED)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.wall0 = time.monotonic()
        self.ahead_s = 100.0                # simulated time = wall time + ahead_s

    def wall(self) -> float:
        return time.monotonic() - self.wall0

    def true_s(self, sim_t: float) -> float:
        """Where the car is at simulated time ``sim_t``: it drives on at SPEED in wall time,
        through a clock jump too."""
        return (self.SPEED * (sim_t - self.ahead_s)) % self.lap

    def send(self, sim_t, s=None, v=None, battery=0.8, temperature=None):
        from lap_planner.core.signals import BatteryReading, NodeTemperature, TrackPosition
        self.clock.publish(convert.clock_to_msg(sim_t))
        self.position.publish(convert.track_position_to_msg(TrackPosition(
            sim_t, self.true_s(sim_t) if s is None else s, self.SPEED if v is None else v)))
        budget = self.cfg.battery.energy_budget_J
        if round(sim_t * 100) % 10 == 0:                        # 10 Hz
            self.battery.publish(convert.battery_to_msg(BatteryReading(
                sim_t, battery * budget, 700.0, 50.0), budget, 700.0))
            for n in NODE_NAMES:
                value = (temperature or {}).get(n, 80.0)
                self.temperature[n].publish(convert.temperature_to_msg(
                    NodeTemperature(sim_t, n, value)))

    def run(self, until_wall_s, lie=lambda wall, sim: {}):
        """Publish one 10 ms period at a time until ``until_wall_s`` (wall, since start)."""
        while (wall := self.wall()) < until_wall_s:
            sim_t = round(wall + self.ahead_s, 2)
            self.send(sim_t, **lie(wall, sim_t))
            end = time.monotonic() + 0.01
            while time.monotonic() < end:
                self.ex.spin_once(timeout_sec=max(0.0, end - time.monotonic()))

    def close(self):
        import rclpy
        rclpy.shutdown(context=self.ctx)


def test_planner_survives_adversarial_inputs(tmp_path, cfg):
    """NaN and inf temperatures, a battery below empty, a speed of 1e4 m/s, a position 1 km
    ahead and one off the track, /clock jumping back 24 s and a 5 kHz flood of positions: the
    planner stays up, its setpoints stay finite, inside the envelope and within 60 m of the
    car, and every rejection is reported on /diagnostics."""
    env = ros_environment(domain(11), tmp_path)
    planner = start("planner", node_command("planner", None, "use_sim_time:=true",
                                            "track.name:=short"), env, tmp_path)
    car = _AdversarialDriver(env, cfg)
    try:
        deadline = time.monotonic() + 120
        while car.plans == 0:                 # the reference plan: clock and sensors flowing
            assert time.monotonic() < deadline and planner.popen.poll() is None
            car.run(car.wall() + 0.5)
        planned = car.wall()
        t0 = car.wall() + 2.0
        car.run(t0)

        def lie(wall, sim_t):
            r = wall - t0
            if 0 <= r < 0.8:
                return {"temperature": {"pm": math.nan, "st": math.inf}}
            if 1 <= r < 1.8:
                return {"battery": -0.4}
            if 2 <= r < 2.8:
                return {"v": 1e4}
            if 3 <= r < 3.5:
                return {"s": (car.true_s(sim_t) + 1000.0) % car.lap}
            if 4 <= r < 4.5:
                return {"s": -500.0}
            return {}

        car.run(t0 + 6.0, lie)
        car.ahead_s -= 24.0                   # /clock jumps back 24 s; the car drives on
        car.run(t0 + 9.0)
        flood_end = t0 + 14.0                 # positions at 5 kHz for 5 s
        from lap_planner.core.signals import TrackPosition
        while (wall := car.wall()) < flood_end:
            sim_t = wall + car.ahead_s
            for _ in range(10):
                car.position.publish(convert.track_position_to_msg(TrackPosition(
                    sim_t, car.true_s(sim_t), car.SPEED)))
            car.send(round(sim_t, 2))
            car.ex.spin_once(timeout_sec=0.0)
            time.sleep(0.002)
        car.run(flood_end + 1.0)
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock
        # /clock before 1970 (rclpy's time source raises): bursts of 0.2 s of it between
        # seconds of good clock until the planner has said so (a busy planner may take its
        # queue of 10 only after good clocks have replaced them: then the next burst)
        for _ in range(10):
            for _ in range(20):
                car.clock.publish(Clock(clock=Time(sec=-5)))
                car.ex.spin_once(timeout_sec=0.01)
            car.run(car.wall() + 1.0)
            said = " ".join(st.message for st in car.status)
            if "message rejected" in said and "rejected (before 1970)" in said:
                break
        car.run(car.wall() + 1.0)
        assert planner.popen.poll() is None, "the planner died"
        live = set_parameter(car.node, car.ex, "planner.ds_m", 20.0)
        switch = set_parameter(car.node, car.ex, "estimator_frozen", True)
        car.run(car.wall() + 1.0)
    finally:
        car.close()
        planner.stop()
    assert not survivors(env["ROS_DOMAIN_ID"])
    assert len(car.setpoints) > 500
    v_max = float(np.max(max_speed_profile(load_track("short", cfg.planner.ds_m),
                                           cfg.vehicle, cfg.mass_kg)))
    for received, stamp, c in car.setpoints:
        values = (c.F_m_N, c.torque_Nm, c.gamma, c.v_mps, c.omega_m_radps)
        assert all(math.isfinite(x) for x in values), c
        assert abs(c.F_m_N) <= 1.001 * float(max_motor_force_N(cfg, c.gamma, max(c.v_mps, 1.0)))
        assert 0 <= c.v_mps <= 1.001 * v_max and c.gamma > 0
        if received < planned + 0.5:      # still starting: it may not know the car yet
            continue
        # where the car was at that stamp: before or after the clock jump (1200 m apart)
        away = min(abs((c.s_m - car.SPEED * (stamp - ahead) + car.lap / 2) % car.lap
                       - car.lap / 2) for ahead in (100.0, 76.0))
        assert away <= 60.0, (stamp, c.s_m, away)
    texts = [s.message for s in car.status if s.level != "ok"]
    for said in ("temperature pm invalid", "temperature st invalid", "battery energy invalid",
                 "track position invalid", "jumped ahead 1000 m", "ROS time jumped back 24",
                 "message rejected", "rejected (before 1970)"):
        assert any(said in t for t in texts), said
    # a live ``ros2 param set`` is refused with the reason, not silently ignored
    assert live is not None and not live.successful
    assert "planner.ds_m" in live.reason and "restart" in live.reason
    # ... but the estimator's switches are live, and the status says so
    assert switch is not None and switch.successful
    assert any(s.values.get("estimator_frozen") == "True" for s in car.status)

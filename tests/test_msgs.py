"""lap_msgs_py: every conversion round-trips through a serialized ROS message; the schema
text is what MCAP readers need; the topic table and the README agree."""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import replace

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from conftest import REPO
from lap_msgs_py import schema, topics
from lap_planner.ros import convert
from lap_planner.core.signals import (BatteryReading, Command, NodeTemperature, Plan,
                                      Sensitivities, Status, TrackPosition)


def through_the_wire(msg):
    """Serialize to CDR and back, as DDS and the MCAP log do."""
    return deserialize_message(serialize_message(msg), type(msg))


def test_track_position_round_trip():
    p = TrackPosition(stamp_s=12.345678901, s_m=2345.25, v_mps=61.5, variance_m2=0.04)
    msg = through_the_wire(convert.track_position_to_msg(p))
    assert msg.header.frame_id == "track" and msg.child_frame_id == "base_link"
    back = convert.track_position_from_msg(msg)
    assert back.s_m == p.s_m and back.v_mps == p.v_mps and back.variance_m2 == p.variance_m2
    assert abs(back.stamp_s - p.stamp_s) < 1e-9


def test_battery_round_trip_and_conventions():
    b = BatteryReading(stamp_s=3.5, energy_J=31.25e6, voltage_V=701.5, current_A=120.0)
    msg = through_the_wire(convert.battery_to_msg(b, allocation_J=50e6, nominal_voltage_V=710.0))
    assert msg.current == pytest.approx(-120.0)         # negative when discharging
    assert msg.percentage == pytest.approx(0.625)
    assert msg.charge == pytest.approx(31.25e6 / 3600 / 710.0, rel=1e-6)
    assert math.isnan(msg.temperature)                   # not measured
    back = convert.battery_from_msg(msg, allocation_J=50e6)
    assert back.energy_J == pytest.approx(b.energy_J, rel=1e-6)   # float32 percentage
    assert back.voltage_V == pytest.approx(b.voltage_V) and back.current_A == pytest.approx(120.0)


@pytest.mark.parametrize("node", topics.NODE_NAMES)
def test_temperature_round_trip(node):
    t = NodeTemperature(stamp_s=100.01, node=node, degC=119.75, variance_degC2=0.25)
    msg = through_the_wire(convert.temperature_to_msg(t))
    assert msg.header.frame_id == f"motor/{node}"
    assert convert.temperature_from_msg(msg) == NodeTemperature(
        stamp_s=pytest.approx(100.01), node=node, degC=119.75, variance_degC2=0.25)


def test_setpoint_round_trip():
    c = Command(s_m=1500.0, F_m_N=4321.5, torque_Nm=250.25, gamma=2.466, v_mps=55.5,
                omega_m_radps=402.5)
    msg = through_the_wire(convert.setpoint_to_msg(c, 7.02))
    assert list(msg.name) == ["motor", "transmission", "vehicle"]
    stamp, back = convert.setpoint_from_msg(msg)
    assert back == c and stamp == pytest.approx(7.02)


def test_setpoint_of_another_layout_is_rejected():
    msg = convert.setpoint_to_msg(Command(0, 0, 0, 1, 0, 0), 0.0)
    msg.name = ["left_wheel", "right_wheel", "steering"]
    with pytest.raises(ValueError, match="joints"):
        convert.setpoint_from_msg(msg)


def _plan(closed: bool, n: int = 40, length: float = 800.0, far: bool = False) -> Plan:
    rng = np.random.default_rng(1)
    d = np.arange(n) * (length / n if closed else 10.0)
    if far:                      # 10 m cells, then 30 m ones (a replan's far cells) to the end
        d = np.concatenate([np.arange(25) * 10.0, 250.0 + np.arange(n - 25) * (550.0 / (n - 25))])
    return Plan(start_m=600.0, lap_length_m=length, d_m=d, t_s=np.cumsum(rng.uniform(0.1, 0.3, n)),
                v_mps=rng.uniform(20, 80, n), F_m_N=rng.uniform(-5e3, 5e3, n),
                gamma=np.full(n, 2.5), E_b_J=np.linspace(40e6, 30e6, n),
                theta_degC=rng.uniform(60, 120, (6, n)), closed=closed, source="replan")


def _priced(plan: Plan) -> Plan:
    rng = np.random.default_rng(2)
    n = plan.d_m.size
    return replace(plan, prices=Sensitivities(
        energy_s_per_MJ=-0.3185, limit_s_per_K=np.array([0, 0, -0.21, 0, 0, -0.05]),
        power_s_per_kWm=-rng.uniform(0, 1e-4, n), vmax_s_per_mpsm=-rng.uniform(0, 1e-2, n)))


@pytest.mark.parametrize("closed,far,priced", [(True, False, True), (False, False, True),
                                               (True, True, True), (False, False, False)])
def test_plan_round_trip(closed, far, priced):
    plan = _plan(closed, far=far)
    plan = _priced(plan) if priced else plan
    msg = through_the_wire(convert.plan_to_msg(plan, 42.0))
    assert list(msg.joint_names) == list(convert.PLAN_FIELDS)
    stamp, back = convert.plan_from_msg(msg, plan.lap_length_m)
    assert stamp == 42.0 and back.closed == closed
    np.testing.assert_allclose(back.s_m, plan.s_m, atol=1e-9)
    np.testing.assert_allclose(back.d_m, plan.d_m, atol=1e-9)
    np.testing.assert_allclose(back.t_s, plan.t_s, atol=1e-9)
    for name in ("v_mps", "F_m_N", "gamma", "E_b_J", "theta_degC"):
        np.testing.assert_array_equal(getattr(back, name), getattr(plan, name))
    # the plan sampled across the line (start 600 m on an 800 m lap) agrees
    assert back.sample(50.0)["v_mps"] == pytest.approx(plan.sample(50.0)["v_mps"])
    # its prices: the per-node ones per point, the horizon's the same at every point
    if not priced:
        assert back.prices is None
        return
    for name in ("power_s_per_kWm", "vmax_s_per_mpsm", "limit_s_per_K"):
        np.testing.assert_array_equal(getattr(back.prices, name), getattr(plan.prices, name))
    assert back.prices.energy_s_per_MJ == plan.prices.energy_s_per_MJ
    energy = convert.PLAN_FIELDS.index("energy_s_per_MJ")
    assert {p.positions[energy] for p in msg.points} == {-0.3185}


def test_a_plan_logged_before_the_prices_is_read_and_a_malformed_one_refused():
    plan = _plan(True)
    msg = convert.plan_to_msg(plan, 1.0)
    width = len(convert.TRAJECTORY_FIELDS)
    msg.joint_names = list(convert.TRAJECTORY_FIELDS)
    for p in msg.points:
        p.positions = list(p.positions)[:width]
    _, back = convert.plan_from_msg(through_the_wire(msg), plan.lap_length_m)
    assert back.prices is None
    np.testing.assert_array_equal(back.theta_degC, plan.theta_degC)
    msg.points[3].positions = list(msg.points[3].positions)[:-1]     # one value short
    with pytest.raises(ValueError, match="positions"):
        convert.plan_from_msg(msg, plan.lap_length_m)


@pytest.mark.parametrize("level", ["ok", "warn", "error", "stale"])
def test_status_round_trip(level):
    s = Status(stamp_s=9.5, name="lap_planner: planner", level=level, message="hello",
               values={"replans": "3", "solve_time_s": "0.25"})
    (back,) = convert.status_from_msg(through_the_wire(convert.status_to_msg(s)))
    assert back == s


def test_clock_round_trip():
    msg = through_the_wire(convert.clock_to_msg(1234.567))
    assert convert.clock_from_msg(msg) == pytest.approx(1234.567, abs=1e-9)


@pytest.mark.parametrize("t", topics.TOPICS, ids=lambda t: t.name)
def test_schema_definitions_decode_our_messages(t):
    """mcap_ros2 parses our ros2msg text and decodes a real message serialized by rclpy."""
    from mcap_ros2._dynamic import generate_dynamic
    text = schema.definition(t.type)
    assert text.count("MSG: ") >= (0 if t.type.endswith("Clock") else 1)
    decoders = generate_dynamic(t.type, text)
    cls = schema.message_class(t.type)
    decoded = decoders[t.type](serialize_message(cls()))
    assert decoded is not None


def test_readme_topic_table_lists_every_topic():
    readme = (REPO / "README.md").read_text()
    for t in topics.TOPICS:
        assert f"`{t.name}`" in readme and t.type in readme, t.name


@pytest.mark.slow
def test_lap_msgs_py_installs_and_passes_its_tests_without_lap_planner(tmp_path):
    """lap_msgs_py is a package of its own: installed alone (no lap_planner beside it) it
    imports, and its own tests pass with lap_planner refused."""
    import subprocess
    import sys
    src = tmp_path / "lap_msgs_py"             # a copy: the build leaves nothing in the tree
    shutil.copytree(REPO / "ros2_ws" / "src" / "lap_msgs_py", src,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-build-isolation", "--disable-pip-version-check", "--target",
                    str(site), str(src)], check=True, capture_output=True, timeout=300)
    assert not (site / "lap_planner").exists()
    env = dict(os.environ, PYTHONPATH=str(site))
    where = subprocess.run([sys.executable, "-c",
                            "import lap_msgs_py; print(lap_msgs_py.__file__)"],
                           env=env, capture_output=True, text=True, check=True)
    assert where.stdout.strip().startswith(str(site))
    tests = tmp_path / "test"
    shutil.copytree(src / "test", tests)
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          "--rootdir", str(tmp_path), str(tests)], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert " passed" in run.stdout


def test_speed_cap_round_trip():
    from lap_planner.core.race_control import SpeedCap
    for cap in (SpeedCap(22.5), SpeedCap(15.0, 1200.0, 1800.0)):
        msg = through_the_wire(convert.speed_cap_to_msg(cap, 40.25))
        assert msg.header.frame_id == "track" and convert.stamp_of(msg) == pytest.approx(40.25)
        assert convert.speed_cap_from_msg(msg) == cap
    assert convert.speed_cap_from_msg(through_the_wire(convert.speed_cap_to_msg(None, 1.0))) \
        is None

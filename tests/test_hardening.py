"""Bad input, one class at a time: every file, option and sensor value the project reads is
refused with one line naming it (exit 2), or rejected and reported while the planner keeps
going. The seeded fuzzing over the same inputs is tests/test_fuzz.py."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from conftest import run_cli
from lap_planner.core.errors import ConfigError, TrackError
from lap_planner.core.inputs import load_yaml, read_text
from lap_planner.core.params import load_config
from lap_planner.core.track import load_track

LOOP = [(500 * math.cos(2 * math.pi * i / 300), 500 * math.sin(2 * math.pi * i / 300))
        for i in range(300)]


def csv(path, points, header="# x_m,y_m", extra=None):
    rows = [header] + [",".join(f"{v:.3f}" for v in p) + (extra(i) if extra else "")
                       for i, p in enumerate(points)]
    path.write_text("\n".join(rows) + "\n")
    return path


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# -- YAML and files ---------------------------------------------------------------------------

def test_yaml_reads_numbers_as_the_ros_parameter_parser_does():
    data = load_yaml("a: 1e-8\nb: 22:22\nc: 0x10\nd: 1.5E+3\ne: yes\nf: null\ng: 7\n", "x",
                     ConfigError)
    assert data == {"a": 1e-8, "b": "22:22", "c": 16, "d": 1500.0, "e": True, "f": None,
                    "g": 7}
    assert isinstance(data["a"], float) and isinstance(data["g"], int)


@pytest.mark.parametrize("text,said", [
    ("a: 1\nb: 2\na: 3\n", "duplicate key 'a'"),
    ("a: &a [*a]\n", "recursive alias"),
    ("[" * 200 + "]" * 200, "nested deeper"),
])
def test_yaml_structure_errors(text, said):
    with pytest.raises(ConfigError, match=said):
        load_yaml(text, "x.yaml", ConfigError)


def test_yaml_alias_bomb_is_refused_at_once():
    lines = ["a: &a [x, x, x, x, x, x, x, x, x]"]
    lines += [f"{chr(98 + i)}: &{chr(98 + i)} [" + ", ".join(["*" + chr(97 + i)] * 9) + "]"
              for i in range(8)]                                  # 9^9 values expanded
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match="after expanding aliases"):
        load_yaml("\n".join(lines), "bomb.yaml", ConfigError)
    assert time.perf_counter() - t0 < 5.0          # linear in the text, not in the expansion


@pytest.mark.parametrize("data,said", [
    (b"a: caf\xe9\n", r"not UTF-8 text \(byte 0xe9 at offset 6\)"),
    ("a: 1\n".encode("utf-16"), "UTF-16"),
    (b"a: 1\x00\n", "NUL"),
    (b"x" * 2048, "larger than 1 kB"),
])
def test_read_text_refuses_what_is_not_small_utf8(tmp_path, data, said):
    path = tmp_path / "f.yaml"
    path.write_bytes(data)
    with pytest.raises(ConfigError, match=said):
        read_text(path, 1024, "config file", ConfigError)


def test_dev_zero_is_refused_without_reading_it_whole():
    with pytest.raises(ConfigError, match="larger than"):
        load_config("/dev/zero")
    with pytest.raises(TrackError, match="not a regular file"):
        load_track("/dev/zero", 10.0)


def test_duplicate_config_key_and_yaml_1_2_floats(tmp_path):
    from conftest import default_yaml_data, write_yaml
    text = (tmp_path / "base.yaml")
    write_yaml(text, default_yaml_data())
    body = text.read_text().replace("tolerance: 1.0e-08", "tolerance: 1e-8")
    assert "tolerance: 1e-8" in body
    (tmp_path / "ok.yaml").write_text(body)
    assert load_config(tmp_path / "ok.yaml").solver.tolerance == 1e-8      # a float, as rcl
    (tmp_path / "dup.yaml").write_text(body + body)          # every key twice
    second = len(body.splitlines()) + 1
    with pytest.raises(ConfigError, match=f"line {second} .*duplicate key '/\\*\\*'"):
        load_config(tmp_path / "dup.yaml")


def test_long_values_are_cut_in_messages(tmp_path, capsys):
    from conftest import default_yaml_data, write_yaml
    data = default_yaml_data()
    data["/**"]["ros__parameters"]["vehicle"]["mass_kg"] = "x" * 10_000
    code, _, err = run_cli(["solve", "--out", tmp_path / "o", "--config",
                            write_yaml(tmp_path / "c.yaml", data)], capsys)
    assert code == 2 and len(one_line(err)) < 300 and "vehicle.mass_kg" in err


# -- tracks -----------------------------------------------------------------------------------

@pytest.mark.parametrize("make,said", [
    (lambda p: csv(p, LOOP[:225]), r"last point is \d+ m from the first"),        # open C
    (lambda p: csv(p, LOOP[:150] + [LOOP[10]] + LOOP[150:]), "repeats the point of line 12"),
    (lambda p: csv(p, LOOP, "# x_m,y_m,elev_m",
                   lambda i: ",3000" if 5 <= i < 10 else ",0"), "grade"),
    (lambda p: csv(p, []), "0 distinct points"),
    (lambda p: csv(p, LOOP[:3] + [(1.0,)] + LOOP[4:]), "line 5: 1 values"),
    (lambda p: p.write_text("# x_m,y_m\n0," + "1" * 200_000 + "\n"), "not a CSV centreline"),
    (lambda p: csv(p, [(0, 0), (1e300, 0), (0, 1e300), (5, 5)]), r"at most 1e\+06 m"),
    (lambda p: csv(p, [(0, 0), (0.1, 0), (0.1, 0.1), (0, 0.1)]), "lap length 0.4 m"),
])
def test_degenerate_centrelines_are_refused(tmp_path, make, said):
    path = tmp_path / "t.csv"
    make(path)
    with pytest.raises(TrackError, match=said):
        load_track(str(path), 10.0)


ARC = "{type: arc, radius_m: 50, angle_deg: 360, direction: left}"


@pytest.mark.parametrize("first,last,extra,said", [
    ("{type: straight, length_m: 1e9}", ARC, "", "length_m = 1000000000.0"),
    ("{type: arc, radius_m: 50, angle_deg: 1e7, direction: left}", ARC, "", "angle_deg"),
    ("{type: straight, length_m: 500, grade_pct: 1e9}", ARC, "", "grade_pct"),
    ("{type: straight, length_m: 500}", ARC, "length_m: abc\n", "length_m = 'abc'"),
    ("{type: straight, length_m: 0.1}", "{type: straight, length_m: 0.2}", "", "lap length"),
])
def test_degenerate_authored_tracks_are_refused(tmp_path, first, last, extra, said):
    path = tmp_path / "t.yaml"
    path.write_text(f"name: t\n{extra}segments:\n  - {first}\n  - {last}\n")
    with pytest.raises(TrackError, match=said):
        load_track(str(path), 10.0)


def test_grid_size_is_limited():
    with pytest.raises(TrackError, match="at most 20000 nodes"):
        load_track("le_mans", 1e-6)


# -- the planner's inputs ---------------------------------------------------------------------

@pytest.fixture()
def online(cfg):
    from lap_planner.core.online import OnlinePlanner
    return OnlinePlanner(cfg=cfg, lap_length_m=3000.0, v_max_at=lambda s: 80.0)


def test_battery_below_empty_is_rejected(online, cfg):
    from lap_planner.core.signals import BatteryReading
    budget = cfg.battery.energy_budget_J
    assert "battery energy invalid" in online.on_battery(BatteryReading(1.0, -0.4 * budget,
                                                                         700, 10), 1.0)
    assert online.battery.value is None
    assert online.on_battery(BatteryReading(1.0, -0.01 * budget, 700, 10), 1.0) is None
    assert online.battery.value == 0.0                     # clamped into a plannable state


def test_speed_and_position_faults_do_not_move_the_setpoint_far(online):
    from lap_planner.core.signals import TrackPosition
    assert online.on_position(TrackPosition(0.0, 100.0, 50.0), 0.0) is None
    assert "invalid" in online.on_position(TrackPosition(0.02, 101.0, 1e4), 0.02)
    assert "jumped ahead 1000 m" in online.on_position(TrackPosition(0.04, 1102.0, 50.0), 0.04)
    assert online.position_at(0.04) == pytest.approx(102.0)
    # dead reckoning goes at most input_timeout_s ahead: 0.5 s at 50 m/s = 25 m
    assert online.position_at(3.0) == pytest.approx(125.0)


def test_late_taken_messages_are_judged_by_their_stamps(online):
    """A busy node takes a queued 0.5 s burst of positions 1 km ahead over 1.5 s of ROS
    time: by their stamps the jump never persisted 1 s, so every one is rejected."""
    from lap_planner.core.signals import NodeTemperature, TrackPosition
    online.on_position(TrackPosition(0.0, 100.0, 50.0), 0.0)
    for k in range(26):
        fault = online.on_position(TrackPosition(0.02 * k, 1100.0 + k, 50.0), 0.2 + 0.06 * k)
        assert fault and "rejected" in fault, (k, fault)
    online.on_temperature(NodeTemperature(0.0, "pm", 80.0), 2.0)   # taken 2 s late: stale
    assert "temperature pm" in online.stale_inputs(2.0)
    online.on_temperature(NodeTemperature(9.0, "pm", 80.0), 2.0)   # a clock ahead of ours
    assert online.temperatures["pm"].stamp_s == 2.0


def test_a_wrong_position_does_not_win_by_outlasting_the_input_timeout(online, cfg):
    from lap_planner.core.signals import TrackPosition
    online.on_position(TrackPosition(0.0, 100.0, 50.0), 0.0)
    for k in range(1, 40):                       # 0.78 s: past the 0.5 s input timeout
        t = 0.02 * k
        assert "jumped ahead" in online.on_position(TrackPosition(t, 1100.0 + 50 * t, 50.0), t)
    t = 0.02 * 55                                # 1.1 s: it persisted, the car is there
    assert online.on_position(TrackPosition(t, 1100.0 + 50 * t, 50.0), t) is None
    assert online.position.value[0] == pytest.approx(1155.0)


def test_clock_going_back_rebases_times(online):
    from lap_planner.core.signals import NodeTemperature, TrackPosition
    online.on_position(TrackPosition(30.0, 100.0, 50.0), 30.0)
    online.on_temperature(NodeTemperature(30.0, "pm", math.nan), 30.0)
    assert online.observe_time(30.0) == 0.0
    assert online.observe_time(6.0) == pytest.approx(-24.0)
    assert online.position.age(6.0) == pytest.approx(0.0)        # not 24 s in the future
    faults = online.status(9.0).message                        # 3 s later: the NaN is old
    assert "invalid" not in faults and online.status(6.0).values["faults"].count("|") == 1
    assert "jumped back 24.0 s" in online.status(6.0).message


def test_temperature_node_comes_from_the_topic():
    from sensor_msgs.msg import Temperature
    from lap_planner.ros import convert
    msg = Temperature(temperature=80.0)
    msg.header.frame_id = "their_stack/motor_front/magnet_sensor"
    assert convert.temperature_from_msg(msg, "pm").node == "pm"


# -- logs and the log commands ----------------------------------------------------------------

def write_positions(path, n=3000):
    from rclpy.serialization import serialize_message
    from lap_msgs_py import topics
    from lap_planner.ros import convert
    from lap_planner.core.signals import TrackPosition
    from lap_planner.ros.bag import LogWriter
    w = LogWriter(path, {"test": "1"}, chunk_size=4096)
    for i in range(n):
        msg = convert.track_position_to_msg(TrackPosition(i * 0.02, float(i % 3000), 50.0))
        w.write(topics.TRACK_POSITION, "nav_msgs/msg/Odometry", serialize_message(msg),
                i * 20_000_000)
    w.close()
    return path.read_bytes()


def nth_chunk(data: bytes, n: int) -> int:
    """Byte offset of the n-th chunk record of an MCAP file."""
    import struct
    off, seen = 8, 0
    while True:
        opcode, length = struct.unpack_from("<BQ", data, off)
        if opcode == 0x06:
            seen += 1
            if seen == n:
                return off
        off += 9 + length


def test_damaged_logs_are_named_and_recovered_around(tmp_path):
    from lap_planner.ros.bag import check_log, iter_log, recover
    data = write_positions(tmp_path / "good.mcap")
    assert check_log(tmp_path / "good.mcap", decode=True)
    cases = {"cut": data[:len(data) // 2], "magic": data[:8]}
    flipped = bytearray(data)
    flipped[nth_chunk(data, 5) + 200] ^= 0xFF                  # inside the 5th chunk
    cases["flip"] = bytes(flipped)
    for name, content in cases.items():
        (tmp_path / f"{name}.mcap").write_bytes(content)
        with pytest.raises(ConfigError, match="cut short|damaged"):
            check_log(tmp_path / f"{name}.mcap")
    res = recover(tmp_path / "flip.mcap", tmp_path / "flip.rec.mcap")
    kept = len(list(iter_log(tmp_path / "flip.rec.mcap")))
    assert len(res.damaged) == 1 and 2900 < res.messages == kept < 3000   # one chunk lost
    assert check_log(tmp_path / "flip.rec.mcap", decode=True)


def test_unknown_schema_and_garbage_cdr_are_refused(tmp_path):
    from lap_planner.ros.bag import LogWriter, check_log
    from lap_msgs_py import topics
    w = LogWriter(tmp_path / "garbage.mcap", {})
    w.write(topics.TRACK_POSITION, "nav_msgs/msg/Odometry", b"\x00\x01\x00\x00garbage", 1)
    w.close()
    with pytest.raises(ConfigError, match="does not decode as nav_msgs/msg/Odometry"):
        check_log(tmp_path / "garbage.mcap", decode=True)
    from mcap.writer import Writer
    with open(tmp_path / "unknown.mcap", "wb") as f:
        out = Writer(f)
        out.start("ros2", "test")
        sid = out.register_schema("no_such_pkg/msg/Nothing", "ros2msg", b"int32 x")
        out.add_message(out.register_channel("/x", "cdr", sid), 1, b"\x00\x01\x00\x00", 1)
        out.finish()
    with pytest.raises(ConfigError, match="no_such_pkg/msg/Nothing"):
        check_log(tmp_path / "unknown.mcap")


def test_log_commands_bad_input_exit_2(tmp_path, capsys):
    data = write_positions(tmp_path / "good.mcap", n=200)
    (tmp_path / "cut.mcap").write_bytes(data[:len(data) // 2])
    for args, said in [
        (["replay", tmp_path / "good.mcap", "--rate", "1e-300"], "--rate 1e-300"),
        (["replay", tmp_path / "cut.mcap"], "cut short"),
        (["replay", tmp_path / "cut.mcap", "--compare"], "cut short"),
        (["recover", tmp_path / "good.mcap", "--out", tmp_path], "existing folder"),
        (["recover", tmp_path / "good.mcap", "--out", tmp_path / "no" / "x.mcap"],
         "existing folder"),
    ]:
        code, _, err = run_cli(args, capsys)
        assert code == 2 and said in one_line(err), (args, err)


def test_numpy_warnings_stay_off_stderr(tmp_path, capsys):
    code, _, err = run_cli(["solve", "--out", tmp_path, "--track", "short", "--ds-m", "40"],
                           capsys)
    assert code == 0 and "Warning" not in err and "Traceback" not in err
    assert np.geterr()["divide"] == "ignore"


@pytest.mark.parametrize("text,said", [
    ("- {kind: meteor, at_s: 1.0}", "kind = 'meteor'; allowed: nan_temperature"),
    ("- {kind: battery_stale}", "a mapping with kind and at_s"),
    ("- {kind: battery_stale, at_s: .nan}", "at_s = nan; allowed: a finite number"),
    ("- {kind: position_jump, at_s: 1, jump_m: 0}", "jump_m = 0; allowed: a finite number > 0"),
    ("- {kind: solver_failure, at_s: 1, when: now}", "a mapping with kind and at_s"),
    ("{kind: solver_failure}", "a list of at most 1000 faults"),
])
def test_bad_fault_schedules_are_refused(tmp_path, text, said):
    from lap_planner.core.faults import load_faults
    path = tmp_path / "faults.yaml"
    path.write_text(text + "\n")
    with pytest.raises(ConfigError) as err:
        load_faults(str(path))
    assert said in str(err.value) and str(path) in str(err.value)


def test_fault_schedule_reads_back_what_it_wrote(tmp_path):
    import yaml
    from lap_planner.core.faults import Fault, FaultSchedule, dump_faults, load_faults
    schedule = FaultSchedule((Fault("nan_temperature", 12.0), Fault("position_jump", 36.0,
                                                                   duration_s=1.5, jump_m=80)))
    path = tmp_path / "faults.yaml"
    path.write_text(yaml.safe_dump(dump_faults(schedule)))
    back = load_faults(str(path))
    assert back == schedule
    assert back.active("position_jump", 37.0).jump_m == 80.0
    assert back.active("position_jump", 37.5) is None and back.active("battery_stale", 12) is None


def test_a_process_that_stopped_its_pool_mid_job_exits_at_once(tmp_path):
    """``processes.exit_now`` after ``stop_pool`` with a job in flight (the planner's end):
    the process is gone within seconds and so is its worker, whatever CPython's exit would
    have waited on."""
    import subprocess
    import sys
    script = tmp_path / "pool.py"
    script.write_text(
        "import os, time\n"
        "from concurrent.futures import ProcessPoolExecutor\n"
        "from lap_planner.processes import exit_now, start_worker, stop_pool\n"
        "pool = ProcessPoolExecutor(1, initializer=start_worker, initargs=(os.getpid(),))\n"
        "job = pool.submit(time.sleep, 60)\n"
        "time.sleep(1.0)\n"
        "print(*[p.pid for p in pool._processes.values()], flush=True)\n"
        "stop_pool(pool)\n"
        "exit_now(0)\n")
    start = time.monotonic()
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert time.monotonic() - start < 20
    worker = int(proc.stdout.split()[0])
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        try:
            state = open(f"/proc/{worker}/status").read().split("State:")[1].split()[0]
        except OSError:
            break
        if state == "Z":                  # a zombie of a parent that is gone: reaped soon
            break
        time.sleep(0.1)
    else:
        raise AssertionError(f"worker {worker} outlived its pool")

"""Seeded fuzzing of every input the project reads: configs, both track formats, MCAP logs and
node parameters. Each case runs as a real process (the CLI or a node) and must exit 0, 2 or 3,
with one line and no traceback on 2, within 20 s and 1 GB (the peak RSS of that process, from
``wait4``). Hypothesis draws the mutations from a fixed seed, so a failure reproduces.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from conftest import REPO, domain
from lap_planner.core.params import default_config_path

pytestmark = pytest.mark.slow

LIMIT_S, LIMIT_RSS_KB = 20.0, 1 << 20
FUZZ = settings(max_examples=8, deadline=None, database=None,
                suppress_health_check=list(HealthCheck))
SHORT = (REPO / "ros2_ws/src/lap_planner/tracks/short.yaml").read_text()
DEFAULT = default_config_path().read_text()
HOSTILE = ["1e-6", "-1", "0", "1e300", ".nan", "abc", "22:22", "[]", "{}", "null", "~",
           "&a [*a]", "2.5", "yes", "'" + "x" * 3000 + "'", "\u00e9", "1e9"]


def run(cmd, env=None):
    """(exit code, stderr, wall s, peak RSS kB) of one process, killed after LIMIT_S + 10."""
    import threading
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
                            stdin=subprocess.DEVNULL, start_new_session=True)
    timer = threading.Timer(LIMIT_S + 10, os.killpg, (proc.pid, 9))
    timer.start()
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)          # this child's own peak memory
    timer.cancel()
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, err.decode(errors="replace"), time.monotonic() - t0, usage.ru_maxrss


def check(cmd, env=None):
    code, err, wall, rss_kb = run(cmd, env)
    assert code in (0, 2, 3), (cmd[-6:], code, err[-2000:])
    assert "Traceback" not in err, (cmd[-6:], err[-2000:])
    if code == 2:
        assert len(err.strip().splitlines()) == 1, (cmd[-6:], err[-2000:])
    assert wall < LIMIT_S, (cmd[-6:], wall)
    assert rss_kb < LIMIT_RSS_KB, (cmd[-6:], rss_kb)
    return code, err


def cli(*args):
    return [sys.executable, "-m", "lap_planner", *map(str, args)]


def mutate_lines(text: str, data) -> str:
    """Replace the values of a few lines, duplicate or drop a line, or flip bytes."""
    lines = text.splitlines()
    for _ in range(data.draw(st.integers(1, 3))):
        k = data.draw(st.integers(0, len(lines) - 1))
        action = data.draw(st.sampled_from(["value", "value", "dup", "drop", "alias"]))
        if action == "value" and ":" in lines[k]:
            key = lines[k].split(":", 1)[0]
            lines[k] = f"{key}: {data.draw(st.sampled_from(HOSTILE))}"
        elif action == "dup":
            lines.insert(k, lines[k])
        elif action == "drop":
            del lines[k]
        elif action == "alias":
            lines.insert(0, "x: &x [" + ", ".join(["*y"] * 3) + "]")
    return "\n".join(lines) + "\n"


@seed(20261215)
@FUZZ
@given(st.data())
def test_fuzz_config_files(tmp_path_factory, data):
    tmp = tmp_path_factory.mktemp("cfg")
    text = mutate_lines(DEFAULT, data)
    path = tmp / "c.yaml"
    path.write_bytes(text.encode("utf-8", errors="replace"))
    check(cli("solve", "--out", tmp / "o", "--config", path, "--track", "short", "--ds-m", "40"))


@seed(20261216)
@FUZZ
@given(st.data())
def test_fuzz_authored_tracks(tmp_path_factory, data):
    tmp = tmp_path_factory.mktemp("trk")
    path = tmp / "t.yaml"
    if data.draw(st.booleans()):
        path.write_text(mutate_lines(SHORT, data))
    else:                                     # numbers of a segment replaced
        text = SHORT.replace("radius_m: 30", "radius_m: " + data.draw(st.sampled_from(HOSTILE)))
        path.write_text(text.replace("length_m: 700", "length_m: "
                                     + data.draw(st.sampled_from(HOSTILE))))
    check(cli("solve", "--out", tmp / "o", "--track", path, "--ds-m", "40"))


@seed(20261217)
@FUZZ
@given(st.data())
def test_fuzz_centrelines(tmp_path_factory, data):
    import math
    tmp = tmp_path_factory.mktemp("csv")
    n = data.draw(st.integers(0, 400))
    radius = data.draw(st.sampled_from([0.05, 300.0, 600.0, 1e7, 1e300]))
    sweep = data.draw(st.sampled_from([2 * math.pi, 1.5 * math.pi]))
    rows = ["# x_m,y_m,elev_m"]
    for i in range(n):
        a = sweep * i / max(n, 1)
        rows.append(f"{radius * math.cos(a):.6g},{radius * math.sin(a):.6g},0")
    for _ in range(data.draw(st.integers(0, 3))):          # damage a few rows
        if len(rows) > 1:
            k = data.draw(st.integers(1, len(rows) - 1))
            rows[k] = data.draw(st.sampled_from(["1,2", "a,b,c", rows[1], "", "1e400,0,0",
                                                 "0,0,1e9", "x" * 1000]))
    path = tmp / "t.csv"
    path.write_text("\n".join(rows) + "\n")
    check(cli("solve", "--out", tmp / "o", "--track", path, "--ds-m", "40"))


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    from test_hardening import write_positions
    path = tmp_path_factory.mktemp("log") / "good.mcap"
    write_positions(path, n=2000)
    return path


@seed(20261218)
@settings(FUZZ, max_examples=10)
@given(st.data())
def test_fuzz_logs(tmp_path_factory, small_log, data):
    good = small_log.read_bytes()
    tmp = tmp_path_factory.mktemp("mcap")
    content = bytearray(good)
    kind = data.draw(st.sampled_from(["flip", "flip", "cut", "zero", "magic"]))
    if kind == "flip":
        for _ in range(data.draw(st.integers(1, 4))):
            content[data.draw(st.integers(8, len(content) - 1))] ^= data.draw(st.integers(1, 255))
    elif kind == "cut":
        content = content[:data.draw(st.integers(0, len(content)))]
    elif kind == "zero":
        k = data.draw(st.integers(8, len(content) - 64))
        content[k:k + 64] = bytes(64)
    else:
        content = content[:8]
    path = tmp / "x.mcap"
    path.write_bytes(bytes(content))
    check(cli("recover", path, "--out", tmp / "r.mcap"))
    code, _ = check(cli("replay", path, "--compare", "--track", "short"))
    assert code == 2                       # a log of positions only: nothing to compare


NODE_CASES = [
    ("planner", ["-p", "track.name:=/nonexistent.csv"]),
    ("planner", ["--params-file", "/nonexistent.yaml"]),
    ("planner", ["--params-file", str(default_config_path()), "-p", "motor.count:=2.5"]),
    ("planner", ["-p", "planner.ds_m:=1e-6"]),
    ("simulator", ["-p", "use_sim_time:=maybe"]),
    ("simulator", ["--params-file", str(default_config_path()), "-p", "vehicle.mass_kg:=abc"]),
    ("simulator", ["-p", "simulator.step_s:=[1, 2]"]),
    ("simulator", ["-p", "wait_for_plan_s:=-5.0"]),
    ("simulator", ["-p", "min_subscribers:=-1"]),
    ("planner", ["-p", "wait_for_subscribers_s:=1e9"]),
    ("planner", ["-p", "planner.derate_lookahead_s:=-0.1"]),
    ("recorder", ["-p", "output:=/tmp/x.mcap", "-p", "flush_period_s:=-1.0"]),
    ("recorder", ["-p", "output:=/tmp/x.mcap", "-p", "topics:=[/nope]"]),
    ("recorder", ["-p", "output:=/tmp/x.mcap", "-p", "live_port:=70000"]),
    ("replayer", ["-p", "log:=/dev/zero"]),
    ("replayer", ["-p", "log:=/etc/hostname", "-p", "rate:=abc"]),
]


@pytest.mark.ros
@pytest.mark.parametrize("node,args", NODE_CASES)
def test_fuzz_node_parameters(tmp_path, node, args):
    from lap_planner.ros.race import ros_environment
    env = ros_environment(domain(30), tmp_path)
    code, _ = check([sys.executable, "-m", f"lap_planner.ros.{node}", "--ros-args", *args], env)
    assert code == 2


@pytest.mark.ros
def test_fuzz_node_parameters_with_a_bad_params_file(tmp_path):
    from lap_planner.ros.race import ros_environment
    env = ros_environment(domain(31), tmp_path)
    not_a_number = re.sub(r"ds_m: [0-9.]+", "ds_m: abc", DEFAULT, count=1)
    for content in (b"\xff\xfe\x00", b"a: [", not_a_number.encode(), DEFAULT.encode() * 2):
        (tmp_path / "p.yaml").write_bytes(content)
        code, _ = check([sys.executable, "-m", "lap_planner.ros.planner", "--ros-args",
                         "--params-file", str(tmp_path / "p.yaml")], env)
        assert code == 2


@pytest.mark.ros
@seed(20261219)
@settings(FUZZ, max_examples=300)
@given(st.data())
def test_fuzz_node_parameter_values(data):
    """Any ``-p key:=text`` for any config key reads as the nodes read it and is either a
    valid configuration or one ConfigError (in-process: the nodes' own code path)."""
    from lap_planner.core.errors import ConfigError
    from lap_planner.core.params import Config, iter_fields, with_overrides
    from lap_planner.ros.common import _CommandLine
    key = data.draw(st.sampled_from([name for name, _ in iter_fields()]))
    text = data.draw(st.one_of(st.sampled_from(HOSTILE), st.text(max_size=30)))
    try:
        value = _CommandLine(["--ros-args", "-p", f"{key}:={text}"]).overrides[key]
        with_overrides(Config(), {key: value}, source=f"-p {key}")
    except ConfigError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 1000

"""MCAP logs (ros.bag): the strict readers accept our files, a killed writer's file is
recovered with everything flushed, metadata is kept, bad files are clear errors."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from conftest import run_cli
from lap_planner.ros import convert
from lap_planner.core.signals import NodeTemperature, TrackPosition
from lap_planner.ros.bag import LogWriter, iter_log, log_metadata, recover
from lap_planner.ros.log_analysis import LogAnalysis, Replan, online_metrics


def _messages(n):
    for i in range(n):
        t = i * 0.02
        yield ("/vehicle/track_position", "nav_msgs/msg/Odometry",
               serialize_message(convert.track_position_to_msg(
                   TrackPosition(t, 10.0 * i, 50.0))), t)
        if i % 5 == 0:
            yield ("/vehicle/motor/temperature/pm", "sensor_msgs/msg/Temperature",
                   serialize_message(convert.temperature_to_msg(NodeTemperature(t, "pm", 60 + i))),
                   t)


def write_log(path, n=500, close=True, flush_period_s=1.0):
    w = LogWriter(path, {"config": "{}", "laps": "1"}, flush_period_s=flush_period_s)
    for topic, type_name, data, t in _messages(n):
        w.write(topic, type_name, data, int(t * 1e9))
    if close:
        w.close()
    return w


def test_finished_log_reads_in_rosbags_and_mcap_ros2(tmp_path):
    path = tmp_path / "a.mcap"
    write_log(path)
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary.statistics.message_count == 600
        xs = [m.pose.pose.position.x for _, ch, _, m in reader.iter_decoded_messages(
            topics=["/vehicle/track_position"])]
    assert xs == [10.0 * i for i in range(500)]
    from rosbags.highlevel import AnyReader
    with AnyReader([path]) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
        temps = [r.deserialize(raw, c.msgtype).temperature
                 for c, _, raw in r.messages(connections=[c for c in r.connections
                                                          if c.topic.endswith("pm")])]
    assert counts == {"/vehicle/track_position": 500, "/vehicle/motor/temperature/pm": 100}
    assert temps == [60.0 + i for i in range(0, 500, 5)]
    meta = log_metadata(path)
    assert meta["laps"] == "1" and "git_revision" in meta and "package_version" in meta


def test_killed_writer_loses_at_most_the_last_flush_period(tmp_path):
    path = tmp_path / "killed.mcap"
    w = write_log(path, n=300, close=False, flush_period_s=0.05)
    time.sleep(0.06)
    w.flush()                                   # what the writer's timer does
    w.write("/vehicle/track_position", "nav_msgs/msg/Odometry",
            serialize_message(convert.track_position_to_msg(TrackPosition(99, 1, 1))), 99 * 10**9)
    snapshot = tmp_path / "snapshot.mcap"       # the file as SIGKILL would leave it
    shutil.copy(path, snapshot)
    res = recover(snapshot, tmp_path / "fixed.mcap")
    assert not res.complete and res.messages == 360 and res.channels == 2
    assert len(list(iter_log(tmp_path / "fixed.mcap"))) == 360
    assert log_metadata(tmp_path / "fixed.mcap")["laps"] == "1"


def test_truncated_mid_chunk_keeps_the_earlier_chunks(tmp_path):
    path = tmp_path / "a.mcap"
    write_log(path, n=2000, flush_period_s=0.0)  # a chunk per message
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    res = recover(cut, tmp_path / "fixed.mcap")
    kept = list(iter_log(tmp_path / "fixed.mcap"))
    everything = list(iter_log(path))
    assert not res.complete and 600 < len(kept) < len(everything)
    assert kept == everything[:len(kept)]          # a clean prefix, nothing garbled


def test_recover_of_a_finished_file_copies_it(tmp_path):
    path = tmp_path / "a.mcap"
    write_log(path, n=50)
    res = recover(path, tmp_path / "b.mcap")
    assert res.complete and res.messages == 60


def test_recover_cli_errors(tmp_path, capsys):
    code, _, err = run_cli(["recover", tmp_path / "missing.mcap"], capsys)
    assert code == 2 and "missing.mcap: no such file" in err and len(err.splitlines()) == 1
    junk = tmp_path / "junk.mcap"
    junk.write_text("not an mcap file at all")
    code, _, err = run_cli(["recover", junk], capsys)
    assert code == 2 and "not an MCAP file" in err
    good = tmp_path / "a.mcap"
    write_log(good, n=20)
    code, out, _ = run_cli(["recover", good, "--out", tmp_path / "c.mcap"], capsys)
    assert code == 0 and "24 messages" in out


def test_online_metrics_time_the_loop_not_the_start():
    """The benchmark's figures from a log's analysis: setpoints per simulated second, those
    inside the replans' windows, and the end-to-end latency from each /clock instant to its
    setpoint, the first instant (answered once the planner has started) left out."""
    ms = 1_000_000
    stamps = [k * 20 * ms for k in range(51)]                 # 1 s at 50 Hz
    clock = {t: 10 * t for t in stamps}                       # /clock reaching the recorder
    answer = [900 * ms] + [2 * ms] * 49 + [5 * ms]            # the start, then the loop
    setpoints = np.array([(t, 10 * t + d) for t, d in zip(stamps, answer)])
    a = LogAnalysis(replans=[Replan(0.2, 0.5, 0.3), Replan(0.6, 0.6, 0.1)], replan_failures=0,
                    fallbacks=0, derated_setpoints=0, setpoints=setpoints, clock_wall_ns=clock)
    m = online_metrics(a)
    assert m["end_to_end_samples"] == 50
    assert m["end_to_end_latency_s"]["max"] == pytest.approx(0.005)
    assert m["end_to_end_latency_s"]["p50"] == pytest.approx(0.002)
    assert m["setpoint_rate_hz"] == pytest.approx(50.0)
    # the one window with a wait, 0.2 to 0.5 s: setpoints 0.20 .. 0.48 s, 15 of them
    assert m["setpoint_rate_during_replans_hz"] == pytest.approx(15 / 0.3)
    assert m["replans"] == 2 and m["replan_latency_s"]["max"] == pytest.approx(0.3)

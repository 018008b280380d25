"""`lap-planner race --live`: a Foxglove WebSocket client (a real connection, the protocol's
own frames, no mock of the server) receives the plan, setpoints and temperatures while the race
runs, at their rates, decoded from their ros2msg schemas; nothing listens beyond 127.0.0.1."""

from __future__ import annotations

import asyncio
import json
import os
import socket
import struct
import subprocess
import sys
import time

import pytest
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from lap_msgs_py import topics
from lap_planner.core.params import NODE_NAMES
from lap_planner.ros.bag import iter_log
from lap_planner.ros.race import ros_environment
from conftest import LOOPBACK, domain, listening
from test_ros import survivors

pytestmark = pytest.mark.ros
# the SDK's name of the Foxglove WebSocket protocol (earlier servers: foxglove.websocket.v1)
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01                           # binary opcode of a message on a subscription
WANTED = [topics.PLAN, topics.SETPOINT, topics.CLOCK,
          *(topics.temperature_topic(n) for n in NODE_NAMES)]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def follow(url: str, race: subprocess.Popen, seen_listeners: set) -> dict:
    """Connect (retrying until the server is up), subscribe to WANTED, collect every message
    (log time [ns], decoded) until the server closes the connection at the end of the race.
    A client on a busy machine may lag the stream by many seconds (the kernel's socket
    buffers hold it): it reads on after the race process has gone, until the socket ends."""
    import websockets
    deadline = time.monotonic() + 120
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None)
            break
        except OSError:
            assert race.poll() is None and time.monotonic() < deadline, "no live server"
            await asyncio.sleep(0.2)
    got: dict[str, list] = {t: [] for t in WANTED}
    channels, subscribed = {}, {}
    looked = 0.0
    async with ws:
        assert ws.subprotocol in SUBPROTOCOLS
        quiet_since = time.monotonic()
        while True:
            if race.poll() is None and time.monotonic() - looked > 1.0:
                seen_listeners |= listening()
                looked = time.monotonic()
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=0.5)
            except asyncio.TimeoutError:
                if race.poll() is not None and time.monotonic() - quiet_since > 10.0:
                    break                           # the race is over and nothing comes
                continue
            except websockets.ConnectionClosed:     # the recorder stopped: the race is over
                break
            quiet_since = time.monotonic()
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        if ch["topic"] in got and ch["topic"] not in subscribed.values():
                            assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg"
                            schema = Schema(id=ch["id"], name=ch["schemaName"],
                                            encoding="ros2msg", data=ch["schema"].encode())
                            channels[ch["id"]] = (
                                ch["topic"], DecoderFactory().decoder_for("cdr", schema))
                            sub = len(subscribed) + 1
                            subscribed[sub] = ch["topic"]
                            new.append({"id": sub, "channelId": ch["id"]})
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                continue
            if frame[0] != MESSAGE_DATA:
                continue
            sub, stamp = struct.unpack_from("<IQ", frame, 1)
            got[subscribed[sub]].append((stamp, frame[13:]))
    missing = set(WANTED) - set(subscribed.values())
    assert not missing, f"never advertised to the client: {missing}"
    decoders = dict(channels.values())          # decoded after the race: the client keeps up
    return {topic: [(stamp, decoders[topic](data)) for stamp, data in msgs]
            for topic, msgs in got.items()}


def rate_hz(stamps_ns: list[int]) -> float:
    return (len(stamps_ns) - 1) / ((stamps_ns[-1] - stamps_ns[0]) * 1e-9)


@pytest.mark.slow
def test_a_live_race_streams_plan_setpoints_and_temperatures_at_their_rates(tmp_path):
    port = free_port()
    env = ros_environment(domain(21), tmp_path)
    before = listening()
    race = subprocess.Popen(
        [sys.executable, "-m", "lap_planner", "race", "--laps", "1", "--track", "short",
         "--out", str(tmp_path), "--live", "--live-port", str(port)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: set = set()
    try:
        got = asyncio.run(follow(f"ws://127.0.0.1:{port}", race, seen))
        out, _ = race.communicate(timeout=300)
    finally:
        if race.poll() is None:
            race.kill()
    assert race.returncode == 0, out[-3000:]
    assert not survivors(env["ROS_DOMAIN_ID"])
    # nothing this race opened listens anywhere but on the loopback
    opened = seen - before
    assert ("0100007F", port) in opened                        # the live view, on 127.0.0.1
    assert all(address in LOOPBACK for address, _ in opened), opened
    # the streams, decoded, at the rates the nodes publish them (simulated time)
    logged = {}
    for m in iter_log(tmp_path / "race.mcap"):
        logged.setdefault(m.topic, []).append(m.log_time_ns)
    setpoints = [s for s, _ in got[topics.SETPOINT]]
    assert len(setpoints) > 500 and abs(rate_hz(setpoints) / 50.0 - 1) < 0.10
    for n in NODE_NAMES:
        temps = got[topics.temperature_topic(n)]
        assert abs(rate_hz([s for s, _ in temps]) / 10.0 - 1) < 0.10
        assert all(-50 < m.temperature < 400 for _, m in temps)
    # every plan the log holds from the client's first message (of any topic: a plan may
    # come before the first setpoint) to its last (the server drops what is still queued for
    # a client when it stops), each a recorded one, and decoded as a plan
    stamps = [s for msgs in got.values() for s, _ in msgs]
    start, end = min(stamps), max(stamps)
    plans = [s for s in logged[topics.PLAN] if start <= s <= end]
    received = [s for s, _ in got[topics.PLAN]]
    assert set(received) <= set(logged[topics.PLAN])
    assert plans and len(received) >= 0.9 * len(plans)
    _, plan = got[topics.PLAN][-1]
    assert len(plan.points) > 10 and plan.joint_names
    # the live messages are the recorded ones: same log times
    assert set(setpoints) <= set(logged[topics.SETPOINT])
    # and the layout's panels render from the recorded file (the README's picture)
    from conftest import REPO
    png = tmp_path / "view.png"
    subprocess.run([sys.executable, str(REPO / "scripts" / "render_layout.py"),
                    str(tmp_path / "race.mcap"), str(REPO / "docs" / "foxglove_layout.json"),
                    str(png)], check=True, timeout=300, capture_output=True)
    assert os.path.getsize(png) > 10_000


def _paths(node):
    """Every message path of a Foxglove layout (``value`` of a series or an x axis, ``path``
    of a gauge)."""
    if isinstance(node, dict):
        for key, value in node.items():
            if key in ("value", "path") and isinstance(value, str) and value.startswith("/"):
                yield value
            else:
                yield from _paths(value)
    elif isinstance(node, list):
        for item in node:
            yield from _paths(item)


def test_the_foxglove_layout_reads_fields_our_messages_have():
    """docs/foxglove_layout.json opens the live stream and race.mcap alike (same topics, same
    schemas): each path names a topic of ours, fields its type has and indices it fills."""
    from conftest import REPO
    from lap_msgs_py import schema
    from lap_planner.ros.convert import PLAN_FIELDS, SETPOINT_JOINTS
    layout = json.loads((REPO / "docs" / "foxglove_layout.json").read_text())
    sizes = {(topics.PLAN, "positions"): len(PLAN_FIELDS),
             **{(topics.SETPOINT, f): len(SETPOINT_JOINTS)
                for f in ("position", "velocity", "effort")}}
    paths = list(_paths(layout["configById"]))
    assert len(paths) >= 12
    for p in paths:
        topic = max((t for t in topics.BY_NAME if p.startswith(t + ".")), key=len, default=None)
        assert topic, f"{p}: no topic of ours"
        cls = schema.message_class(topics.BY_NAME[topic].type)
        for part in p[len(topic) + 1:].split("."):
            name, _, index = part.partition("[")
            fields = cls.get_fields_and_field_types()
            assert name in fields, f"{p}: {cls.__name__} has no field {name}"
            kind = fields[name]
            if index:
                size = sizes.get((topic, name))
                if index != ":]":
                    assert size and int(index[:-1]) < size, f"{p}: index beyond {size}"
                kind = kind.removeprefix("sequence<").removesuffix(">")
            if "/" in kind:
                pkg, msg = kind.split("/")
                cls = schema.message_class(f"{pkg}/msg/{msg}")


def test_a_taken_live_port_is_refused_before_the_race(tmp_path, capsys):
    from lap_planner.cli import main
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["race", "--laps", "1", "--track", "short", "--out", str(tmp_path),
                     "--live", "--live-port", str(port)]) == 2
    err = capsys.readouterr().err
    assert f"--live-port {port}" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "race.mcap").exists()


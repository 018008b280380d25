"""The ``recorder`` node: every lap_planner topic into one MCAP file (see ``ros.bag``).

Parameters: ``output`` (path of the .mcap, required), ``flush_period_s`` (1.0),
``metadata_file`` (a JSON object whose entries go into the metadata record, e.g. the resolved
configuration), ``topics`` (names to record; default: the whole table of
``lap_msgs_py.topics``), ``live_port`` (0: off; a port: the same messages streamed live to
Foxglove from a WebSocket server on 127.0.0.1 at that port, ``ros.live``). Messages are taken
serialized (no decoding) with the QoS of their topic and a deep queue (the plan as transient
local, so a recorder started late still gets it). Log time is the node's ROS time (simulated
under use_sim_time), publish time the wall-clock time of reception. SIGINT/SIGTERM finish the
file; SIGKILL leaves at most the last flush period to ``lap-planner recover``.
"""

from __future__ import annotations

import json
import time

from rclpy.clock import Clock
from rclpy.node import Node

from lap_msgs_py import schema, topics
from lap_planner.core.errors import ConfigError
from lap_planner.core.inputs import read_text, show
from lap_planner.ros import common
from lap_planner.ros.bag import LogWriter
from lap_planner.ros.live import LIVE_HOST, LiveView


RECORD_DEPTH = 1000      # a recorder must not drop what arrives while it is busy a moment


MAX_METADATA_BYTES = 1 << 20


def read_metadata(path: str) -> dict[str, str]:
    """The metadata file: a JSON object of at most 1 MiB, its values as strings."""
    text = read_text(path, MAX_METADATA_BYTES, "metadata file", ConfigError)
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise ConfigError(f"parameter metadata_file: {path} is not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"parameter metadata_file: {path} holds a JSON "
                          f"{type(data).__name__}; allowed: a JSON object of names to values")
    return {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in data.items()}


class RecorderNode(Node):
    def __init__(self):
        super().__init__("recorder")
        output = common.node_parameter(self, "output", "", "the path of the .mcap file to "
                                       "write (required)", lambda v: bool(v.strip()))
        period = common.node_parameter(self, "flush_period_s", 1.0, "a number of seconds in "
                                       "(0, 60]", lambda v: 0 < v <= 60)
        meta_file = common.node_parameter(self, "metadata_file", "", "a path (or empty)")
        names = common.node_parameter(
            self, "topics", [t.name for t in topics.TOPICS],
            "a list of topics of " + ", ".join(topics.BY_NAME),
            lambda v: bool(v) and all(n in topics.BY_NAME for n in v))
        live_port = common.node_parameter(self, "live_port", 0, "a port from 1 to 65535, or 0 "
                                          "(no live view)", lambda v: 0 <= v <= 65535)
        metadata = read_metadata(meta_file) if meta_file else {}
        self.live = LiveView(live_port, [(n, topics.BY_NAME[n].type) for n in names]
                             ) if live_port else None
        try:
            self.writer = LogWriter(output, metadata, flush_period_s=period)
        except OSError as exc:
            raise ConfigError(f"parameter output = {show(output)}: cannot write "
                              f"({exc.strerror or exc}); allowed: a writable file path") from None
        for name in names:
            t = topics.BY_NAME[name]
            self.create_subscription(schema.message_class(t.type), t.name,
                                     self._callback(t.name, t.type),
                                     topics.with_depth(t.qos, RECORD_DEPTH), raw=True)
        self.create_timer(min(0.5, period / 2), self.writer.flush, clock=Clock())   # wall time
        self.get_logger().info(f"recording {len(names)} topics to {output}" + (
            f"; live view on ws://{LIVE_HOST}:{self.live.port}" if self.live else ""))

    def _callback(self, topic: str, type_name: str):
        clock = topic == topics.CLOCK

        def record(data: bytes) -> None:
            now = self.get_clock().now().nanoseconds
            self.writer.write(topic, type_name, data, log_time_ns=now,
                              publish_time_ns=time.time_ns())
            if self.live is not None:
                self.live.write(topic, data, now)
                if clock:
                    self.live.time(now)
        return record

    def destroy_node(self) -> None:
        """Finish the file (summary and footer), then go."""
        self.writer.close()
        if self.live is not None:
            self.live.close()
        self.get_logger().info(f"{self.writer.count} messages in {self.writer.path}")
        super().destroy_node()


def main(args=None) -> None:
    stopper, node = common.create(RecorderNode, "recorder", args)
    common.run(node, stopper)


if __name__ == "__main__":
    main()

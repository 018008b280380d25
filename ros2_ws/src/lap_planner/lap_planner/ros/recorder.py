"""The ``recorder`` node: every lap_planner topic into one MCAP file (see ``ros.bag``).

Parameters: ``output`` (path of the .mcap, required), ``flush_period_s`` (1.0),
``metadata_file`` (a JSON object whose entries go into the metadata record, e.g. the resolved
configuration), ``topics`` (names to record; default: the whole table of
``lap_msgs_py.topics``). Messages are taken serialized (no decoding) with the QoS of their
topic and a deep queue (the plan as transient local, so a recorder started late still gets
it). Log time is the node's ROS time (simulated under use_sim_time), publish time the
wall-clock time of reception. SIGINT/SIGTERM finish the file; SIGKILL leaves at most the
last flush period to ``lap-planner recover``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from rclpy.clock import Clock
from rclpy.node import Node
from rclpy.qos import QoSProfile

from lap_msgs_py import schema, topics
from lap_planner.ros import common
from lap_planner.ros.bag import LogWriter


RECORD_DEPTH = 1000      # a recorder must not drop what arrives while it is busy a moment


def recording_qos(qos: QoSProfile) -> QoSProfile:
    """The topic's QoS with a deep reader queue (same reliability and durability)."""
    return QoSProfile(history=qos.history, depth=max(qos.depth, RECORD_DEPTH),
                      reliability=qos.reliability, durability=qos.durability)


class RecorderNode(Node):
    def __init__(self):
        super().__init__("recorder")
        output = self.declare_parameter("output", "").value
        period = float(self.declare_parameter("flush_period_s", 1.0).value)
        meta_file = self.declare_parameter("metadata_file", "").value
        names = list(self.declare_parameter("topics", [t.name for t in topics.TOPICS]).value)
        if not output:
            raise ValueError("parameter output (path of the .mcap file) is required")
        unknown = [n for n in names if n not in topics.BY_NAME]
        if unknown:
            raise ValueError(f"parameter topics: unknown {unknown}; allowed: "
                             + ", ".join(topics.BY_NAME))
        metadata = {}
        if meta_file:
            metadata = {k: str(v) for k, v in json.loads(Path(meta_file).read_text()).items()}
        self.writer = LogWriter(output, metadata, flush_period_s=period)
        for name in names:
            t = topics.BY_NAME[name]
            self.create_subscription(schema.message_class(t.type), t.name,
                                     self._callback(t.name, t.type), recording_qos(t.qos),
                                     raw=True)
        self.create_timer(min(0.5, period / 2), self.writer.flush, clock=Clock())   # wall time
        self.get_logger().info(f"recording {len(names)} topics to {output}")

    def _callback(self, topic: str, type_name: str):
        def record(data: bytes) -> None:
            self.writer.write(topic, type_name, data,
                              log_time_ns=self.get_clock().now().nanoseconds,
                              publish_time_ns=time.time_ns())
        return record

    def destroy_node(self) -> None:
        """Finish the file (summary and footer), then go."""
        self.writer.close()
        self.get_logger().info(f"{self.writer.count} messages in {self.writer.path}")
        super().destroy_node()


def main(args=None) -> None:
    stopper, node = common.create(RecorderNode, "recorder", args)
    common.run(node, stopper)


if __name__ == "__main__":
    main()

"""The ``replayer`` node: publishes a recorded MCAP log back with its original timing.

Parameters: ``log`` (path, required), ``rate`` (1.0: the log's own pace in its log time;
2.0 twice as fast), ``topics`` (default: every recorded topic; /clock is among them, so
nodes with use_sim_time follow the log's clock), ``wait_for_subscribers_s`` (0: start at
once; otherwise wait up to this long until every topic has a subscriber). Messages are
published as recorded (serialized bytes) with the QoS of their topic. Exits when done.
"""

from __future__ import annotations

import time

from rclpy.node import Node

from lap_msgs_py import schema, topics
from lap_planner.ros import common
from lap_planner.ros.bag import MAX_RATE, MAX_WAIT_S, MIN_RATE, check_log, iter_log


class ReplayerNode(Node):
    def __init__(self):
        super().__init__("replayer")
        self.log = common.node_parameter(self, "log", "", "the path of an .mcap log "
                                         "(required)", lambda v: bool(v.strip()))
        self.rate = common.node_parameter(self, "rate", 1.0, f"a number in [{MIN_RATE:g}, "
                                          f"{MAX_RATE:g}]", lambda v: MIN_RATE <= v <= MAX_RATE)
        wanted = common.node_parameter(self, "topics", [""], "a list of topic names")
        self.wait_s = common.node_parameter(self, "wait_for_subscribers_s", 0.0,
                                            f"a number of seconds in [0, {MAX_WAIT_S:g}]",
                                            lambda v: 0 <= v <= MAX_WAIT_S)
        self.messages = [m for m in iter_log(check_log(self.log, decode=True))
                         if (wanted == [""] or m.topic in wanted)]
        self.publishers_ = {}
        for m in self.messages:
            if m.topic not in self.publishers_:
                qos = topics.BY_NAME[m.topic].qos if m.topic in topics.BY_NAME else topics.STREAM
                self.publishers_[m.topic] = self.create_publisher(
                    schema.message_class(m.type_name), m.topic, topics.publisher_qos(qos))
        self.get_logger().info(f"replaying {len(self.messages)} messages on "
                               f"{len(self.publishers_)} topics at rate {self.rate:g}")

    def wait_for_subscribers(self, stop) -> None:
        deadline = time.monotonic() + self.wait_s
        while (not stop() and time.monotonic() < deadline
               and any(p.get_subscription_count() == 0 for p in self.publishers_.values())):
            time.sleep(0.05)

    def run(self, stop) -> int:
        if not self.messages:
            return 0
        t0_log = self.messages[0].log_time_ns
        wall0 = time.monotonic()
        sent = 0
        for m in self.messages:
            if stop():
                break
            ahead = wall0 + (m.log_time_ns - t0_log) * 1e-9 / self.rate - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
            self.publishers_[m.topic].publish(m.data)
            sent += 1
        return sent


def main(args=None) -> None:
    stopper, node = common.create(ReplayerNode, "replayer", args)
    try:
        node.wait_for_subscribers(lambda: stopper.stop)
        sent = node.run(lambda: stopper.stop)
        node.get_logger().info(f"replayed {sent} messages")
        time.sleep(0.2)                 # let reliable deliveries finish
    finally:
        node.destroy_node()
        common.shutdown()


if __name__ == "__main__":
    main()

"""What every node shares: the configuration from ROS parameters, and a clean stop.

Every leaf of ``core.params.Config`` is a ROS parameter with its dotted name
(``vehicle.mass_kg``, ``planner.setpoint_rate_hz``, ...), declared with the dataclass default,
so ``--ros-args --params-file config/default.yaml`` (the offline config file) sets them all.
A ``null`` in the YAML arrives as the string "null" (rcl has no null) and means None.
"""

from __future__ import annotations

import signal
import sys

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from lap_planner.core.errors import ConfigError
from lap_planner.core.params import Config, from_mapping, iter_fields

_NONE = ("null", "~", "none", "")


def _param_default(value):
    if value is None:
        return "null"
    if isinstance(value, tuple):
        return [float(v) for v in value]
    return value


def declare_config(node: Node) -> None:
    """Declare every configuration field as a parameter (dynamically typed: the YAML may say
    ``2`` where the field is a float, or ``null`` where it is optional)."""
    defaults = Config()
    for name, f in iter_fields():
        value = defaults
        for key in name.split("."):
            value = getattr(value, key)
        node.declare_parameter(name, _param_default(value),
                               ParameterDescriptor(description=f.metadata.get("doc", ""),
                                                   dynamic_typing=True))


def config_from_parameters(node: Node) -> Config:
    """The validated Config from the node's parameters (raises ConfigError)."""
    data: dict = {}
    for name, f in iter_fields():
        value = node.get_parameter(name).value
        optional = "None" in str(f.type)
        if optional and isinstance(value, str) and value.strip().lower() in _NONE:
            value = None
        elif not isinstance(value, (str, bool, int, float)) and value is not None:
            value = list(value)                 # array.array / sequences
        target = data
        *parents, leaf = name.split(".")
        for key in parents:
            target = target.setdefault(key, {})
        target[leaf] = value
    return from_mapping(Config, data, f"ROS parameters of {node.get_fully_qualified_name()}")


class Stopper:
    """SIGINT/SIGTERM set ``stop`` (nodes finish their work, e.g. close the log, then exit)."""

    def __init__(self):
        self.stop = False
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum, frame):
        self.stop = True


def init(args=None) -> Stopper:
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    return Stopper()


def spin_until_stopped(node: Node, stopper: Stopper, executor=None, done=lambda: False) -> None:
    """Spin until a signal arrives or ``done()`` is true."""
    executor = executor or rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stopper.stop and not done() and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
    except ExternalShutdownException:
        pass
    finally:
        executor.remove_node(node)


def create(node_class, name: str, args=None):
    """rclpy up, then the node; a bad parameter or file exits 2 with one line, as the CLI.
    Returns (stopper, node)."""
    stopper = init(args)
    try:
        return stopper, node_class()
    except (ConfigError, ValueError, OSError) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        shutdown()
        sys.exit(2)


def run(node: Node, stopper: Stopper) -> None:
    """Spin until SIGINT/SIGTERM, then destroy the node and shut rclpy down."""
    try:
        spin_until_stopped(node, stopper)
    finally:
        node.destroy_node()
        shutdown()


def shutdown() -> None:
    if rclpy.ok():
        rclpy.shutdown()

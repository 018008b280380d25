"""What every node shares: the configuration from ROS parameters, start-up checks, a clean stop.

Every leaf of ``core.params.Config`` is a ROS parameter with its dotted name
(``vehicle.mass_kg``, ``planner.setpoint_rate_hz``, ...), declared with the dataclass default,
so ``--ros-args --params-file config/default.yaml`` (the offline config file) sets them all.
A ``null`` in the YAML arrives as the string "null" (rcl has no null) and means None.

A ``-p name:=value`` on the command line wins over a ``--params-file`` (rcl lets the file
win, silently; we apply and validate the ``-p`` values on top, like every other value). Every
params file is read with the project's own YAML reading first (``core.inputs``), so a missing,
oversized or malformed file is one line naming it. Any bad start-up input makes the node exit
2 with one line on stderr, as the CLI does.
"""

from __future__ import annotations

import signal
import sys
import time

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from lap_planner.core.errors import ConfigError, LapPlannerError, one_line, quiet_numerics
from lap_planner.core.inputs import MAX_CONFIG_BYTES, load_yaml, load_yaml_file, show
from lap_planner.core.params import Config, from_mapping, iter_fields, iter_values

try:
    from rclpy._rclpy_pybind11 import RCLError
except ImportError:                          # another rclpy layout: its errors are RuntimeErrors
    RCLError = RuntimeError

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
    for (name, f), (_, value) in zip(iter_fields(), iter_values(Config())):
        _declare(node, name, _param_default(value),
                 ParameterDescriptor(description=f.metadata.get("doc", ""), dynamic_typing=True))


def _declare(node: Node, name: str, default, descriptor: ParameterDescriptor):
    """``declare_parameter`` with rclpy's own errors (a value of a type no parameter can hold,
    an override rcl refuses) as the project's ConfigError naming the parameter."""
    try:
        return node.declare_parameter(name, default, descriptor).value
    except (ParameterException, TypeError, ValueError) as exc:
        raise ConfigError(f"parameter {name}: {one_line(exc, 200)}") from None


def config_from_parameters(node: Node) -> Config:
    """The validated Config from the node's parameters, with the command line's ``-p``
    values on top (raises ConfigError)."""
    data: dict = {}
    for name, f in iter_fields():
        value = node.get_parameter(name).value
        if name in _COMMAND_LINE.overrides:
            value = _COMMAND_LINE.overrides[name]
        optional = "None" in str(f.type)
        if optional and isinstance(value, str) and value.strip().lower() in _NONE:
            value = None
        elif value is None and f.metadata.get("empty"):
            value = []                          # a params file's [] leaves a parameter unset
        elif not isinstance(value, (str, bool, int, float)) and value is not None:
            value = list(value)                 # array.array / sequences
        target = data
        *parents, leaf = name.split(".")
        for key in parents:
            target = target.setdefault(key, {})
        target[leaf] = value
    return from_mapping(Config, data, f"ROS parameters of {node.get_fully_qualified_name()}")


def node_parameter(node: Node, name: str, default, allowed: str, ok=lambda v: True):
    """Declare one of a node's own parameters (not part of Config) and check it: the type of
    ``default`` (an int is a float's value too) and ``ok(value)``; ConfigError otherwise."""
    value = _declare(node, name, default, ParameterDescriptor(dynamic_typing=True))
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if isinstance(default, list):
        good = isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value)
        value = list(value) if good else value
    else:
        good = type(value) is type(default)
    if not good or not ok(value):
        raise ConfigError(f"parameter {name} = {show(value)}; allowed: {allowed}")
    return value


class SubscriberGate:
    """A node's parameters ``min_subscribers`` (0) and ``wait_for_subscribers_s`` (30): hold
    something back until each of some publishers has that many matched subscriptions (e.g. the
    planner and the recorder), at most that long after the node started (wall time); then go
    on with a warning. Discovery is not instantaneous, and what is published before a reader
    has matched is lost to it."""

    def __init__(self, node: Node):
        self.need = node_parameter(node, "min_subscribers", 0, "an integer in [0, 100]",
                                   lambda v: 0 <= v <= 100)
        self.wait_s = node_parameter(node, "wait_for_subscribers_s", 30.0,
                                     "a number of seconds in [0, 3600]", lambda v: 0 <= v <= 3600)
        self.logger = node.get_logger()
        self.started = time.monotonic()
        self.is_open = self.need == 0

    def open(self, publishers) -> bool:
        """True once every publisher has ``min_subscribers`` subscriptions, or time is up."""
        if self.is_open:
            return True
        counts = {p.topic_name: p.get_subscription_count() for p in publishers}
        if all(n >= self.need for n in counts.values()):
            self.is_open = True
            waited = time.monotonic() - self.started
            if waited > 0.5:
                self.logger.info(f"{self.need} subscribers each after {waited:.1f} s")
        elif time.monotonic() - self.started >= self.wait_s:
            short = ", ".join(f"{t} {n}" for t, n in counts.items() if n < self.need)
            self.logger.warning(f"after {self.wait_s:g} s fewer than {self.need} subscribers "
                                f"({short}): going on")
            self.is_open = True
        return self.is_open


# parameters rclpy itself owns and handles while running
_LIVE_PARAMETERS = ("use_sim_time",)


def reject_live_edits(node: Node) -> None:
    """Refuse ``ros2 param set`` on a running node with the reason (every parameter is read
    once, at start-up, into a validated Config: a live edit would otherwise be accepted and
    silently ignored), except the node's own switches: ``node.live_switches`` maps a boolean
    parameter to what to do with its new value. Call after the node declared its
    parameters."""
    switches = getattr(node, "live_switches", {})

    def check(params):
        for p in params:
            if p.name in switches and not isinstance(p.value, bool):
                return SetParametersResult(successful=False,
                                           reason=f"{p.name}: allowed: true or false")
        edited = [p.name for p in params
                  if p.name not in _LIVE_PARAMETERS and p.name not in switches]
        if not edited:
            for p in params:
                if p.name in switches:
                    switches[p.name](p.value)
            return SetParametersResult(successful=True)
        return SetParametersResult(
            successful=False,
            reason=f"{', '.join(edited)}: read at start-up only; restart the node with "
                   f"-p {edited[0]}:=VALUE (or a --params-file)")
    node.add_on_set_parameters_callback(check)


class _CommandLine:
    """What ``--ros-args`` of this process says: params files and ``-p`` values."""

    def __init__(self, argv=()):
        self.params_files: list[str] = []
        self.overrides: dict = {}
        ros, i = False, 0
        argv = list(argv)
        while i < len(argv):
            arg = argv[i]
            if arg == "--ros-args":
                ros = True
            elif arg == "--":
                ros = False
            elif ros and arg == "--params-file" and i + 1 < len(argv):
                self.params_files.append(argv[i + 1])
                i += 1
            elif ros and arg in ("-p", "--param") and i + 1 < len(argv):
                rule = argv[i + 1]
                i += 1
                name, sep, text = rule.partition(":=")
                if not sep:
                    raise ConfigError(f"-p {show(rule)[1:-1]}: allowed: -p name:=value")
                name = name.rsplit(":", 1)[-1]            # a node-name prefix: node:name
                self.overrides[name] = load_yaml(text, f"-p {name}:={show(text)[1:-1]}",
                                                 ConfigError)
            i += 1

    def check_params_files(self) -> None:
        """Each params file readable and valid YAML (rcl would fail with a traceback)."""
        for path in self.params_files:
            data = load_yaml_file(path, MAX_CONFIG_BYTES, "params file", ConfigError)
            if not isinstance(data, dict):
                raise ConfigError(f"{path}: a params file must be a mapping "
                                  "(/**: {ros__parameters: {...}})")


_COMMAND_LINE = _CommandLine()


class Stopper:
    """SIGINT/SIGTERM set ``stop`` (nodes finish their work, e.g. close the log, then exit)."""

    def __init__(self):
        self.stop = False
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum, frame):
        self.stop = True


def init(args=None) -> Stopper:
    global _COMMAND_LINE
    _COMMAND_LINE = _CommandLine(sys.argv if args is None else args)
    _COMMAND_LINE.check_params_files()
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as exc:                     # rcl's own reading of --ros-args
        raise ConfigError(f"--ros-args: {one_line(exc, 300)}") from None
    return Stopper()


def new_executor():
    """The executor every node spins on: rclpy's events executor (in C++, backported to Jazzy
    in rclpy 7.1.4), which takes a message at a fraction of the Python executor's cost (a
    lockstep lap at 5x: 46 s of wall time instead of 54-69 s; README, "Online
    benchmark"). An older rclpy has only the Python one."""
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        return rclpy.executors.SingleThreadedExecutor()
    return EventsExecutor()


def spin_until_stopped(node: Node, stopper: Stopper, done=lambda: False) -> None:
    """Spin until a signal arrives or ``done()`` is true. A callback that raises (a message
    the node, or rclpy itself, cannot take: a /clock before 1970 makes rclpy's time source
    raise) does not stop the node: it is logged and handed to ``node.callback_failed(exc)``
    where the node has one (the planner reports it on /diagnostics)."""
    executor = new_executor()
    executor.add_node(node)
    try:
        while not stopper.stop and not done() and rclpy.ok():
            try:
                executor.spin_once(timeout_sec=0.05)
            except ExternalShutdownException:
                break
            except Exception as exc:
                node.get_logger().error(f"callback failed: {one_line(exc, 300)}",
                                        throttle_duration_sec=1.0)
                report = getattr(node, "callback_failed", None)
                if report is not None:
                    report(exc)
    finally:
        executor.remove_node(node)




def create(node_class, name: str, args=None):
    """rclpy up, then the node; a bad parameter or file exits 2 with one line, as the CLI.
    Returns (stopper, node)."""
    quiet_numerics()
    try:
        stopper = init(args)
        try:
            node = node_class()
        except ParameterException as exc:     # rclpy's own parameters (use_sim_time:=maybe)
            raise ConfigError(one_line(exc, 300)) from None
        reject_live_edits(node)
        return stopper, node
    except LapPlannerError as exc:        # bad input (a parameter, a file, a track): exit 2
        print(f"{name}: {one_line(exc)}", file=sys.stderr)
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

"""The live view: what the recorder writes to MCAP, streamed as it arrives to Foxglove over its
WebSocket protocol (``foxglove-sdk``), from a server bound to 127.0.0.1 only.

Every topic is a channel with the same ros2msg schema and the same CDR bytes as in
``race.mcap``, logged at the same (simulated) time, so one Foxglove layout
(``docs/foxglove_layout.json``) shows the live stream and a recorded file alike; the server
also broadcasts the simulated time, so Foxglove's clock follows the race. Nothing here opens
a connection to anywhere: no remote-access gateway, no other interface.
"""

from __future__ import annotations

from lap_msgs_py import schema
from lap_planner.core.errors import ConfigError

LIVE_HOST = "127.0.0.1"


class LiveView:
    """``channels``: (topic, ros2msg type name) of everything that will be written, advertised
    from the start: a client sees every topic at once, and no channel can appear while a client
    is connecting (a channel made then may never be advertised to it)."""

    def __init__(self, port: int, channels: list[tuple[str, str]], name: str = "lap_planner"):
        import foxglove
        self.context = foxglove.Context()
        self._channels = {
            topic: foxglove.Channel(topic, message_encoding="cdr", context=self.context,
                                    schema=foxglove.Schema(
                                        name=type_name, encoding="ros2msg",
                                        data=schema.definition(type_name).encode()))
            for topic, type_name in channels}
        try:
            self.server = foxglove.start_server(
                name=name, host=LIVE_HOST, port=int(port), context=self.context,
                capabilities=[foxglove.Capability.Time], supported_encodings=["cdr"])
        except Exception as exc:             # the SDK's own error type for a taken port
            raise ConfigError(f"parameter live_port = {port}: cannot listen on {LIVE_HOST}:"
                              f"{port} ({exc}); allowed: a free port from 1 to 65535, or 0 "
                              "for no live view") from None
        self.port = self.server.port

    def write(self, topic: str, data: bytes, log_time_ns: int) -> None:
        self._channels[topic].log(bytes(data), log_time=int(log_time_ns))

    def time(self, now_ns: int) -> None:
        """Tell the clients the (simulated) time."""
        self.server.broadcast_time(int(now_ns))

    def close(self) -> None:
        self.server.stop()

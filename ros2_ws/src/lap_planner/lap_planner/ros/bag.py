"""MCAP logs of ROS 2 traffic: writing (recorder), recovering a killed writer's file, reading.

Files have the ``ros2`` profile: one ``ros2msg`` schema per message type (the full definition
from ``lap_msgs_py.schema``), channels with ``cdr`` encoding carrying the serialized bytes as
they came off DDS, zstd-compressed chunks. The writer closes its chunk and flushes the file at
least every ``flush_period_s`` so that a writer killed with SIGKILL leaves everything but the
last period on disk; ``recover`` rewrites the readable part as a finished file. A
``lap_planner`` metadata record holds the configuration, package version and git revision.

Log time is the recorder's ROS time when it received the message (simulated time under
``use_sim_time``), publish time the header stamp where the message has one.
"""

from __future__ import annotations

import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from mcap.exceptions import InvalidMagic
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from lap_msgs_py import schema
from lap_planner.core.errors import ConfigError

PROFILE = "ros2"
METADATA_NAME = "lap_planner"


def package_version() -> str:
    try:
        from importlib.metadata import version
        return version("lap_planner")
    except Exception:                       # not installed as a distribution
        return "unknown"


def git_revision() -> str:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


MAGIC = b"\x89MCAP0\r\n"


def check_mcap(path: str | Path) -> Path:
    """``path`` if it is an MCAP file; otherwise ConfigError naming it (exit 2)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{path}: no such file; allowed: an MCAP log (.mcap)")
    with open(p, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise ConfigError(f"{path}: not an MCAP file (bad magic); allowed: an MCAP log")
    return p


class LogWriter:
    """An MCAP file being written; ``write`` takes serialized CDR bytes."""

    def __init__(self, path: str | Path, metadata: dict[str, str], flush_period_s: float = 1.0,
                 chunk_size: int = 256 * 1024):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size,
                              compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=f"lap_planner {package_version()}")
        self._writer.add_metadata(METADATA_NAME, {
            "package_version": package_version(), "git_revision": git_revision(), **metadata})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self.flush_period_s = flush_period_s
        self._last_flush = time.monotonic()
        self.count = 0
        self.closed = False

    def _channel(self, topic: str, type_name: str) -> int:
        if topic not in self._channels:
            if type_name not in self._schemas:
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding="ros2msg",
                    data=schema.definition(type_name).encode())
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name])
            self._sequence[topic] = 0
        return self._channels[topic]

    def write(self, topic: str, type_name: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        if self.closed:
            return
        cid = self._channel(topic, type_name)
        self._writer.add_message(channel_id=cid, log_time=int(log_time_ns), data=bytes(data),
                                 publish_time=int(publish_time_ns if publish_time_ns is not None
                                                  else log_time_ns),
                                 sequence=self._sequence[topic])
        self._sequence[topic] += 1
        self.count += 1
        if time.monotonic() - self._last_flush >= self.flush_period_s:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the operating system (a
        killed process loses nothing written before; fsync is left to the system)."""
        if not self.closed:
            self._writer.flush()
            self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the summary and footer: a finished file."""
        if not self.closed:
            self._writer.finish()
            self._file.close()
            self.closed = True


@dataclass(frozen=True)
class Recovered:
    messages: int
    channels: int
    complete: bool        # the source was already a finished file


def recover(src: str | Path, dst: str | Path) -> Recovered:
    """Copy every readable record of a (possibly truncated) MCAP file into a finished one.
    Raises mcap's InvalidMagic if ``src`` is not an MCAP file at all."""
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    messages, complete = 0, False
    with open(src, "rb") as f_in, open(dst, "wb") as f_out:
        out = Writer(f_out, compression=CompressionType.ZSTD)
        out.start(profile=PROFILE, library=f"lap_planner {package_version()} recover")
        records = StreamReader(f_in, validate_crcs=True).records
        try:
            for rec in records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = out.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel) and rec.schema_id in schemas:
                    channels[rec.id] = out.register_channel(
                        rec.topic, rec.message_encoding, schemas[rec.schema_id], rec.metadata)
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    out.add_message(channels[rec.channel_id], rec.log_time, rec.data,
                                    rec.publish_time, rec.sequence)
                    messages += 1
                elif isinstance(rec, Metadata):
                    out.add_metadata(rec.name, rec.metadata)
            complete = True
        except InvalidMagic:
            raise
        except Exception:   # noqa: BLE001 - a record cut short (end of file, struct, zstd or
            pass            # CRC error): the end of what was written
        out.finish()
    return Recovered(messages=messages, channels=len(channels), complete=complete)


@dataclass(frozen=True)
class LoggedMessage:
    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


def iter_log(path: str | Path) -> Iterator[LoggedMessage]:
    """Messages of a finished MCAP file in log-time order (raw CDR bytes)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        for sch, channel, msg in reader.iter_messages(log_time_order=True):
            yield LoggedMessage(topic=channel.topic, type_name=sch.name if sch else "",
                                log_time_ns=msg.log_time, publish_time_ns=msg.publish_time,
                                data=msg.data)


def log_metadata(path: str | Path) -> dict[str, str]:
    with open(path, "rb") as f:
        for m in make_reader(f).iter_metadata():
            if m.name == METADATA_NAME:
                return dict(m.metadata)
    return {}


def deserialize(logged: LoggedMessage):
    """The ROS message of a logged one."""
    from rclpy.serialization import deserialize_message
    return deserialize_message(logged.data, schema.message_class(logged.type_name))

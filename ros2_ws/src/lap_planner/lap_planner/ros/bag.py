"""MCAP logs of ROS 2 traffic: writing (recorder), recovering a killed writer's file, reading.

Files have the ``ros2`` profile: one ``ros2msg`` schema per message type (the full definition
from ``lap_msgs_py.schema``), channels with ``cdr`` encoding carrying the serialized bytes as
they came off DDS, zstd-compressed chunks. The writer closes its chunk and flushes the file at
least every ``flush_period_s`` so that a writer killed with SIGKILL leaves everything but the
last period on disk; ``recover`` rewrites the readable part as a finished file. A
``lap_planner`` metadata record holds the configuration, package version and git revision.

Log time is the recorder's ROS time when it received the message (simulated time under
``use_sim_time``), publish time the header stamp where the message has one.

Reading a file we did not just write goes through ``scan``, which walks the top-level records
itself and checks every chunk's CRC: a damaged chunk is skipped and named (byte offset and
why), a cut end is found, and framing lost to a damaged length field is found again at the
next intact chunk. ``check_log`` turns that into one ConfigError for the commands that need a
whole log (replay, compare), and ``recover`` into a finished copy of everything intact.
"""

from __future__ import annotations

import io
import mmap
import struct
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Iterator

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from lap_msgs_py import schema
from lap_planner.core.errors import ConfigError
from lap_planner.core.inputs import show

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
MIN_RATE, MAX_RATE = 0.01, 100.0            # replay speeds (a log of hours at 1e-300 is a hang)
MAX_WAIT_S = 3600.0                         # a replayer's wait for subscribers
MAX_LOG_BYTES = 8 << 30
_RECORD = struct.Struct("<BQ")              # opcode, content length
_CHUNK_OPCODE = 0x06


def check_mcap(path: str | Path) -> Path:
    """``path`` if it is a file that starts like an MCAP file; otherwise ConfigError naming
    it (exit 2)."""
    p = Path(path)
    where = show(str(path), 300)[1:-1]
    try:
        if not p.is_file():
            raise ConfigError(f"{where}: no such file; allowed: an MCAP log (.mcap)")
        size = p.stat().st_size
        with open(p, "rb") as f:
            head = f.read(len(MAGIC))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{where}: cannot read ({exc}); allowed: an MCAP log (.mcap)") from None
    if head != MAGIC:
        raise ConfigError(f"{path}: not an MCAP file (bad magic); allowed: an MCAP log")
    if size > MAX_LOG_BYTES:
        raise ConfigError(f"{path}: {size / 2**30:.1f} GiB; allowed: at most "
                          f"{MAX_LOG_BYTES / 2**30:g} GiB")
    return p


@dataclass
class Scan:
    """What ``scan`` found: damaged byte ranges (offset, length, why) and how the file ends."""

    damaged: list = field(default_factory=list)
    finished: bool = False                   # a footer and the closing magic
    cut_at: int | None = None                # where a file cut short stops making sense


MAX_CHUNK_BYTES = 64 << 20                 # uncompressed (ours are 256 kB)


def _parse(record: bytes) -> list:
    """The records in one top-level record (a chunk's content, CRC checked); raises on any
    damage (the decoders of a damaged record raise many kinds of exception)."""
    if record[0] == _CHUNK_OPCODE and len(record) >= 33:
        (size,) = struct.unpack_from("<Q", record, _RECORD.size + 16)
        if size > MAX_CHUNK_BYTES:
            raise ValueError(f"a chunk of {size} bytes")
    out = []
    reader = StreamReader(io.BytesIO(record), skip_magic=True, validate_crcs=True)
    try:
        for rec in reader.records:
            out.append(rec)
    except EndOfFile:
        pass
    return out


def _resync(data, start: int) -> int | None:
    """The offset of the next intact chunk at or after ``start``."""
    pos = data.find(bytes([_CHUNK_OPCODE]), start)
    while pos >= 0 and pos + _RECORD.size <= len(data):
        _, length = _RECORD.unpack_from(data, pos)
        if 40 <= length <= len(data) - pos - _RECORD.size:
            try:
                _parse(data[pos:pos + _RECORD.size + length])
                return pos
            except Exception:
                pass
        pos = data.find(bytes([_CHUNK_OPCODE]), pos + 1)
    return None


def scan(path: str | Path, report: Scan) -> Iterator:
    """Every intact record of an MCAP file in file order (chunks opened, CRCs checked);
    damage and the file's end go into ``report``."""
    if Path(path).stat().st_size <= len(MAGIC):       # nothing after the magic (mmap
        report.cut_at = len(MAGIC)                      # refuses an empty file)
        return
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
        end = len(data)
        off = len(MAGIC)
        while off + _RECORD.size <= end:
            opcode, length = _RECORD.unpack_from(data, off)
            stop = off + _RECORD.size + length
            records = None
            if stop <= end:
                try:
                    records = _parse(data[off:stop])
                except Exception as exc:
                    why = type(exc).__name__ + (f": {exc}" if str(exc) else "")
            else:
                why = "record runs past the end of the file"
            if records is None:
                nxt = _resync(data, off + 1)
                if nxt is None:
                    if stop > end:
                        report.cut_at = off
                    else:
                        report.damaged.append((off, end - off, why[:200]))
                    return
                report.damaged.append((off, nxt - off, why[:200]))
                off = nxt
                continue
            yield from records
            if any(isinstance(r, Footer) for r in records):
                report.finished = stop + len(MAGIC) == end and data[stop:] == MAGIC
                return
            off = stop
        report.cut_at = off


def describe(path, report: Scan) -> str:
    """One line on what is wrong with a scanned file ('' if nothing)."""
    if report.damaged:
        off, length, why = report.damaged[0]
        more = f" (and {len(report.damaged) - 1} more)" if len(report.damaged) > 1 else ""
        return (f"{path}: damaged at byte {off} ({length} bytes: {why}){more}; "
                f"'lap-planner recover {path}' keeps the intact rest")
    if not report.finished:
        return (f"{path}: cut short at byte {report.cut_at} (its writer did not finish it); "
                f"'lap-planner recover {path}' makes a finished copy")
    return ""


def _typed(path, report: Scan) -> Iterator[tuple]:
    """``scan``'s records with the topic and type name of each Channel and Message resolved
    ('' where the channel or its schema was lost); (record, None, None) for the others."""
    types: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    for rec in scan(path, report):
        if isinstance(rec, Schema):
            types[rec.id] = rec.name
        if isinstance(rec, Channel):
            channels[rec.id] = (rec.topic, types.get(rec.schema_id, ""))
            yield (rec, *channels[rec.id])
        elif isinstance(rec, Message):
            yield (rec, *channels.get(rec.channel_id, ("", "")))
        else:
            yield rec, None, None


def check_log(path: str | Path, decode: bool = False) -> Path:
    """``path`` if it is a whole, undamaged MCAP log whose message types we know (and, with
    ``decode``, whose every message deserializes); ConfigError otherwise (exit 2)."""
    p = check_mcap(path)
    report = Scan()
    for rec, topic, name in _typed(p, report):
        if isinstance(rec, Channel):
            try:
                schema.message_class(name)
            except Exception:
                raise ConfigError(f"{path}: topic {show(topic)[1:-1]} has message type "
                                  f"{show(name)}, which this installation cannot decode; "
                                  "allowed: ROS 2 message types (ros2msg schemas)") from None
        elif isinstance(rec, Message) and decode:
            if not name:
                raise ConfigError(f"{path}: a message on channel {rec.channel_id} has no "
                                  "channel or schema; allowed: a log written by a ROS 2 recorder")
            try:
                _decode(rec.data, name)
            except Exception as exc:
                raise ConfigError(f"{path}: message {rec.sequence} on {topic} at log time "
                                  f"{rec.log_time * 1e-9:.3f} s does not decode as {name} "
                                  f"({type(exc).__name__}); allowed: CDR of its type") from None
    problem = describe(p, report)
    if problem:
        raise ConfigError(problem)
    return p


def _decode(data: bytes, type_name: str):
    from rclpy.serialization import deserialize_message
    return deserialize_message(data, schema.message_class(type_name))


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
    complete: bool        # the source was already a finished, undamaged file
    damaged: tuple = ()   # (byte offset, length, why) of every part skipped
    lost: int = 0         # messages of channels whose definition was in a damaged part


def recover(src: str | Path, dst: str | Path) -> Recovered:
    """Copy every intact record of a (cut or damaged) MCAP file into a finished one: two
    passes, so that channels defined in the summary also keep their messages."""
    schemas_in, channels_in = {}, {}
    report = Scan()
    for rec in scan(src, report):                         # pass 1: definitions
        if isinstance(rec, Schema):
            schemas_in.setdefault(rec.id, rec)
        elif isinstance(rec, Channel):
            channels_in.setdefault(rec.id, rec)
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    messages = lost = 0
    with open(dst, "wb") as f_out:
        out = Writer(f_out, compression=CompressionType.ZSTD)
        out.start(profile=PROFILE, library=f"lap_planner {package_version()} recover")
        for sid, rec in schemas_in.items():
            schemas[sid] = out.register_schema(rec.name, rec.encoding, rec.data)
        for cid, rec in channels_in.items():
            if rec.schema_id in schemas:
                channels[cid] = out.register_channel(rec.topic, rec.message_encoding,
                                                     schemas[rec.schema_id], rec.metadata)
        for rec in scan(src, Scan()):                     # pass 2: the data
            if isinstance(rec, Message):
                if rec.channel_id in channels:
                    out.add_message(channels[rec.channel_id], rec.log_time, rec.data,
                                    rec.publish_time, rec.sequence)
                    messages += 1
                else:
                    lost += 1
            elif isinstance(rec, Metadata):
                out.add_metadata(rec.name, rec.metadata)
        out.finish()
    return Recovered(messages=messages, channels=len(channels),
                     complete=report.finished and not report.damaged,
                     damaged=tuple(report.damaged), lost=lost)


@dataclass(frozen=True)
class LoggedMessage:
    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


def iter_log(path: str | Path) -> Iterator[LoggedMessage]:
    """Messages of an MCAP file in log-time order (raw CDR bytes), read record by record (not
    through the summary's index, whose offsets no CRC protects); a damaged part is skipped
    (``check_log`` first where that must be an error)."""
    out = [LoggedMessage(topic=topic, type_name=name, log_time_ns=rec.log_time,
                         publish_time_ns=rec.publish_time, data=rec.data)
           for rec, topic, name in _typed(path, Scan()) if isinstance(rec, Message) and topic]
    out.sort(key=lambda m: m.log_time_ns)
    yield from out


def log_metadata(path: str | Path) -> dict[str, str]:
    for rec in scan(path, Scan()):
        if isinstance(rec, Metadata) and rec.name == METADATA_NAME:
            return dict(rec.metadata)
    return {}


def deserialize(logged: LoggedMessage):
    """The ROS message of a logged one."""
    return _decode(logged.data, logged.type_name)

"""Read a recording as a stream of onboard messages: evnav's own topics, or a ROS 2 bag's sensors.

:class:`Recording` reads the file once, front to back, with ``mcap``'s streaming reader, so a file
that was cut off (a killed run, a full disk) gives every message of its complete chunks and then
says where it ended (:attr:`Recording.truncated`). Events come in file order, which for evnav's
own recordings is the order the onboard side received them; their ``log_ns`` is the log time.
"""

from __future__ import annotations

import json
import struct
from collections import Counter
from collections.abc import Iterator
from io import BytesIO
from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream

from evnav.recordings import schema, topics
from evnav.recordings.ros2 import CLOUD_TYPE, IMU_TYPE, Ros2Converter, Ros2Sensors

KINDS = {"ImuSample": "imu", "LaserProfile": "laser", "ThrusterCommand": "command", "NavState": "nav_state",
         "FixReport": "fix", "Mount": "mount", "Truth": "truth"}


class RecordingError(ValueError):
    """A file that is not a readable recording (one line naming the file)."""


class Event(NamedTuple):
    """One message: ``kind`` (imu, laser, command, nav_state, fix, mount, truth), its log time [ns]
    on the recording's clock, and the message."""

    kind: str
    log_ns: int
    msg: object


class _ChunkData(NamedTuple):
    """A chunk's records, decompressed and CRC-checked by ``mcap`` (parsed in :meth:`Recording.events`)."""

    buf: bytes


_RECORD = struct.Struct("<BQ")  # opcode, record length (MCAP spec, "Records")
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time (MCAP spec, "Message")


class Recording:
    """An MCAP file of onboard messages. ``ros2`` says where a ROS 2 bag's sensors are (used for
    channels that are not evnav's own)."""

    def __init__(self, path, ros2: Ros2Sensors | None = None):
        self.path = Path(path)
        if not self.path.is_file():
            raise RecordingError(f"recording {self.path}: no such file")
        if self.path.stat().st_size == 0:
            raise RecordingError(f"recording {self.path}: the file is empty (0 bytes), not an MCAP file")
        self.ros2 = ros2
        self.metadata: dict[str, dict[str, str]] = {}
        self.counts: Counter = Counter()  # messages read per topic
        self.unknown: Counter = Counter()  # messages on topics replay does not read, per topic
        self.truncated: str | None = None  # why reading stopped before the footer (None: complete)
        self.early_profiles = 0  # ROS 2 profiles before the first IMU sample (no clock yet)
        self.converter = Ros2Converter(ros2) if ros2 is not None else None
        self._records = self._iter_records()
        self._peeked = None
        for rec in self._records:  # metadata comes after the header, before the first chunk
            if isinstance(rec, Metadata):
                self.metadata[rec.name] = dict(rec.metadata)
                continue
            if isinstance(rec, Header):
                continue
            self._peeked = rec
            break

    def use_ros2(self, sensors: Ros2Sensors) -> None:
        """Read a ROS 2 bag's sensors as ``sensors`` says (before :meth:`events`)."""
        self.ros2 = sensors
        self.converter = Ros2Converter(sensors)

    @property
    def evnav(self) -> dict[str, str]:
        """The ``evnav`` metadata (config_yaml, T_OT, ...); empty for a file evnav did not write."""
        return self.metadata.get(topics.METADATA, {})

    def T_OT(self) -> np.ndarray | None:
        m = self.evnav.get("T_OT")
        return None if m is None else np.array(json.loads(m), dtype=float)

    def _iter_records(self):
        f = open(self.path, "rb")
        try:
            # chunks whole (the library reads, decompresses and checks them); their records are parsed in
            # events(): the library's record-by-record reader costs ~20 us a message, most of a replay's decoding
            reader = _StreamReader(f, validate_crcs=True, emit_chunks=True, record_size_limit=1 << 30)
            try:
                for rec in reader.records:
                    if isinstance(rec, Chunk):
                        stream, n = get_chunk_data_stream(rec, validate_crc=True)
                        yield _ChunkData(stream.read(n))
                    else:
                        yield rec
            except (McapError, struct.error, ValueError, EOFError, MemoryError) as e:
                if f.tell() <= 8 or "magic" in str(e).lower():
                    raise RecordingError(f"recording {self.path}: not an MCAP file ({e})") from None
                self.truncated = f"cut off at byte {f.tell()} of {self.path.stat().st_size} ({type(e).__name__})"
                return
            except Exception as e:
                if type(e).__module__.startswith("zstandard") or type(e).__name__ == "ZstdError":
                    self.truncated = f"cut off in a compressed chunk ({e})"
                    return
                raise
        finally:
            f.close()

    def events(self) -> Iterator[Event]:
        """The onboard messages in file order (once: the file is streamed)."""
        schemas: dict[int, Schema] = {}
        chans: dict[int, tuple[str, str | None]] = {}  # id -> (topic, how to read it)
        ros_dec: dict[int, object] = {}
        first = [self._peeked] if self._peeked is not None else []
        self._peeked = None
        footer = False
        counts, unknown, foxglove = self.counts, self.unknown, topics.FOXGLOVE

        def record(rec):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                chans[rec.id] = (rec.topic, self._how(rec, schemas.get(rec.schema_id), ros_dec))

        def message(ch: int, log_ns: int, buf: bytes, a: int, b: int) -> Event | None:
            """The event of a message whose data is ``buf[a:b]`` (copied only on a topic the replay reads)."""
            topic, how = chans.get(ch, ("?", None))
            counts[topic] += 1
            if how is None:
                if topic not in foxglove:
                    unknown[topic] += 1
                return None
            return self._event(how, ch, log_ns, buf[a:b], ros_dec)

        for rec in _chain(first, self._records):
            if isinstance(rec, _ChunkData):
                buf, off, end = rec.buf, 0, len(rec.buf)
                while off < end:
                    op, length = _RECORD.unpack_from(buf, off)
                    off += 9
                    if op == Opcode.MESSAGE:
                        ch, _, log_ns, _ = _MESSAGE.unpack_from(buf, off)
                        ev = message(ch, log_ns, buf, off + 22, off + length)
                        if ev is not None:
                            yield ev
                    elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
                        body = ReadDataStream(BytesIO(buf[off:off + length]))
                        record(Schema.read(body) if op == Opcode.SCHEMA else Channel.read(body))
                    off += length
            elif isinstance(rec, Message):  # a message outside a chunk (an unchunked file)
                ev = message(rec.channel_id, rec.log_time, rec.data, 0, len(rec.data))
                if ev is not None:
                    yield ev
            elif isinstance(rec, Metadata):
                self.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Footer):
                footer = True
            else:
                record(rec)
        if not footer and self.truncated is None:
            self.truncated = "no footer (the recording was not closed)"

    def _how(self, ch: Channel, sch: Schema | None, ros_dec: dict) -> str | None:
        if ch.topic in topics.OWN and sch is not None and sch.name == schema.schema_name(topics.OWN[ch.topic]):
            return topics.OWN[ch.topic]
        r = self.ros2
        if r is None or sch is None or ch.message_encoding != "cdr":
            return None
        for topic, typ, how in ((r.imu_topic, IMU_TYPE, "ros_imu"), (r.laser_topic, CLOUD_TYPE, "ros_laser")):
            if ch.topic == topic and sch.name == typ:
                from mcap_ros2.decoder import DecoderFactory

                ros_dec[ch.id] = DecoderFactory().decoder_for("cdr", sch)
                return how
        return None

    def _event(self, how: str, channel_id: int, log_ns: int, data: bytes, ros_dec: dict) -> Event | None:
        kind = KINDS.get(how)
        if kind is not None:
            return Event(kind, log_ns, schema.decode(how, data))
        msg = ros_dec[channel_id](data)
        conv = self.converter
        if how == "ros_imu":
            out = conv.imu(msg)
            return None if out is None else Event("imu", log_ns - conv.t0_ns, out)
        if conv.t0_ns is None:  # a profile before the first IMU sample: no clock yet
            self.early_profiles += 1
            return None
        return Event("laser", log_ns - conv.t0_ns, conv.laser(msg))


class _StreamReader(StreamReader):
    """``mcap``'s streaming reader with the message indexes skipped unread (their bytes still enter the
    data section's CRC): a replay reads every message in file order, and parsing the indexes (one entry a
    message) cost as much as the messages' records."""

    def _read_record(self, opcode: int, length: int):
        if opcode == Opcode.MESSAGE_INDEX:
            self._stream.read(length)
            return None
        return super()._read_record(opcode, length)


def _chain(first, rest):
    yield from first
    yield from rest

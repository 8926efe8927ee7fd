"""Repair a rosbag2 MCAP bag whose writer never closed it (a recorder killed with SIGKILL, a crash):
the MCAP file has no summary or footer and the directory no ``metadata.yaml``, so no reader opens
it. ROS-free; ``cityar reindex`` (``reindex_command``) is its command line.

The file is read record by record from the start, each record's length checked against the file's
end, up to the last complete record (a chunk written in part is read up to its last complete
message when it is uncompressed, as the recorder writes them; a compressed one is dropped whole).
The messages are written again with the recorder's writer (rosbags, rosbag2 version 9, MCAP) into
a directory beside the bag, which then takes the bag's place: a valid MCAP with chunk indexes and
summary and the ``metadata.yaml`` a clean stop writes, type hashes computed from the definitions
the file embeds. The damaged file is kept beside the new one as ``<name>.mcap.orig``.
"""

from __future__ import annotations

import mmap
import os
import shutil
import struct
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

from cityar_tracker.errors import TrackerError

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, content length

# MCAP opcodes (https://mcap.dev/spec) the repair reads; every other record is skipped.
_FOOTER = 0x02
_SCHEMA = 0x03
_CHANNEL = 0x04
_MESSAGE = 0x05
_CHUNK = 0x06
_DATA_END = 0x0F


@dataclass
class TopicRecovery:
    """What came back of one topic."""

    msgtype: str
    messages: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


@dataclass
class RepairReport:
    """What ``reindex_bag`` found and wrote."""

    bag: Path
    source: Path
    backup: Path | None
    already_complete: bool
    topics: dict[str, TopicRecovery] = field(default_factory=dict)
    file_bytes: int = 0
    complete_bytes: int = 0  # the damaged file's bytes read as complete records
    partial_chunk_messages: int = 0  # messages taken from a chunk written in part

    @property
    def message_count(self) -> int:
        return sum(t.messages for t in self.topics.values())

    @property
    def start_ns(self) -> int | None:
        firsts = [t.first_ns for t in self.topics.values() if t.first_ns is not None]
        return min(firsts) if firsts else None

    @property
    def end_ns(self) -> int | None:
        lasts = [t.last_ns for t in self.topics.values() if t.last_ns is not None]
        return max(lasts) if lasts else None

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def as_json(self) -> dict:
        return {
            "bag": str(self.bag),
            "already_complete": self.already_complete,
            "backup": None if self.backup is None else str(self.backup),
            "messages": {name: t.messages for name, t in sorted(self.topics.items())},
            "message_count": self.message_count,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "file_bytes": self.file_bytes,
            "dropped_bytes": self.file_bytes - self.complete_bytes,
            "partial_chunk_messages": self.partial_chunk_messages,
        }


@dataclass
class _Schema:
    id: int
    name: str
    encoding: str
    data: str


@dataclass
class _Channel:
    id: int
    topic: str
    schema_id: int
    message_encoding: str
    metadata: dict[str, str]


@dataclass
class _Message:
    channel_id: int
    log_time: int
    data: bytes


_Record = _Schema | _Channel | _Message
_Buffer = bytes | mmap.mmap


def reindex_bag(path: Path) -> RepairReport:
    """Repair the bag directory ``path`` (or the directory of the ``.mcap`` file ``path``) in
    place; the damaged file stays beside the result as ``<name>.mcap.orig``. A bag that is
    already complete (``metadata.yaml`` and an MCAP summary) is left as it is. Raises
    TrackerError when there is no MCAP file, it is no MCAP, or it holds no complete message."""
    bag, source = _find_source(path.resolve())
    if (bag / "metadata.yaml").is_file() and has_summary(source):
        return RepairReport(bag, source, None, already_complete=True)
    work = Path(tempfile.mkdtemp(prefix=f".{bag.name}.reindex-", dir=bag.parent))
    try:
        report = _rewrite(bag, source, work / bag.name)
        report.backup = _swap_in(bag, source, work / bag.name)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return report


def has_summary(mcap_file: Path) -> bool:
    """Whether the MCAP file ends in a footer and the magic (a writer closed it)."""
    size = mcap_file.stat().st_size
    if size < 2 * len(MCAP_MAGIC) + 9 + 20:
        return False
    with mcap_file.open("rb") as f:
        f.seek(size - len(MCAP_MAGIC) - 9 - 20)
        tail = f.read()
    opcode, length = _RECORD_HEADER.unpack_from(tail, 0)
    return tail.endswith(MCAP_MAGIC) and opcode == _FOOTER and length == 20


def _find_source(path: Path) -> tuple[Path, Path]:
    if path.is_file():
        if path.suffix != ".mcap":
            raise TrackerError(f"{path}: not an .mcap file or a bag directory")
        return path.parent, path
    if not path.is_dir():
        raise TrackerError(f"no bag at {path}")
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise TrackerError(f"{path}: no .mcap file in the bag directory")
    if len(files) > 1:
        names = ", ".join(f.name for f in files)
        raise TrackerError(f"{path}: several .mcap files ({names}); give the one to repair")
    return path, files[0]


def _rewrite(bag: Path, source: Path, out: Path) -> RepairReport:
    """Stream the complete records of ``source`` into a new rosbag2 directory ``out``."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    report = RepairReport(bag, source, None, already_complete=False)
    scan = _McapScan(source)
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        schemas: dict[int, _Schema] = {}
        channels: dict[int, _Channel] = {}
        connections: dict[int, object] = {}  # channel id -> rosbags connection
        by_topic: dict[tuple[str, str], object] = {}  # (topic, type) -> rosbags connection
        for record in scan.records():
            if isinstance(record, _Schema):
                schemas[record.id] = record
                continue
            if isinstance(record, _Channel):
                channels[record.id] = record
                continue
            channel = channels.get(record.channel_id)
            if record.channel_id not in connections:
                schema = None if channel is None else schemas.get(channel.schema_id)
                if channel is None or schema is None:
                    raise TrackerError(
                        f"{source}: a message of channel {record.channel_id} comes before "
                        "its channel or schema record"
                    )
                key = (channel.topic, schema.name)
                if key not in by_topic:
                    by_topic[key] = _add_connection(writer, channel, schema, source)
                    report.topics.setdefault(channel.topic, TopicRecovery(schema.name))
                connections[record.channel_id] = by_topic[key]
            assert channel is not None
            writer.write(connections[record.channel_id], record.log_time, record.data)  # type: ignore[arg-type]
            topic = report.topics[channel.topic]
            topic.messages += 1
            if topic.first_ns is None or record.log_time < topic.first_ns:
                topic.first_ns = record.log_time
            if topic.last_ns is None or record.log_time > topic.last_ns:
                topic.last_ns = record.log_time
        report.file_bytes = scan.size
        report.complete_bytes = scan.complete_end
        report.partial_chunk_messages = scan.partial_chunk_messages
        if report.message_count == 0:
            raise TrackerError(
                f"{source}: no complete message in its {scan.size} bytes; nothing to recover"
            )
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return report


def _add_connection(writer, channel: _Channel, schema: _Schema, source: Path):
    from rosbags.rosbag2.metadata import parse_qos

    if schema.encoding not in ("ros2msg", "ros2idl"):
        raise TrackerError(
            f"{source}: {channel.topic} has a {schema.encoding or 'missing'} schema; "
            "a rosbag2 bag embeds ros2msg or ros2idl definitions"
        )
    try:
        qos = parse_qos(channel.metadata.get("offered_qos_profiles", ""))
    except Exception:  # rosbags raises several types for QoS text it does not know
        qos = []
    return writer.add_connection(
        channel.topic,
        schema.name,
        msgdef=schema.data,
        rihs01=_type_hash(schema, source),
        serialization_format=channel.message_encoding,
        offered_qos_profiles=qos,
    )


def _type_hash(schema: _Schema, source: Path) -> str:
    """The RIHS01 hash of the embedded definition, as rosbags' AnyReader checks it."""
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    try:
        if schema.encoding == "ros2msg":
            store.register(get_types_from_msg(schema.data, schema.name))
        else:
            # As rosbags' AnyReader reads it: one IDL, or several after "IDL: name" headers.
            sep = "=" * 80 + "\n"
            types: dict = {}
            if schema.data.startswith(f"{sep}IDL: "):
                for part in schema.data.split(sep)[1:]:
                    types.update(get_types_from_idl(part.split("\n", 1)[1]))
            else:
                types.update(get_types_from_idl(schema.data))
            store.register(types)
        return store.hash_rihs01(schema.name)
    except Exception as err:  # rosbags' parsers raise several types for a bad definition
        raise TrackerError(
            f"{source}: cannot read the definition of {schema.name}: {err}"
        ) from None


def _swap_in(bag: Path, source: Path, new_bag: Path) -> Path:
    """Move the damaged file aside (``.orig``), then the new MCAP and, last, its metadata.yaml
    into ``bag``; every step is a rename within one file system. Returns the backup's path."""
    backup = _free_name(source.with_name(source.name + ".orig"))
    new_mcap = next(new_bag.glob("*.mcap"))
    old_meta = bag / "metadata.yaml"
    if old_meta.exists():
        os.replace(old_meta, _free_name(old_meta.with_name("metadata.yaml.orig")))
    os.replace(source, backup)
    os.replace(new_mcap, bag / new_mcap.name)
    os.replace(new_bag / "metadata.yaml", old_meta)
    return backup


def _free_name(path: Path) -> Path:
    candidate, n = path, 1
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.name}.{n}")
    return candidate


class _McapScan:
    """The complete records of an MCAP file in file order, read through an mmap (slices of it are
    copies: the records' bytes, a chunk at a time)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.size = path.stat().st_size
        self.complete_end = 0  # the end of the last complete top-level record read
        self.partial_chunk_messages = 0

    def records(self) -> Iterator[_Record]:
        if self.size == 0:
            raise TrackerError(f"{self.path}: empty file (killed before its first flush?)")
        with self.path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            if mm[: len(MCAP_MAGIC)] != MCAP_MAGIC:
                raise TrackerError(f"{self.path}: not an MCAP file (no MCAP magic)")
            self.complete_end = len(MCAP_MAGIC)
            yield from self._top_level(mm)

    def _top_level(self, buf: mmap.mmap) -> Iterator[_Record]:
        pos = len(MCAP_MAGIC)
        while True:
            frame = _frame(buf, pos)
            if frame is None:
                # The last record was written in part: a chunk's complete messages still count.
                if pos + _RECORD_HEADER.size <= len(buf) and buf[pos] == _CHUNK:
                    yield from self._partial_chunk(buf[pos + _RECORD_HEADER.size :])
                return
            opcode, start, end = frame
            if opcode == _CHUNK:
                data = _chunk_data(buf[start:end], self.path)
                if data is None:
                    return  # a damaged chunk: the good data ends before it
                records: list[_Record] = []
                whole = _collect(records, self._in_chunk(data))
                yield from records
                if not whole:
                    return
            elif opcode in (_SCHEMA, _CHANNEL, _MESSAGE):
                record = _parse(opcode, buf[start:end])
                if record is None:
                    return
                yield record
            elif opcode in (_DATA_END, _FOOTER):
                self.complete_end = len(buf)
                return  # the summary section follows: the writer closed the file
            self.complete_end = end
            pos = end

    def _partial_chunk(self, content: bytes) -> Iterator[_Record]:
        head = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length
        if len(content) < head.size:
            return
        *_, compression_len = head.unpack_from(content, 0)
        records_at = head.size + compression_len + 8
        if compression_len != 0 or len(content) < records_at:
            return  # compressed: a part of it cannot be decompressed
        records: list[_Record] = []
        _collect(records, self._in_chunk(content[records_at:]))
        for record in records:
            if isinstance(record, _Message):
                self.partial_chunk_messages += 1
            yield record

    def _in_chunk(self, data: bytes) -> Iterator[_Record | None]:
        """The records of a chunk's (decompressed) data, then None if they do not end at its
        end or one does not parse."""
        pos = 0
        while pos < len(data):
            frame = _frame(data, pos)
            if frame is None:
                yield None
                return
            opcode, start, end = frame
            if opcode in (_SCHEMA, _CHANNEL, _MESSAGE):
                record = _parse(opcode, data[start:end])
                yield record
                if record is None:
                    return
            pos = end


def _collect(records: list[_Record], source: Iterator[_Record | None]) -> bool:
    """Collect ``source``'s records into ``records``; False when it ended with None (damage)."""
    for record in source:
        if record is None:
            return False
        records.append(record)
    return True


def _parse(opcode: int, content: bytes) -> _Record | None:
    """A schema, channel or message record's content; None when it does not parse."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.records import Channel, Schema

    try:
        if opcode == _MESSAGE:
            channel_id, _seq, log_time, _publish = struct.unpack_from("<HIQQ", content, 0)
            return _Message(channel_id, log_time, content[22:])
        if opcode == _SCHEMA:
            schema = Schema.read(ReadDataStream(BytesIO(content)))
            return _Schema(schema.id, schema.name, schema.encoding, schema.data.decode())
        channel = Channel.read(ReadDataStream(BytesIO(content)))
        return _Channel(
            channel.id, channel.topic, channel.schema_id, channel.message_encoding, channel.metadata
        )
    except (McapError, struct.error, UnicodeDecodeError):
        return None


def _frame(buf: _Buffer, pos: int) -> tuple[int, int, int] | None:
    """The record at ``pos``: (opcode, content start, content end), or None when it does not end
    within ``buf``."""
    if pos + _RECORD_HEADER.size > len(buf):
        return None
    opcode, length = _RECORD_HEADER.unpack_from(buf, pos)
    start = pos + _RECORD_HEADER.size
    if length > len(buf) - start:
        return None
    return opcode, start, start + length


def _chunk_data(content: bytes, path: Path) -> bytes | None:
    """A complete chunk's records, decompressed and checked against its CRC (mcap's reader);
    None for a chunk that fails."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError, UnsupportedCompressionError
    from mcap.records import Chunk
    from mcap.stream_reader import CRCValidationError, get_chunk_data_stream

    try:
        chunk = Chunk.read(ReadDataStream(BytesIO(content)))
        stream, length = get_chunk_data_stream(chunk, validate_crc=True)
        return stream.read(length) if length else b""
    except UnsupportedCompressionError as err:
        raise TrackerError(f"{path}: {err}") from None
    except (McapError, CRCValidationError, struct.error, ValueError):
        return None

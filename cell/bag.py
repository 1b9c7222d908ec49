"""rosbag2 bags with MCAP storage, written and read without rclpy.

:class:`BagWriter` writes what ``ros2 bag record -s mcap`` (Jazzy) writes: a bag directory
holding ``metadata.yaml`` (``rosbag2_bagfile_information`` version 9) and one ``<name>_0.mcap``
file (profile ``ros2``; one ``ros2msg`` schema per type with every nested definition and the
RIHS01 type hash, both from rosbags' ``Stores.ROS2_JAZZY`` typestore; ``cdr`` channels carrying
``offered_qos_profiles`` and ``topic_type_hash`` metadata; zstd-compressed chunks; the
``rosbag2`` metadata record with the serialized bag metadata). The MCAP records are packed
here (:class:`_McapWriter`, the bytes ``mcap.writer.Writer`` writes for the same calls); the
``mcap`` package is used only to read.

Crash safety. At least once per ``flush_period_s`` the writer closes the open chunk, waits
until the background thread that compresses and writes chunks has written it and the ones
before it, flushes, ``os.fsync``-s the ``.mcap`` and rewrites ``metadata.yaml`` atomically
(temporary file + ``os.replace``). A writer killed with SIGKILL therefore leaves a bag whose
``.mcap`` has no summary and no footer, but every chunk written before the kill is complete
(and every message written before the last flush is in one). Measured with the
pinned libraries: rosbags' ``Reader`` refuses such a file (``File end magic is invalid``);
``mcap.reader.make_reader`` (a ``SeekingReader``) fails looking for the footer
(``RecordLengthLimitExceeded``); ``mcap``'s ``NonSeekingReader`` with ``log_time_order=False``
yields the messages of the complete chunks and then raises at the cut (``struct.error`` or a
zstd/CRC error; with ``log_time_order=True`` it sorts first and so yields nothing).
:class:`BagReader` recovers instead: it walks the records from the
start of the file, keeps every complete, CRC-valid chunk, stops at the first partial or corrupt
record, sets ``reader.truncated`` and explains where it stopped in ``reader.warnings``.
:func:`recover_bag` rewrites such a bag into a complete one that every reader (rosbags,
``ros2 bag``) accepts.

:class:`BagReader` reads a rosbag2 directory (rosbags' ``Reader``), a bare ``.mcap`` (``mcap``'s
indexed ``SeekingReader``) or a bare sqlite3 ``.db3`` (rosbags), and yields
:class:`BagMessage` tuples in log-time order (ties keep file order).
"""

from __future__ import annotations

from dataclasses import dataclass
from collections import defaultdict, deque
import heapq
import io
import itertools
import os
from pathlib import Path
import struct
import threading
import time
from typing import Any, BinaryIO, Iterable, Iterator, Mapping, NamedTuple, Sequence
import zlib

from mcap.data_stream import ReadDataStream
from mcap.reader import SeekingReader
from mcap.records import Channel as McapChannel
from mcap.records import Chunk as McapChunk
from mcap.records import Message as McapMessage
from mcap.records import Schema as McapSchema
from mcap.stream_reader import breakup_chunk
import yaml
import zstandard

try:
    import lz4.frame
except ImportError:  # (the writer then refuses lz4 chunks)
    lz4 = None

ROS_DISTRO = 'jazzy'
METADATA_VERSION = 9
METADATA_FILE = 'metadata.yaml'
INFINITE_NS = 2**63 - 1  # rclpy's and rmw's infinite duration (RMW_DURATION_INFINITE) [ns]

_MCAP_MAGIC = b'\x89MCAP0\r\n'
_SQLITE_MAGIC = b'SQLite format 3\x00'
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX = 7
_OP_DATA_END = 0x0F
_COMPRESSION = {'zstd': 'zstd', 'lz4': 'lz4', 'none': ''}  # setting: MCAP chunk compression
_LIBRARY = 'leader_follower_cell cell.bag'  # the MCAP header's library
# libyaml's emitter and parser when present: the same text and data as PyYAML's safe ones
# (test_bag.py), ~5x faster (metadata.yaml is rewritten at every flush, and every topic's QoS
# YAML is parsed when it is added).
_YAML_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)
_YAML_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


class BagError(Exception):
    """A bag cannot be written or read; ``path`` and ``reason`` say which and why."""

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        """Keep the offending path and the reason."""
        super().__init__(f'{os.fspath(path)}: {reason}')
        self.path = os.fspath(path)
        self.reason = reason
        self._init_args: tuple[Any, ...] = (self.path, reason)

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickle by the constructor's arguments (``args`` holds only the message).

        So that the error crosses a process boundary (the simulator's recording stage).
        """
        return type(self), self._init_args, self.__dict__


class BagConfigError(BagError, ValueError):
    """A writer setting is out of range; ``field`` names it."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        """Keep the offending field and value."""
        BagError.__init__(self, '<config>', f'{field}={value!r}: {reason}')
        self.field = field
        self.value = value
        self._init_args = (field, value, reason)


# --------------------------------------------------------------------------------------------
# QoS profiles in rosbag2's YAML form (metadata version 9: enum names, durations sec/nsec)


_HISTORY = ('system_default', 'keep_last', 'keep_all', 'unknown')
_RELIABILITY = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
_DURABILITY = ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available')
_LIVELINESS = ('system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
               'best_available')


class QosProfile(NamedTuple):
    """One offered QoS profile as rosbag2 stores it (durations in [ns])."""

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    def to_yaml_dict(self) -> dict[str, Any]:
        """Return the mapping rosbag2 writes (``yaml.hpp``, version 9)."""
        def dur(ns: int) -> dict[str, int]:
            return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}

        return {
            'history': self.history,
            'depth': self.depth,
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': dur(self.deadline_ns),
            'lifespan': dur(self.lifespan_ns),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': dur(self.liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_yaml_dict(cls, item: Mapping[str, Any]) -> QosProfile:
        """Parse one profile written by rosbag2 version 9 (names) or 4-8 (integers)."""
        def enum(key: str, names: tuple[str, ...]) -> str:
            value = item.get(key, 'unknown')
            if isinstance(value, int):
                return names[value] if 0 <= value < len(names) else 'unknown'
            value = str(value).lower()
            return value if value in names else 'unknown'

        def dur(key: str) -> int:
            value = item.get(key) or {}
            ns = int(value.get('sec', 0)) * 1_000_000_000 + int(value.get('nsec', 0))
            return min(ns, INFINITE_NS)

        return cls(
            history=enum('history', _HISTORY),
            depth=int(item.get('depth', 0)),
            reliability=enum('reliability', _RELIABILITY),
            durability=enum('durability', _DURABILITY),
            deadline_ns=dur('deadline'),
            lifespan_ns=dur('lifespan'),
            liveliness=enum('liveliness', _LIVELINESS),
            liveliness_lease_duration_ns=dur('liveliness_lease_duration'),
            avoid_ros_namespace_conventions=bool(
                item.get('avoid_ros_namespace_conventions', False)),
        )


def _dump_yaml(data: Any) -> str:
    """Block-style YAML of plain data, keys in insertion order (as ``yaml.safe_dump``)."""
    return yaml.dump(data, Dumper=_YAML_DUMPER, sort_keys=False, default_flow_style=False)


def _load_yaml(text: str) -> Any:
    """Plain data of a YAML document (as ``yaml.safe_load``)."""
    return yaml.load(text, Loader=_YAML_LOADER)


def qos_profiles_to_yaml(profiles: Iterable[QosProfile]) -> str:
    """Serialize offered profiles as the YAML string rosbag2 stores in MCAP channel metadata."""
    items = [p.to_yaml_dict() for p in profiles]
    if not items:
        return ''
    return _dump_yaml(items).rstrip('\n')


def parse_qos_profiles(value: str | Sequence[Mapping[str, Any]] | None) -> list[QosProfile]:
    """Parse ``offered_qos_profiles``: a YAML string (MCAP, metadata <= 8) or a list (v9).

    Raises:
        ValueError: the value is not YAML or not a list of profile mappings.
    """
    if not value:
        return []
    items = _load_yaml(value) if isinstance(value, str) else value
    if not items:
        return []
    if not isinstance(items, list) or not all(isinstance(i, Mapping) for i in items):
        raise ValueError(f'offered_qos_profiles is not a list of mappings: {value!r}')
    return [QosProfile.from_yaml_dict(i) for i in items]


# --------------------------------------------------------------------------------------------
# Message definitions


_TYPESTORE: Any = None


def jazzy_typestore() -> Any:
    """Return the shared rosbags ``Stores.ROS2_JAZZY`` typestore (created on first use)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import get_typestore, Stores
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


class MessageDefinition(NamedTuple):
    """Schema text (``ros2msg``, nested definitions appended) and RIHS01 hash of a type."""

    type_name: str
    encoding: str
    text: str
    type_hash: str


def message_definition(type_name: str) -> MessageDefinition:
    """Look a type (``pkg/msg/Name``) up in the Jazzy typestore.

    Raises:
        BagError: the type is unknown to the typestore.
    """
    store = jazzy_typestore()
    if type_name not in store.fielddefs:
        raise BagError(type_name, 'message type not in the rosbags ROS2_JAZZY typestore; pass '
                                  'msgdef= and type_hash= to add_topic()')
    text, _md5 = store.generate_msgdef(type_name, ros_version=2)
    encoding = 'ros2idl' if text.startswith('=' * 80 + '\nIDL: ') else 'ros2msg'
    return MessageDefinition(type_name, encoding, text, store.hash_rihs01(type_name))


# --------------------------------------------------------------------------------------------
# Writer


# MCAP record opcodes the writer adds to those above (the MCAP specification, "Records")
_OP_CHUNK_INDEX, _OP_ATTACHMENT_INDEX, _OP_STATISTICS = 0x08, 0x0A, 0x0B
_OP_METADATA, _OP_METADATA_INDEX, _OP_SUMMARY_OFFSET = 0x0C, 0x0D, 0x0E
_CHUNKS_IN_FLIGHT = 3  # closed chunks queued or being written; closing one more waits


def _record(opcode: int, body: bytes) -> bytes:
    """One MCAP record: opcode (uint8), body length (uint64), body."""
    return struct.pack('<BQ', opcode, len(body)) + body


def _string(value: str) -> bytes:
    """An MCAP ``String``: byte length (uint32), then UTF-8."""
    data = value.encode()
    return struct.pack('<I', len(data)) + data


def _string_map(items: Mapping[str, str]) -> bytes:
    """An MCAP ``Map<String, String>``: byte length (uint32), then key, value, ..."""
    body = b''.join(_string(k) + _string(v) for k, v in items.items())
    return struct.pack('<I', len(body)) + body


def _id_map(pairs: Sequence[int]) -> bytes:
    """An MCAP ``Map<uint16, uint64>`` of flat (key, value, ...) pairs: byte length first."""
    n = len(pairs) // 2
    return struct.pack(f'<I{"HQ" * n}', 10 * n, *pairs)


class _Statistics:
    """The fields of the MCAP ``Statistics`` record, counted as records are added."""

    def __init__(self) -> None:
        """Start at zero (start and end time stay 0 until the first message)."""
        self.message_count = 0
        self.message_start_time = 0  # earliest log time [ns]
        self.message_end_time = 0  # latest log time [ns]
        # messages per channel id, in the order of each channel's first message
        self.channel_message_counts: defaultdict[int, int] = defaultdict(int)
        self.schema_count = 0
        self.channel_count = 0
        self.attachment_count = 0
        self.metadata_count = 0
        self.chunk_count = 0

    def record(self) -> bytes:
        """The ``Statistics`` record."""
        return _record(_OP_STATISTICS, struct.pack(
            '<QHIIIIQQ', self.message_count, self.schema_count, self.channel_count,
            self.attachment_count, self.metadata_count, self.chunk_count,
            self.message_start_time, self.message_end_time) + _id_map(
                list(itertools.chain.from_iterable(self.channel_message_counts.items()))))


class _ChunkJob(NamedTuple):
    """A closed chunk on its way to the file."""

    records: bytearray  # its records, uncompressed (no longer touched by the caller)
    start_ns: int  # earliest log time in it [ns]
    end_ns: int  # latest log time in it [ns]
    indexes: dict[int, list[int]]  # per channel: log time, offset in records, log time, ...


def _reason(err: BaseException) -> str:
    """An OS error's text (``No space left on device``), else the exception's repr."""
    return (err.strerror if isinstance(err, OSError) else None) or repr(err)


class _McapWriter:
    """A chunked, indexed MCAP writer with a batched message path and a background chunk writer.

    It packs the records itself (the MCAP specification's binary format, as rosbags'
    ``storage_mcap.McapWriter`` does) and needs nothing of the ``mcap`` package. The file
    is the one ``mcap.writer.Writer(stream, chunk_size=..., compression=...)`` writes with
    its defaults for the same calls, byte for byte (test_bag.py compares them): magic,
    ``Header``; in the data section ``Schema`` and ``Channel`` records inside the chunk open
    when they are registered, ``Chunk`` records (``zstd``, ``lz4`` or none, uncompressed CRC
    set) each followed by one ``MessageIndex`` per channel in it, ``Metadata`` records
    between chunks, ``DataEnd`` (data-section CRC 0: not computed); then the summary:
    every ``Schema`` and ``Channel`` again, ``Statistics``, one ``ChunkIndex`` per chunk,
    (no attachment indexes), one ``MetadataIndex`` per metadata record, and a
    ``SummaryOffset`` for each of those six groups (the empty attachment group too); the
    ``Footer`` with the summary CRC; magic. So mcap's ``SeekingReader`` and
    ``NonSeekingReader``, rosbags and rosbag2's MCAP plugin read it as they read mcap's.

    Batching. :meth:`add_messages` packs each ``Message`` record with one ``struct`` call
    and appends a batch's records to the open chunk's ``bytearray`` in one go (handed to
    the worker as it is when the chunk closes: no copy; collecting every piece and joining
    them only then made the closing call ~6x slower); a chunk closes as soon as its records
    exceed ``chunk_size`` bytes, after the message that crossed it (mcap's rule). mcap's
    ``add_message`` builds a record object and writes it field by field (~9 us a message,
    most of what a 1 kHz simulation spent on its bag).

    Chunk writer. Closing a full chunk (zstd of ~1 MiB, then the chunk record and its message
    indexes) cost ~3.5 ms on every ~240th tick of the simulator, whose ``write_batch`` costs
    ~20 us otherwise (bench/bench_bag.py). Here the caller's thread only hands the chunk's
    records over (:meth:`_close_chunk`: a batch of 10 messages that closes a 1 MiB chunk
    takes ~60 us, others ~8 us) and one daemon thread compresses and writes the chunks in
    the order they were closed (:meth:`_write_chunk`). That helps because
    zstandard, lz4 and ``zlib.crc32`` release the GIL while they run (measured: a thread
    sleeping 0.2 ms wakes 0.06 ms late while another compresses, 5 ms late while another
    holds the GIL; bench/bench_bag.py). ``none`` chunks go the same way (their CRC and 1 MiB
    write: ~1 ms). What the worker does with the GIL held (mostly packing the message index
    records, ~0.4 ms a chunk) can still delay the caller by that much. Who owns what, so
    that the queue's lock is the only one:

    - the caller's thread: the open chunk, :attr:`stats` (message counts and times, chunk
      count) and :attr:`channel_bytes`, all current after each call, so reading them needs
      no barrier (and the recorder's diagnostics never wait for a compression);
    - the worker, while chunks are queued: the stream, the chunk indexes and
      ``complete_bytes``. Every other write to the stream (:meth:`start` before the first
      chunk; :meth:`add_metadata`, :meth:`flush`, :meth:`finish`) first waits until the
      queue is empty (:meth:`wait`).

    At most ``_CHUNKS_IN_FLIGHT`` closed chunks are queued or being written; closing one
    more waits for the worker (bounded memory when the disk is slow). An exception on the
    worker is kept in ``error``, drops the queued chunks and ends the thread; from then on
    every call that closes a chunk or writes to the stream raises :class:`BagError`, and
    ``complete_bytes`` (end of the last record written whole) is where the file can be cut.

    Args:
        stream: binary stream to write to (offsets count from its position at :meth:`start`
            plus what was before it, as ``tell()`` says then).
        chunk_size: uncompressed size that closes a chunk [bytes].
        compression: chunk compression, ``zstd``, ``lz4`` or ``none``.
        background: write closed chunks on the worker thread; False writes each on the
            caller's thread when it closes (the tests' reference).
        name: what error messages name (the file's path).

    Raises:
        BagConfigError: unknown compression, or ``lz4`` without the lz4 package.
    """

    _RECORD = struct.Struct('<BQHIQQ')  # opcode, length, channel, sequence, log, publish time

    def __init__(self, stream: BinaryIO, *, chunk_size: int, compression: str = 'zstd',
                 background: bool = True, name: str | os.PathLike[str] = '<stream>') -> None:
        """Prepare a writer on ``stream``; :meth:`start` writes the header."""
        if compression not in _COMPRESSION:
            raise BagConfigError('compression', compression,
                                 f'must be one of {sorted(_COMPRESSION)}')
        if compression == 'lz4' and lz4 is None:
            raise BagConfigError('compression', compression, 'needs the lz4 package')
        self._stream = stream
        self._chunk_limit = chunk_size
        self._compression = compression
        name_bytes = _COMPRESSION[compression].encode()
        self._compression_name = name_bytes
        # chunk record up to its records: opcode, length, start and end time, uncompressed
        # size and CRC, compression name, records length
        self._chunk_head = struct.Struct(f'<BQQQQII{len(name_bytes)}sQ')
        self.stats = _Statistics()
        self.channel_bytes: defaultdict[int, int] = defaultdict(int)  # payload bytes written
        # the open chunk: its records, message indexes, message count, earliest and latest time
        self._records = bytearray()
        self._indexes: dict[int, list[int]] = {}
        self._chunk_messages = 0
        self._chunk_start_ns = 0
        self._chunk_end_ns = 0
        # the summary's records
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []  # (appended by the worker)
        self._metadata_indexes: list[bytes] = []
        self._name = name
        self._background = background
        self._jobs: deque[_ChunkJob] = deque()  # closed chunks; the first is being written
        self._cv = threading.Condition()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        # end of the last record written whole [bytes]: the stream's position after every
        # record written (counted, so the worker needs no tell(), a syscall that releases
        # the GIL); every record's offset in the file
        self.complete_bytes = 0

    # -- records --------------------------------------------------------------------------

    def start(self, profile: str = '', library: str = '') -> None:
        """Write the magic and the ``Header`` record."""
        self._stream.write(_MCAP_MAGIC + _record(_OP_HEADER, _string(profile) + _string(library)))
        self.complete_bytes = self._stream.tell()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a ``Schema`` record (to the open chunk and the summary); return its id (1, 2, ...).

        Raises:
            BagError: writing a chunk failed (this one or an earlier one).
        """
        schema_id = len(self._schemas) + 1
        record = _record(_OP_SCHEMA, struct.pack('<H', schema_id) + _string(name)
                         + _string(encoding) + struct.pack('<I', len(data)) + data)
        self._schemas.append(record)
        self.stats.schema_count += 1
        self._add_record(record)
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str] | None = None) -> int:
        """Add a ``Channel`` record (to the open chunk and the summary); return its id (1, ...).

        Raises:
            BagError: writing a chunk failed (this one or an earlier one).
        """
        channel_id = len(self._channels) + 1
        record = _record(_OP_CHANNEL, struct.pack('<HH', channel_id, schema_id)
                         + _string(topic) + _string(message_encoding)
                         + _string_map(metadata or {}))
        self._channels.append(record)
        self.stats.channel_count += 1
        self._add_record(record)
        return channel_id

    def _add_record(self, record: bytes) -> None:
        """Append a record to the open chunk; close it if it holds messages and is full."""
        self._records += record
        if self._chunk_messages and len(self._records) > self._chunk_limit:
            self._close_chunk()

    def add_messages(self, records: Iterable[tuple[int, bytes, int, int, int]]) -> None:
        """Add messages in order, each (channel id, data, log time, publish time, sequence).

        Raises:
            BagError: writing a chunk failed (this one or an earlier one).
        """
        per_channel, sizes = self.stats.channel_message_counts, self.channel_bytes
        chunk, indexes = self._records, self._indexes
        pack = self._RECORD.pack
        limit = self._chunk_limit
        pieces: list[bytes] = []  # records for the open chunk, appended to it in one go
        times: list[int] = []  # their log times (the statistics are updated per chunk)
        offset = len(chunk)
        for cid, data, log_time, publish_time, sequence in records:
            n = len(data)
            pieces += (pack(_OP_MESSAGE, 22 + n, cid, sequence, log_time, publish_time), data)
            per_channel[cid] += 1
            sizes[cid] += n
            index = indexes.get(cid)
            if index is None:
                index = indexes[cid] = []
            index += (log_time, offset)
            times.append(log_time)
            offset += 31 + n
            if offset > limit:
                chunk += b''.join(pieces)
                pieces.clear()
                self._count(times)
                times.clear()
                self._close_chunk()
                chunk, indexes, offset = self._records, self._indexes, 0
        chunk += b''.join(pieces)
        if times:
            self._count(times)

    def _count(self, times: list[int]) -> None:
        """Add messages with these log times to the file's and the open chunk's statistics."""
        lo, hi, k = min(times), max(times), len(times)
        stats = self.stats
        if stats.message_count == 0 or lo < stats.message_start_time:
            stats.message_start_time = lo
        if hi > stats.message_end_time:
            stats.message_end_time = hi
        stats.message_count += k
        if self._chunk_messages == 0 or lo < self._chunk_start_ns:
            self._chunk_start_ns = lo
        if hi > self._chunk_end_ns:
            self._chunk_end_ns = hi
        self._chunk_messages += k

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a ``Metadata`` record after the chunks written so far (indexed in the summary).

        Raises:
            BagError: writing a chunk failed.
            OSError: writing the record failed.
        """
        self.wait()
        record = _record(_OP_METADATA, _string(name) + _string_map(data))
        offset = self.complete_bytes
        self._stream.write(record)
        self.complete_bytes += len(record)
        self.stats.metadata_count += 1
        self._metadata_indexes.append(_record(
            _OP_METADATA_INDEX, struct.pack('<QQ', offset, len(record)) + _string(name)))

    def flush(self) -> None:
        """Close the open chunk, wait until every chunk is written, flush the stream.

        Raises:
            BagError: writing a chunk failed.
        """
        self._close_chunk()
        self.wait()
        self._stream.flush()

    def finish(self) -> None:
        """Write the last chunk, ``DataEnd``, the summary and the footer; end the worker.

        Does not close the stream.

        Raises:
            BagError: writing a chunk failed (then no summary is written).
        """
        try:
            self._close_chunk()
            self.wait()
            data_end = _record(_OP_DATA_END, struct.pack('<I', 0))
            summary_start = self.complete_bytes + len(data_end)
            groups = ((_OP_SCHEMA, self._schemas), (_OP_CHANNEL, self._channels),
                      (_OP_STATISTICS, [self.stats.record()]),
                      (_OP_CHUNK_INDEX, self._chunk_indexes), (_OP_ATTACHMENT_INDEX, []),
                      (_OP_METADATA_INDEX, self._metadata_indexes))
            blocks, offsets, pos = [], [], summary_start
            for opcode, group in groups:
                block = b''.join(group)
                offsets.append(_record(_OP_SUMMARY_OFFSET,
                                       struct.pack('<BQQ', opcode, pos, len(block))))
                blocks.append(block)
                pos += len(block)
            summary = b''.join(blocks + offsets)
            # the footer's CRC covers the summary and the footer up to the CRC
            footer = struct.pack('<BQQQ', _OP_FOOTER, 20, summary_start, pos)
            footer += struct.pack('<I', zlib.crc32(footer, zlib.crc32(summary)))
            self._stream.write(data_end + summary + footer + _MCAP_MAGIC)
            self.complete_bytes = summary_start + len(summary) + len(footer) + len(_MCAP_MAGIC)
        finally:
            self.stop()

    # -- the chunk writer -----------------------------------------------------------------

    def _close_chunk(self) -> None:
        """Close the open chunk (if it has messages) and hand it to the chunk writer.

        Raises:
            BagError: writing a chunk failed (this one or an earlier one; then nothing more
                is written).
        """
        self.check()
        if self._chunk_messages == 0:
            return
        self.stats.chunk_count += 1
        job = _ChunkJob(self._records, self._chunk_start_ns, self._chunk_end_ns, self._indexes)
        self._records, self._indexes = bytearray(), {}  # (the job keeps the old ones)
        self._chunk_messages = self._chunk_start_ns = self._chunk_end_ns = 0
        if self._background:
            if self._thread is None:
                self._thread = threading.Thread(target=self._work, name='cell.bag chunk writer',
                                                daemon=True)
                self._thread.start()
            with self._cv:
                while len(self._jobs) >= _CHUNKS_IN_FLIGHT and self.error is None:
                    self._cv.wait()
                if self.error is None:
                    self._jobs.append(job)
                    self._cv.notify_all()
        else:
            try:
                self._write_chunk(job)
            except BaseException as err:  # noqa: B902 - as on the worker; Ctrl-C re-raised
                self.error = err  # (close then cuts a half-written chunk off)
                if not isinstance(err, Exception):
                    raise
        self.check()

    def _write_chunk(self, job: _ChunkJob) -> None:
        """Compress a closed chunk, write it and its message indexes, keep its chunk index.

        On the worker (or on the caller's thread when not ``background``).
        """
        data = job.records
        if self._compression == 'zstd':
            packed = zstandard.compress(data)
        elif self._compression == 'lz4':
            packed = lz4.frame.compress(data)
        else:
            packed = data
        name = self._compression_name
        head = self._chunk_head.pack(_OP_CHUNK, 40 + len(name) + len(packed), job.start_ns,
                                     job.end_ns, len(data), zlib.crc32(data), len(name), name,
                                     len(packed))
        stream = self._stream
        chunk_start = self.complete_bytes
        stream.write(head)
        stream.write(packed)
        index_start = chunk_start + len(head) + len(packed)
        # one MessageIndex per channel: channel id, byte length, (log time, offset) pairs
        records, offsets, pos = [], [], index_start
        for cid, pairs in job.indexes.items():
            n = len(pairs)
            record = struct.pack(f'<BQHI{n}Q', _OP_MESSAGE_INDEX, 6 + 8 * n, cid, 8 * n, *pairs)
            offsets += (cid, pos)
            pos += len(record)
            records.append(record)
        indexes = b''.join(records)
        stream.write(indexes)
        self._chunk_indexes.append(_record(_OP_CHUNK_INDEX, struct.pack(
            '<QQQQ', job.start_ns, job.end_ns, chunk_start, len(head) + len(packed))
            + _id_map(offsets) + struct.pack('<Q', len(indexes)) + _string(name.decode())
            + struct.pack('<QQ', len(packed), len(data))))
        self.complete_bytes = pos

    def _work(self) -> None:
        """The worker: write queued chunks in order until :meth:`stop` or an error."""
        cv, jobs = self._cv, self._jobs
        try:
            while True:
                with cv:
                    while not jobs and self._background:
                        cv.wait()
                    if not jobs:
                        return
                    job = jobs[0]  # (stays queued while it is written: wait() waits for it)
                self._write_chunk(job)
                with cv:
                    jobs.popleft()
                    cv.notify_all()
        except BaseException as err:  # noqa: B902 - raised on the caller's thread instead
            with cv:
                self.error = err
                jobs.clear()
                cv.notify_all()

    def wait(self) -> None:
        """Return when every closed chunk is in the stream (the barrier).

        Raises:
            BagError: writing a chunk failed.
        """
        if self._jobs:  # (unlocked: only this thread queues chunks, so empty stays empty)
            with self._cv:
                while self._jobs:
                    self._cv.wait()
        self.check()

    def check(self) -> None:
        """Raise :class:`BagError` if writing a chunk has failed.

        Raises:
            BagError: the worker's (or the caller's own) exception as its cause.
        """
        if self.error is not None:
            raise BagError(self._name, f'writing a chunk failed: {_reason(self.error)}') \
                from self.error

    def stop(self) -> None:
        """Write the queued chunks, end the worker and write later chunks here. Idempotent."""
        with self._cv:
            self._background = False
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join()


@dataclass(frozen=True)
class BagWriterConfig:
    """Settings of a :class:`BagWriter`; validated on construction.

    Attributes:
        compression: chunk compression, ``zstd``, ``lz4`` or ``none``.
        chunk_size: uncompressed size that closes a chunk [bytes].
        flush_period_s: longest time between two flushes while messages arrive [s].
    """

    compression: str = 'zstd'
    chunk_size: int = 1 << 20
    flush_period_s: float = 1.0

    def __post_init__(self) -> None:
        """Raise :class:`BagConfigError` naming the first bad field."""
        if self.compression not in _COMPRESSION:
            raise BagConfigError('compression', self.compression,
                                 f'must be one of {sorted(_COMPRESSION)}')
        if self.compression == 'lz4' and lz4 is None:
            raise BagConfigError('compression', self.compression, 'needs the lz4 package')
        if not isinstance(self.chunk_size, int) or not 1024 <= self.chunk_size <= 1 << 30:
            raise BagConfigError('chunk_size', self.chunk_size,
                                 'must be an int in [1024, 2**30] bytes')
        if not 0.0 < self.flush_period_s <= 3600.0:
            raise BagConfigError('flush_period_s', self.flush_period_s,
                                 'must be in (0, 3600] s')


class TopicStats(NamedTuple):
    """What a writer has written on one topic."""

    name: str
    type_name: str
    message_count: int
    bytes: int


class BagWriter:
    """Write a rosbag2 (metadata version 9, MCAP storage) bag directory.

    Not thread-safe: call every method from one thread (a single-threaded executor). Full
    chunks are compressed and written on one background thread (:class:`_McapWriter`), so a
    call that closes a chunk costs little more than any other; :meth:`flush` and
    :meth:`close` wait for that thread, and the counts (:attr:`topics`,
    :attr:`message_count`) are current after every call. If writing a chunk fails (disk
    full), every later :meth:`write`, :meth:`write_batch`, :meth:`add_topic` and
    :meth:`flush` raises :class:`BagError`, and :meth:`close` raises it after cutting the
    ``.mcap`` after the last chunk written whole (a bag like a killed recorder's, which
    :class:`BagReader` reads; ``metadata.yaml`` stays as the last flush wrote it).

    Args:
        path: bag directory to create; it must not exist or be empty.
        compression: chunk compression inside the MCAP file: ``zstd``, ``lz4`` or ``none``
            (``compression_format`` in ``metadata.yaml`` stays ``''``, as rosbag2's MCAP
            plugin writes it).
        chunk_size: uncompressed size that closes a chunk [bytes].
        flush_period_s: longest time between two flushes (chunk closed, ``fsync``,
            ``metadata.yaml`` rewritten) while messages arrive [s]. With no incoming messages
            call :meth:`maybe_flush` from a timer.
        custom_data: ``custom_data`` of ``metadata.yaml`` (string keys and values).
        _background: False compresses and writes each chunk on the caller's thread when it
            closes (the same file; the tests' and benchmark's reference).
    """

    def __init__(self, path: str | os.PathLike[str], *, compression: str = 'zstd',
                 chunk_size: int = 1 << 20, flush_period_s: float = 1.0,
                 custom_data: Mapping[str, str] | None = None,
                 _background: bool = True) -> None:
        """Create the directory, the ``.mcap`` file (header written) and ``metadata.yaml``."""
        self.config = BagWriterConfig(compression, chunk_size, float(flush_period_s))
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(self.path, 'output exists and is not an empty directory')
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            self.mcap_path = self.path / f'{self.path.name}_0.mcap'
            self._file: BinaryIO | None = open(self.mcap_path, 'xb', buffering=1 << 20)
        except OSError as err:
            raise BagError(self.path, f'cannot create bag: {err.strerror or err}') from err
        self.custom_data = dict(custom_data or {})
        self._mcap: _McapWriter | None = _McapWriter(
            self._file, chunk_size=chunk_size, compression=compression,
            background=_background, name=self.mcap_path)
        self._mcap.start(profile='ros2', library=_LIBRARY)
        self._file.flush()
        os.fsync(self._file.fileno())
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._topics: list[tuple[str, str, list[QosProfile], str]] = [('', '', [], '')]
        # what was written, counted by the MCAP writer (its statistics, and bytes per channel)
        self._stats = self._mcap.stats
        self._channel_bytes = self._mcap.channel_bytes
        self._period_ns = int(self.config.flush_period_s * 1e9)
        self._next_flush_ns = time.monotonic_ns() + self._period_ns
        self.flush_count = 0
        self._write_metadata()

    # -- topics ---------------------------------------------------------------------------

    def add_topic(self, name: str, type_name: str, *, qos_yaml: str = '',
                  msgdef: str | None = None, type_hash: str | None = None) -> int:
        """Register a topic (MCAP channel); adding the same name and type again is a no-op.

        Args:
            name: topic name as recorded (rosbag2 records absolute names, ``/ns/topic``).
            type_name: ROS type, ``pkg/msg/Name``.
            qos_yaml: the publishers' offered QoS profiles, YAML list in rosbag2 form
                (see :func:`qos_profiles_to_yaml`).
            msgdef: ``ros2msg`` schema text, for a type the typestore does not know.
            type_hash: RIHS01 hash; defaults to the typestore's.

        Returns:
            The MCAP channel id.

        Raises:
            BagError: closed or failed writer, type mismatch on a known topic, unknown type,
                bad QoS.
        """
        if self._mcap is None:
            raise BagError(self.path, 'writer is closed')
        self._mcap.check()
        if name in self._channel_ids:
            cid = self._channel_ids[name]
            if self._topics[cid][1] != type_name:
                raise BagError(self.path, f'topic {name!r} already recorded as '
                                          f'{self._topics[cid][1]}, not {type_name}')
            return cid
        try:
            profiles = parse_qos_profiles(qos_yaml)
        except (ValueError, yaml.YAMLError) as err:
            raise BagError(self.path, f'topic {name!r}: bad qos_yaml: {err}') from err
        if msgdef is None:
            definition = message_definition(type_name)
        else:
            encoding = 'ros2idl' if msgdef.startswith('=' * 80 + '\nIDL: ') else 'ros2msg'
            definition = MessageDefinition(type_name, encoding, msgdef, type_hash or '')
        rihs = type_hash or definition.type_hash
        if type_name not in self._schema_ids:
            self._schema_ids[type_name] = self._mcap.register_schema(
                name=type_name, encoding=definition.encoding,
                data=definition.text.encode())
        cid = self._mcap.register_channel(
            topic=name, message_encoding='cdr', schema_id=self._schema_ids[type_name],
            metadata={'offered_qos_profiles': qos_profiles_to_yaml(profiles),
                      'topic_type_hash': rihs})
        assert cid == len(self._topics)
        self._channel_ids[name] = cid
        self._topics.append((name, type_name, profiles, rihs))
        return cid

    @property
    def topics(self) -> dict[str, TopicStats]:
        """Topics registered so far with what was written on each."""
        counts = self._stats.channel_message_counts
        return {t[0]: TopicStats(t[0], t[1], counts.get(cid, 0), self._channel_bytes.get(cid, 0))
                for cid, t in enumerate(self._topics) if cid}

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._stats.message_count

    # -- hot path -------------------------------------------------------------------------

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int = 0) -> None:
        """Append one CDR-serialized message.

        Args:
            topic: a topic registered with :meth:`add_topic`.
            data: CDR bytes (e.g. from a ``raw=True`` subscription).
            log_time_ns: receive time (the bag's time axis) [ns].
            publish_time_ns: send time [ns]; defaults to ``log_time_ns``.
            sequence: publisher sequence number (MCAP ``sequence``, taken mod 2**32).

        Raises:
            BagError: unknown topic, closed writer, or writing a chunk failed (now or
                earlier).
        """
        cid = self._channel_ids.get(topic)
        if cid is None or self._mcap is None:
            raise BagError(self.path, 'writer is closed' if self._mcap is None
                           else f'topic {topic!r} was not added')
        self._append([(cid, data, log_time_ns,
                       log_time_ns if publish_time_ns is None else publish_time_ns,
                       sequence & 0xFFFFFFFF)])

    def write_batch(self, messages: Iterable[tuple[int, bytes, int]]) -> None:
        """Append CDR-serialized messages in order (e.g. everything of one simulated tick).

        The same as :meth:`write` per message with its default publish time and sequence,
        at a fraction of the cost per message.

        Args:
            messages: (channel id returned by :meth:`add_topic`, CDR bytes, log time [ns]).

        Raises:
            BagError: a channel id that was not added, or a closed writer (then nothing of
                the batch is written); writing a chunk failed (now or earlier).
        """
        if self._mcap is None:
            raise BagError(self.path, 'writer is closed')
        n = len(self._topics)
        records = []
        for cid, data, t in messages:
            if not (isinstance(cid, int) and 0 < cid < n):
                raise BagError(self.path, f'channel id {cid!r} was not added')
            records.append((cid, data, t, t, 0))
        self._append(records)

    def _append(self, records: list[tuple[int, bytes, int, int, int]]) -> None:
        """Count and write validated records; flush when ``flush_period_s`` has passed."""
        mcap = self._mcap
        assert mcap is not None
        if mcap.error is not None:
            mcap.check()
        mcap.add_messages(records)
        if time.monotonic_ns() >= self._next_flush_ns:
            self.flush()

    # -- durability -----------------------------------------------------------------------

    def maybe_flush(self) -> bool:
        """Flush if ``flush_period_s`` has passed since the last flush; True if it did."""
        if self._mcap is not None and time.monotonic_ns() >= self._next_flush_ns:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk, write it, ``fsync`` the file and rewrite ``metadata.yaml``.

        Waits for the chunks still being compressed (so everything written before the call
        is on disk when it returns).

        Raises:
            BagError: writing failed (then ``metadata.yaml`` is not rewritten).
        """
        if self._mcap is None or self._file is None:
            return
        self._next_flush_ns = time.monotonic_ns() + self._period_ns
        try:
            self._mcap.flush()
            os.fsync(self._file.fileno())
            self._write_metadata()
        except OSError as err:
            raise BagError(self.mcap_path, f'flush failed: {err.strerror or err}') from err
        self.flush_count += 1

    def close(self) -> None:
        """Write the summary and footer, ``fsync``, and write the final ``metadata.yaml``.

        Idempotent. The chunk writer thread has ended when it returns, also when it raises.

        Raises:
            BagError: writing failed. If a chunk could not be written, the ``.mcap`` ends
                after the last chunk written whole, without summary and footer.
        """
        if self._mcap is None or self._file is None:
            return
        mcap, self._mcap = self._mcap, None
        file, self._file = self._file, None
        closed = False
        try:
            mcap.add_metadata('rosbag2', {'serialized_metadata': _dump_yaml(
                self._metadata()['rosbag2_bagfile_information'])})
            mcap.finish()
            file.flush()
            os.fsync(file.fileno())
            closed = True
        except OSError as err:
            raise BagError(self.mcap_path, f'close failed: {err.strerror or err}') from err
        finally:
            mcap.stop()
            self._release(file, mcap, check=closed)
        self._write_metadata()
        _fsync_dir(self.path)

    def _release(self, file: BinaryIO, mcap: _McapWriter, *, check: bool) -> None:
        """Close the ``.mcap``; after a failed chunk, cut it after the last chunk written whole.

        ``check``: raise if closing fails (False while another error is on its way).

        What the file buffer still holds after a failure goes to disk if the disk takes it,
        in order, so the file stays a prefix of what was written and the cut at
        ``complete_bytes`` leaves only whole records.
        """
        try:
            file.close()
        except OSError as err:
            if check:
                raise BagError(self.mcap_path, f'close failed: {err.strerror or err}') from err
        if mcap.error is None:
            return
        try:
            with open(self.mcap_path, 'r+b') as cut:
                if os.fstat(cut.fileno()).st_size > mcap.complete_bytes:
                    cut.truncate(mcap.complete_bytes)
                    os.fsync(cut.fileno())
        except OSError:
            pass  # (the bag then ends in a partial chunk, which BagReader also stops at)

    def __enter__(self) -> BagWriter:
        """Return self; :meth:`close` on exit."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the bag (also on error: what was written stays readable)."""
        self.close()

    # -- metadata.yaml --------------------------------------------------------------------

    def _metadata(self) -> dict[str, Any]:
        stats = self._stats
        count = stats.message_count
        start = stats.message_start_time if count else 0
        duration = stats.message_end_time - stats.message_start_time if count else 0
        counts = stats.channel_message_counts
        file_name = self.mcap_path.name
        return {'rosbag2_bagfile_information': {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': {
                    'name': name,
                    'type': type_name,
                    'serialization_format': 'cdr',
                    'offered_qos_profiles': [p.to_yaml_dict() for p in profiles],
                    'type_description_hash': rihs,
                }, 'message_count': counts.get(cid, 0)}
                for cid, (name, type_name, profiles, rihs) in enumerate(self._topics) if cid],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [file_name],
            'files': [{
                'path': file_name,
                'starting_time': {'nanoseconds_since_epoch': start},
                'duration': {'nanoseconds': duration},
                'message_count': count,
            }],
            'custom_data': dict(self.custom_data) or None,
            'ros_distro': ROS_DISTRO,
        }}

    def _write_metadata(self) -> None:
        text = _dump_yaml(self._metadata())
        target = self.path / METADATA_FILE
        tmp = target.with_suffix('.yaml.tmp')
        with open(tmp, 'w', encoding='utf-8') as out:
            out.write(text)
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, target)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# --------------------------------------------------------------------------------------------
# Reader


class BagMessage(NamedTuple):
    """One recorded message."""

    topic: str
    type_name: str
    log_time_ns: int
    data: bytes


class TopicInfo(NamedTuple):
    """One recorded topic."""

    name: str
    type_name: str
    message_count: int
    offered_qos: tuple[QosProfile, ...]
    type_hash: str


def _match(name: str, wanted: set[str] | None) -> bool:
    return wanted is None or name.lstrip('/') in wanted


class _ChunkRef(NamedTuple):
    start_ns: int
    end_ns: int
    offset: int
    length: int


class _McapFile:
    """One ``.mcap`` file: indexed reading when it is complete, chunk recovery when not."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.truncated = False
        self.warnings: list[str] = []
        self.topics: dict[str, TopicInfo] = {}
        self.message_count = 0
        self.start_ns = 0
        self.end_ns = 0
        self._channels: dict[int, tuple[str, str]] = {}
        self._chunks: list[_ChunkRef] = []
        self._indexed: SeekingReader | None = None
        try:
            self._file: BinaryIO = open(path, 'rb')
        except OSError as err:
            raise BagError(path, f'cannot open: {err.strerror or err}') from err
        try:
            self._open()
        except BaseException:
            self._file.close()
            raise

    def close(self) -> None:
        self._file.close()

    def _open(self) -> None:
        size = os.fstat(self._file.fileno()).st_size
        if size == 0:
            raise BagError(self.path, 'file is empty')
        head = self._file.read(8)
        if head != _MCAP_MAGIC:
            raise BagError(self.path, f'not an MCAP file (magic {head!r})')
        self._file.seek(max(0, size - 8))
        self._has_footer = size >= 16 + 29 and self._file.read(8) == _MCAP_MAGIC
        if not self._open_indexed(size):
            self._scan(size)

    def _open_indexed(self, size: int) -> bool:
        """Use the summary section of a complete file; False when there is none."""
        if not self._has_footer:
            return False
        try:
            self._file.seek(0)
            reader = SeekingReader(self._file, validate_crcs=True)
            summary = reader.get_summary()
        except Exception as err:  # noqa: B902 - fall back to scanning the records
            self.warnings.append(f'{self.path}: unreadable summary ({err!r}); scanned records')
            return False
        if summary is None or summary.statistics is None or not summary.chunk_indexes:
            return False
        stats = summary.statistics
        for cid, chan in summary.channels.items():
            schema = summary.schemas.get(chan.schema_id)
            type_name = schema.name if schema is not None else ''
            self._channels[cid] = (chan.topic, type_name)
            try:
                qos = tuple(parse_qos_profiles(chan.metadata.get('offered_qos_profiles', '')))
            except (ValueError, yaml.YAMLError):
                qos = ()
                self.warnings.append(f'{self.path}: topic {chan.topic}: unreadable QoS metadata')
            prev = self.topics.get(chan.topic)
            count = stats.channel_message_counts.get(cid, 0) + (
                prev.message_count if prev else 0)
            self.topics[chan.topic] = TopicInfo(chan.topic, type_name, count, qos,
                                                chan.metadata.get('topic_type_hash', ''))
        self.message_count = stats.message_count
        self.start_ns = stats.message_start_time if stats.message_count else 0
        self.end_ns = stats.message_end_time if stats.message_count else 0
        self._indexed = reader
        return True

    def _scan(self, size: int) -> None:
        """Walk every record once: channels, message counts, chunk positions, truncation."""
        counts: dict[int, int] = {}
        schemas: dict[int, str] = {}
        metadata: dict[int, Mapping[str, str]] = {}
        start, end = INFINITE_NS, 0
        pos = 8
        f = self._file
        complete = False
        reason = ''
        while pos < size:
            if size - pos < 9:
                reason = f'partial record header at byte {pos}'
                break
            f.seek(pos)
            opcode, length = struct.unpack('<BQ', f.read(9))
            body_end = pos + 9 + length
            if body_end > size:
                reason = (f'record (opcode 0x{opcode:02x}) at byte {pos} needs {length} bytes, '
                          f'file ends after {size - pos - 9}')
                break
            if opcode in (_OP_FOOTER, _OP_DATA_END):
                complete = True
                break
            if opcode in (_OP_SCHEMA, _OP_CHANNEL, _OP_CHUNK, _OP_MESSAGE):
                body = f.read(length)
                try:
                    records = self._parse(opcode, body)
                except Exception as err:  # noqa: B902 - any decoding failure means corrupt
                    reason = f'corrupt record (opcode 0x{opcode:02x}) at byte {pos}: {err!r}'
                    break
                n_msgs = 0
                c_start, c_end = INFINITE_NS, 0
                for rec in records:
                    if isinstance(rec, McapSchema):
                        schemas[rec.id] = rec.name
                    elif isinstance(rec, McapChannel):
                        self._channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ''))
                        metadata[rec.id] = rec.metadata
                    elif isinstance(rec, McapMessage):
                        if rec.channel_id not in self._channels:
                            reason = f'message on unknown channel {rec.channel_id} at {pos}'
                            break
                        counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
                        n_msgs += 1
                        c_start = min(c_start, rec.log_time)
                        c_end = max(c_end, rec.log_time)
                if reason:
                    break
                if n_msgs:
                    self._chunks.append(_ChunkRef(c_start, c_end, pos, length))
                    start, end = min(start, c_start), max(end, c_end)
            pos = body_end
        if not (complete and self._has_footer):
            self.truncated = True
            why = reason or ('summary cut off (every data chunk is complete)' if complete
                             else 'no footer (file ends after a complete record)')
            self.warnings.append(
                f'{self.path}: truncated MCAP (no summary/footer; {why}); recovered '
                f'{sum(counts.values())} messages from {len(self._chunks)} complete chunks')
        for cid, (topic, type_name) in self._channels.items():
            meta = metadata.get(cid, {})
            try:
                qos = tuple(parse_qos_profiles(meta.get('offered_qos_profiles', '')))
            except (ValueError, yaml.YAMLError):
                qos = ()
                self.warnings.append(f'{self.path}: topic {topic}: unreadable QoS metadata')
            prev = self.topics.get(topic)
            count = counts.get(cid, 0) + (prev.message_count if prev else 0)
            self.topics[topic] = TopicInfo(topic, type_name, count, qos,
                                           meta.get('topic_type_hash', ''))
        self.message_count = sum(counts.values())
        self.start_ns = start if self.message_count else 0
        self.end_ns = end if self.message_count else 0

    @staticmethod
    def _parse(opcode: int, body: bytes) -> list[Any]:
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == _OP_CHUNK:
            return breakup_chunk(McapChunk.read(stream), validate_crc=True)
        if opcode == _OP_SCHEMA:
            return [McapSchema.read(stream)]
        if opcode == _OP_CHANNEL:
            return [McapChannel.read(stream)]
        return [McapMessage.read(stream, len(body))]

    def messages(self, wanted: set[str] | None, start_ns: int | None,
                 stop_ns: int | None) -> Iterator[BagMessage]:
        """Messages in log-time order; each chunk is decoded only when its time comes."""
        if self._indexed is not None:
            names = None if wanted is None else [t for t in self.topics if _match(t, wanted)]
            if names == []:
                return
            for schema, chan, msg in self._indexed.iter_messages(
                    topics=names, log_time_order=True, starting_at=start_ns,
                    ending_before=stop_ns):
                yield BagMessage(chan.topic, schema.name if schema else '', msg.log_time,
                                 bytes(msg.data))
            return
        lo = -1 if start_ns is None else start_ns
        hi = INFINITE_NS if stop_ns is None else stop_ns
        cids = {cid for cid, (topic, _t) in self._channels.items() if _match(topic, wanted)}
        refs = [(i, r) for i, r in enumerate(self._chunks) if r.end_ns >= lo and r.start_ns < hi]
        merged = heapq.merge(*(self._chunk(i, r, cids, lo, hi) for i, r in refs))
        yield from (item[3] for item in merged if item[3] is not None)

    def _chunk(self, index: int, ref: _ChunkRef, cids: set[int], lo: int,
               hi: int) -> Iterator[tuple[int, int, int, BagMessage | None]]:
        yield (ref.start_ns, index, -1, None)
        self._file.seek(ref.offset)
        opcode = self._file.read(9)[0]
        records = self._parse(opcode, self._file.read(ref.length))
        out = []
        for j, rec in enumerate(records):
            if (isinstance(rec, McapMessage) and rec.channel_id in cids
                    and lo <= rec.log_time < hi):
                topic, type_name = self._channels[rec.channel_id]
                out.append((rec.log_time, index, j,
                            BagMessage(topic, type_name, rec.log_time, bytes(rec.data))))
        out.sort(key=lambda item: item[:3])
        yield from out


class _RosbagsSource:
    """A rosbag2 directory or a bare ``.db3`` read with rosbags."""

    def __init__(self, path: Path) -> None:
        from rosbags.rosbag2 import Reader
        self.path = path
        self.truncated = False
        self.warnings: list[str] = []
        self._reader = Reader(path)
        self._reader.open()
        try:
            meta = self._reader.storage.metadata
            self.message_count = int(meta.message_count)
            self.start_ns = int(meta.start_time) if self.message_count else 0
            self.end_ns = int(meta.end_time) - 1 if self.message_count else 0
            self.ros_distro = meta.ros_distro
            self.topics = {}
            for conn in self._reader.connections:
                qos = tuple(QosProfile.from_yaml_dict(_rosbags_qos_dict(q))
                            for q in getattr(conn.ext, 'offered_qos_profiles', ()))
                prev = self.topics.get(conn.topic)
                count = conn.msgcount + (prev.message_count if prev else 0)
                self.topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype, count, qos,
                                                    conn.digest or '')
        except BaseException:
            self._reader.close()
            raise

    def close(self) -> None:
        if self._reader.is_open:
            self._reader.close()

    def messages(self, wanted: set[str] | None, start_ns: int | None,
                 stop_ns: int | None) -> Iterator[BagMessage]:
        conns = [c for c in self._reader.connections if _match(c.topic, wanted)]
        if not conns:
            return
        for conn, stamp, data in self._reader.messages(conns, start_ns, stop_ns):
            yield BagMessage(conn.topic, conn.msgtype, stamp, bytes(data))


def _rosbags_qos_dict(qos: Any) -> dict[str, Any]:
    def dur(t: Any) -> dict[str, int]:
        return {'sec': t.sec, 'nsec': t.nsec}

    return {
        'history': qos.history.name.lower(), 'depth': qos.depth,
        'reliability': qos.reliability.name.lower(),
        'durability': qos.durability.name.lower(), 'deadline': dur(qos.deadline),
        'lifespan': dur(qos.lifespan), 'liveliness': qos.liveliness.name.lower(),
        'liveliness_lease_duration': dur(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': qos.avoid_ros_namespace_conventions,
    }


_Source = Any  # _McapFile | _RosbagsSource


class BagReader:
    """Read a rosbag2 directory, a bare ``.mcap`` or a bare sqlite3 ``.db3`` bag.

    A directory goes through rosbags' ``Reader``; if its MCAP file lacks a footer (recorder
    killed) the reader falls back to chunk recovery of the storage files that
    ``metadata.yaml`` lists (or, without ``metadata.yaml``, of every ``*.mcap`` in it).

    Attributes:
        path: what was opened.
        storage_identifier: ``mcap`` or ``sqlite3``.
        topics: recorded topics by name.
        message_count: messages readable [-].
        start_time_ns: log time of the first message (0 when empty) [ns].
        end_time_ns: log time of the last message (0 when empty) [ns].
        truncated: True when a storage file had no footer or ended in a partial or corrupt
            record; the messages of every complete chunk before it are still yielded.
        warnings: human-readable notes (truncation, fallbacks).

    Raises:
        BagError: missing path, not a bag, unreadable metadata, corrupt data.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        """Open the bag and read its index (or scan it, when it has none)."""
        self.path = Path(path)
        self.warnings: list[str] = []
        self.storage_identifier = 'mcap'
        self.ros_distro: str | None = None
        self._sources: list[_Source] = []
        try:
            self._open()
        except BagError:
            self.close()
            raise
        except Exception as err:  # noqa: B902 - every library error becomes a BagError
            self.close()
            raise BagError(self.path, f'unreadable bag: {err}') from err
        self.truncated = any(s.truncated for s in self._sources)
        for src in self._sources:
            self.warnings.extend(src.warnings)
        self.topics: dict[str, TopicInfo] = {}
        for src in self._sources:
            for name, info in src.topics.items():
                prev = self.topics.get(name)
                if prev is not None:
                    info = info._replace(message_count=info.message_count + prev.message_count)
                self.topics[name] = info
        counted = [s for s in self._sources if s.message_count]
        self.message_count = sum(s.message_count for s in self._sources)
        self.start_time_ns = min((s.start_ns for s in counted), default=0)
        self.end_time_ns = max((s.end_ns for s in counted), default=0)

    @property
    def duration_ns(self) -> int:
        """Time from the first to the last message [ns]."""
        return self.end_time_ns - self.start_time_ns

    def _open(self) -> None:
        path = self.path
        if not path.exists():
            raise BagError(path, 'no such file or directory')
        if path.is_dir():
            self._open_dir(path)
            return
        with open(path, 'rb') as f:
            head = f.read(16)
        if head.startswith(_MCAP_MAGIC):
            self._sources.append(_McapFile(path))
        elif head.startswith(_SQLITE_MAGIC):
            if path.suffix != '.db3':
                raise BagError(path, 'sqlite3 bag files must end in .db3')
            self.storage_identifier = 'sqlite3'
            self._sources.append(_RosbagsSource(path))
        elif not head:
            raise BagError(path, 'file is empty')
        else:
            raise BagError(path, f'neither an MCAP nor a sqlite3 bag (starts with {head[:8]!r})')

    def _open_dir(self, path: Path) -> None:
        meta_path = path / METADATA_FILE
        if not meta_path.exists():
            files = sorted(path.glob('*.mcap'))
            if not files:
                if sorted(path.glob('*.db3')):
                    raise BagError(path, f'{METADATA_FILE} is missing; open the .db3 directly')
                raise BagError(path, f'no {METADATA_FILE} and no .mcap file: not a bag')
            self.warnings.append(f'{meta_path}: missing; reading {len(files)} .mcap file(s)')
            self._sources.extend(_McapFile(f) for f in files)
            return
        try:
            doc = _load_yaml(meta_path.read_text(encoding='utf-8'))
            info = doc['rosbag2_bagfile_information']
            storage = str(info['storage_identifier'])
            files = [path / Path(p).name for p in info['relative_file_paths']]
        except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
            raise BagError(meta_path, f'unreadable rosbag2 metadata: {err!r}') from err
        self.storage_identifier = storage
        self.ros_distro = info.get('ros_distro')
        if missing := [str(f) for f in files if not f.exists()]:
            raise BagError(path, f'storage files listed in {METADATA_FILE} are missing: '
                                 f'{missing}')
        try:
            self._sources.append(_RosbagsSource(path))
            return
        except Exception as err:  # noqa: B902 - decide below whether to recover
            if storage != 'mcap':
                raise BagError(path, f'unreadable bag: {err}') from err
            first_error = err
        self._sources.extend(_McapFile(f) for f in files)
        if not any(s.truncated for s in self._sources):
            raise BagError(path, f'unreadable bag: {first_error}')
        self.warnings.append(f'{path}: rosbags cannot read it ({first_error}); recovered chunks')

    def messages(self, topics: Iterable[str] | None = None, *, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[BagMessage]:
        """Yield messages in log-time order.

        Args:
            topics: names to keep (leading ``/`` optional); None keeps all.
            start_ns: keep log times >= this [ns].
            stop_ns: keep log times < this [ns].

        Raises:
            BagError: corrupt data found while reading.
        """
        wanted = None if topics is None else {t.lstrip('/') for t in topics}
        streams = [s.messages(wanted, start_ns, stop_ns) for s in self._sources]
        merged = streams[0] if len(streams) == 1 else heapq.merge(
            *streams, key=lambda m: m.log_time_ns)
        try:
            yield from merged
        except BagError:
            raise
        except Exception as err:  # noqa: B902 - every library error becomes a BagError
            raise BagError(self.path, f'corrupt data while reading: {err!r}') from err

    def __iter__(self) -> Iterator[BagMessage]:
        """Yield every message (see :meth:`messages`)."""
        return self.messages()

    def close(self) -> None:
        """Release the storage files. Idempotent."""
        sources, self._sources = self._sources, []
        for src in sources:
            src.close()

    def __enter__(self) -> BagReader:
        """Return self."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close."""
        self.close()


def recover_bag(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> int:
    """Copy every readable message of ``src`` (e.g. truncated) into a new complete bag.

    Topics keep their types, offered QoS and type hashes. Returns the message count.

    Raises:
        BagError: ``src`` unreadable or ``dst`` not creatable.
    """
    with BagReader(src) as reader, BagWriter(dst) as writer:
        for info in reader.topics.values():
            writer.add_topic(info.name, info.type_name,
                             qos_yaml=qos_profiles_to_yaml(info.offered_qos),
                             type_hash=info.type_hash or None)
        count = 0
        for msg in reader.messages():
            writer.write(msg.topic, msg.data, msg.log_time_ns)
            count += 1
        return count

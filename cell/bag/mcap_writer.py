"""The MCAP writer under :class:`cell.bag.BagWriter`: records packed here, chunks on a thread.

The ``mcap`` package is used only to read (test_bag.py checks that writing loads no
``mcap.writer``).
"""

from __future__ import annotations

from collections import defaultdict, deque
import itertools
import os
import struct
import threading
from typing import BinaryIO, Iterable, Mapping, NamedTuple, Sequence
import zlib

from cell.bag.errors import BagError
from cell.bag.mcap_format import (check_compression, COMPRESSION, compress_chunk, MCAP_MAGIC,
                                  OP_ATTACHMENT_INDEX, OP_CHANNEL, OP_CHUNK, OP_CHUNK_INDEX,
                                  OP_DATA_END, OP_FOOTER, OP_HEADER, OP_MESSAGE,
                                  OP_MESSAGE_INDEX, OP_METADATA, OP_METADATA_INDEX, OP_SCHEMA,
                                  OP_STATISTICS, OP_SUMMARY_OFFSET)

CHUNKS_IN_FLIGHT = 3  # closed chunks queued or being written; closing one more waits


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
        return _record(OP_STATISTICS, struct.pack(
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


class McapWriter:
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

    At most ``CHUNKS_IN_FLIGHT`` closed chunks are queued or being written; closing one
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
        check_compression(compression)
        self._stream = stream
        self._chunk_limit = chunk_size
        self._compression = compression
        name_bytes = COMPRESSION[compression].encode()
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
        self._stream.write(MCAP_MAGIC + _record(OP_HEADER, _string(profile) + _string(library)))
        self.complete_bytes = self._stream.tell()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a ``Schema`` record (to the open chunk and the summary); return its id (1, 2, ...).

        Raises:
            BagError: writing a chunk failed (this one or an earlier one).
        """
        schema_id = len(self._schemas) + 1
        record = _record(OP_SCHEMA, struct.pack('<H', schema_id) + _string(name)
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
        record = _record(OP_CHANNEL, struct.pack('<HH', channel_id, schema_id)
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
            pieces += (pack(OP_MESSAGE, 22 + n, cid, sequence, log_time, publish_time), data)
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
        record = _record(OP_METADATA, _string(name) + _string_map(data))
        offset = self.complete_bytes
        self._stream.write(record)
        self.complete_bytes += len(record)
        self.stats.metadata_count += 1
        self._metadata_indexes.append(_record(
            OP_METADATA_INDEX, struct.pack('<QQ', offset, len(record)) + _string(name)))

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
            data_end = _record(OP_DATA_END, struct.pack('<I', 0))
            summary_start = self.complete_bytes + len(data_end)
            groups = ((OP_SCHEMA, self._schemas), (OP_CHANNEL, self._channels),
                      (OP_STATISTICS, [self.stats.record()]),
                      (OP_CHUNK_INDEX, self._chunk_indexes), (OP_ATTACHMENT_INDEX, []),
                      (OP_METADATA_INDEX, self._metadata_indexes))
            blocks, offsets, pos = [], [], summary_start
            for opcode, group in groups:
                block = b''.join(group)
                offsets.append(_record(OP_SUMMARY_OFFSET,
                                       struct.pack('<BQQ', opcode, pos, len(block))))
                blocks.append(block)
                pos += len(block)
            summary = b''.join(blocks + offsets)
            # the footer's CRC covers the summary and the footer up to the CRC
            footer = struct.pack('<BQQQ', OP_FOOTER, 20, summary_start, pos)
            footer += struct.pack('<I', zlib.crc32(footer, zlib.crc32(summary)))
            self._stream.write(data_end + summary + footer + MCAP_MAGIC)
            self.complete_bytes = summary_start + len(summary) + len(footer) + len(MCAP_MAGIC)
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
                while len(self._jobs) >= CHUNKS_IN_FLIGHT and self.error is None:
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
        packed = compress_chunk(self._compression, data)
        name = self._compression_name
        head = self._chunk_head.pack(OP_CHUNK, 40 + len(name) + len(packed), job.start_ns,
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
            record = struct.pack(f'<BQHI{n}Q', OP_MESSAGE_INDEX, 6 + 8 * n, cid, 8 * n, *pairs)
            offsets += (cid, pos)
            pos += len(record)
            records.append(record)
        indexes = b''.join(records)
        stream.write(indexes)
        self._chunk_indexes.append(_record(OP_CHUNK_INDEX, struct.pack(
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

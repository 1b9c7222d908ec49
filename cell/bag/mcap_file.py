"""One ``.mcap`` file read: through its index when it is complete, by recovery when it is not.

A writer killed before it wrote the summary leaves a file without summary and footer;
:class:`McapFile` then walks its records from the start, keeps every complete, CRC-valid
chunk and stops at the first partial or corrupt record (see :mod:`cell.bag`).
"""

from __future__ import annotations

import heapq
import io
import os
from pathlib import Path
import struct
from typing import Any, BinaryIO, Iterator, Mapping, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.reader import SeekingReader
from mcap.records import Channel as McapChannel
from mcap.records import Chunk as McapChunk
from mcap.records import Message as McapMessage
from mcap.records import Schema as McapSchema
from mcap.stream_reader import breakup_chunk
import yaml

from cell.bag.errors import BagError
from cell.bag.mcap_format import (MCAP_MAGIC, OP_CHANNEL, OP_CHUNK, OP_DATA_END, OP_FOOTER,
                                  OP_MESSAGE, OP_SCHEMA)
from cell.bag.recorded import BagMessage, match_topic, TopicInfo
from cell.bag.rosbag2_yaml import INFINITE_NS, parse_qos_profiles


class _ChunkRef(NamedTuple):
    start_ns: int
    end_ns: int
    offset: int
    length: int


class McapFile:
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
        if head != MCAP_MAGIC:
            raise BagError(self.path, f'not an MCAP file (magic {head!r})')
        self._file.seek(max(0, size - 8))
        self._has_footer = size >= 16 + 29 and self._file.read(8) == MCAP_MAGIC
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
            if opcode in (OP_FOOTER, OP_DATA_END):
                complete = True
                break
            if opcode in (OP_SCHEMA, OP_CHANNEL, OP_CHUNK, OP_MESSAGE):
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
        if opcode == OP_CHUNK:
            return breakup_chunk(McapChunk.read(stream), validate_crc=True)
        if opcode == OP_SCHEMA:
            return [McapSchema.read(stream)]
        if opcode == OP_CHANNEL:
            return [McapChannel.read(stream)]
        return [McapMessage.read(stream, len(body))]

    def messages(self, wanted: set[str] | None, start_ns: int | None,
                 stop_ns: int | None) -> Iterator[BagMessage]:
        """Messages in log-time order; each chunk is decoded only when its time comes."""
        if self._indexed is not None:
            names = None if wanted is None else [t for t in self.topics if match_topic(t, wanted)]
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
        cids = {cid for cid, (topic, _t) in self._channels.items() if match_topic(topic, wanted)}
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

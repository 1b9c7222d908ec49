"""The rosbag2 bag writer: a bag directory with ``metadata.yaml`` and one MCAP file.

:class:`BagWriter` writes what ``ros2 bag record -s mcap`` (Jazzy) writes; see :mod:`cell.bag`
for the file's content and its crash safety.
"""

from __future__ import annotations

from dataclasses import dataclass
import os
from pathlib import Path
import time
from typing import Any, BinaryIO, Iterable, Mapping, NamedTuple

import yaml

from cell.bag.errors import BagConfigError, BagError
from cell.bag.mcap_format import check_compression
from cell.bag.mcap_writer import McapWriter
from cell.bag.message_definitions import message_definition, MessageDefinition
from cell.bag.rosbag2_yaml import (dump_yaml, METADATA_FILE, METADATA_VERSION,
                                   parse_qos_profiles, qos_profiles_to_yaml, QosProfile,
                                   ROS_DISTRO)

_LIBRARY = 'leader_follower_cell cell.bag'  # the MCAP header's library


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
        check_compression(self.compression)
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
    chunks are compressed and written on one background thread (:class:`McapWriter`), so a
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
        self._mcap: McapWriter | None = McapWriter(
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
            mcap.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(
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

    def _release(self, file: BinaryIO, mcap: McapWriter, *, check: bool) -> None:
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
        text = dump_yaml(self._metadata())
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

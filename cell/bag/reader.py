"""The bag reader: a rosbag2 directory, a bare ``.mcap`` or a bare sqlite3 ``.db3``.

:class:`BagReader` yields :class:`BagMessage` tuples in log-time order (ties keep file order),
recovering the complete chunks of a truncated MCAP file; :func:`recover_bag` rewrites such a
bag into a complete one.
"""

from __future__ import annotations

import heapq
import os
from pathlib import Path
from typing import Any, Iterable, Iterator

import yaml

from cell.bag.errors import BagError
from cell.bag.mcap_file import McapFile
from cell.bag.mcap_format import MCAP_MAGIC
from cell.bag.recorded import BagMessage, match_topic, TopicInfo
from cell.bag.rosbag2_yaml import load_yaml, METADATA_FILE, qos_profiles_to_yaml, QosProfile
from cell.bag.writer import BagWriter

_SQLITE_MAGIC = b'SQLite format 3\x00'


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
        conns = [c for c in self._reader.connections if match_topic(c.topic, wanted)]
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


_Source = Any  # McapFile | _RosbagsSource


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
        if head.startswith(MCAP_MAGIC):
            self._sources.append(McapFile(path))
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
            self._sources.extend(McapFile(f) for f in files)
            return
        try:
            doc = load_yaml(meta_path.read_text(encoding='utf-8'))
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
        self._sources.extend(McapFile(f) for f in files)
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

"""rosbag2 bags with MCAP storage, written and read without rclpy.

:class:`BagWriter` writes what ``ros2 bag record -s mcap`` (Jazzy) writes: a bag directory
holding ``metadata.yaml`` (``rosbag2_bagfile_information`` version 9) and one ``<name>_0.mcap``
file (profile ``ros2``; one ``ros2msg`` schema per type with every nested definition and the
RIHS01 type hash, both from rosbags' ``Stores.ROS2_JAZZY`` typestore; ``cdr`` channels carrying
``offered_qos_profiles`` and ``topic_type_hash`` metadata; zstd-compressed chunks; the
``rosbag2`` metadata record with the serialized bag metadata). The MCAP records are packed
here (:class:`~cell.bag.mcap_writer.McapWriter`, the bytes ``mcap.writer.Writer`` writes for
the same calls); the ``mcap`` package is used only to read.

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

The modules, one concept each:

- :mod:`cell.bag.writer`: :class:`BagWriter`, the bag directory and its ``metadata.yaml``;
- :mod:`cell.bag.mcap_writer`: the MCAP records it packs and the background chunk writer;
- :mod:`cell.bag.reader`: :class:`BagReader` over rosbags and ``mcap``, :func:`recover_bag`;
- :mod:`cell.bag.mcap_file`: one ``.mcap`` file, read by its index or recovered chunk by chunk;
- :mod:`cell.bag.mcap_format`: the magic, opcodes and chunk compressions both sides share;
- :mod:`cell.bag.rosbag2_yaml`: :class:`QosProfile` and the YAML rosbag2 stores;
- :mod:`cell.bag.message_definitions`: schema text and type hash from rosbags' typestore;
- :mod:`cell.bag.recorded`: :class:`BagMessage` and :class:`TopicInfo`;
- :mod:`cell.bag.errors`: :class:`BagError` and :class:`BagConfigError`.

This package re-exports the names callers use.
"""

from cell.bag.errors import BagConfigError, BagError
from cell.bag.message_definitions import jazzy_typestore, message_definition, MessageDefinition
from cell.bag.reader import BagReader, recover_bag
from cell.bag.recorded import BagMessage, TopicInfo
from cell.bag.rosbag2_yaml import (INFINITE_NS, METADATA_FILE, METADATA_VERSION,
                                   parse_qos_profiles, qos_profiles_to_yaml, QosProfile,
                                   ROS_DISTRO)
from cell.bag.writer import BagWriter, BagWriterConfig, TopicStats

__all__ = [
    'BagConfigError', 'BagError', 'BagMessage', 'BagReader', 'BagWriter', 'BagWriterConfig',
    'INFINITE_NS', 'jazzy_typestore', 'message_definition', 'MessageDefinition',
    'METADATA_FILE', 'METADATA_VERSION', 'parse_qos_profiles', 'qos_profiles_to_yaml',
    'QosProfile', 'recover_bag', 'ROS_DISTRO', 'TopicInfo', 'TopicStats',
]

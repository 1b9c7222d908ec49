"""What the MCAP writer and reader share: the magic, the record opcodes, the chunk compressions.

The opcodes are the MCAP specification's ("Records").
"""

from __future__ import annotations

from cell.bag.errors import BagConfigError

try:
    import lz4.frame
except ImportError:  # (the writer then refuses lz4 chunks)
    lz4 = None
import zstandard

MCAP_MAGIC = b'\x89MCAP0\r\n'
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX = 7
OP_DATA_END = 0x0F
OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX, OP_STATISTICS = 0x08, 0x0A, 0x0B
OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET = 0x0C, 0x0D, 0x0E
COMPRESSION = {'zstd': 'zstd', 'lz4': 'lz4', 'none': ''}  # setting: MCAP chunk compression


def check_compression(compression: str) -> None:
    """Raise :class:`BagConfigError` unless ``compression`` is a chunk compression we can write.

    Raises:
        BagConfigError: unknown compression, or ``lz4`` without the lz4 package.
    """
    if compression not in COMPRESSION:
        raise BagConfigError('compression', compression,
                             f'must be one of {sorted(COMPRESSION)}')
    if compression == 'lz4' and lz4 is None:
        raise BagConfigError('compression', compression, 'needs the lz4 package')


def compress_chunk(compression: str, data: bytes | bytearray) -> bytes | bytearray:
    """A chunk's records compressed with ``compression`` (``none``: ``data`` itself)."""
    if compression == 'zstd':
        return zstandard.compress(data)
    if compression == 'lz4':
        return lz4.frame.compress(data)
    return data

"""The CDR primitives the codecs share: the header, alignment, strings, a bounded reader.

Layout rules (OMG CDR, as in ``rosidl_typesupport_fastrtps``): a 4-byte encapsulation
header (``00 01 00 00`` little endian, ``00 00 00 00`` big endian); primitives aligned to
their size relative to the end of that header; a string is a uint32 length counting the
terminating NUL, then the bytes and the NUL; a sequence is a uint32 count, then its
elements.
"""

from __future__ import annotations

import math
import struct
from typing import Sequence

from cell.conversions import ConversionError

_LE = b'\x00\x01\x00\x00'
_BE = b'\x00\x00\x00\x00'
_HEAD = 4  # encapsulation header; alignment counts from its end


def _pad(offset: int, align: int) -> int:
    """Bytes to add at payload ``offset`` (from the start of the buffer) to align it."""
    return -(offset - _HEAD) % align


def _string(s: str, offset: int) -> bytes:
    """A CDR string at ``offset`` (aligned uint32 length incl. NUL, bytes, NUL)."""
    raw = s.encode()
    return b'\x00' * _pad(offset, 4) + struct.pack('<I', len(raw) + 1) + raw + b'\x00'


class _Reader:
    """Sequential CDR reader with bounds checks (the general, any-layout path)."""

    def __init__(self, buf: bytes, what: str, min_payload: int = 8) -> None:
        if len(buf) < _HEAD + min_payload:
            raise ConversionError(f'{what}: {len(buf)} bytes is too short for a CDR message')
        enc = bytes(buf[:4])
        if enc == _LE:
            self.e = '<'
        elif enc == _BE:
            self.e = '>'
        else:
            raise ConversionError(f'{what}: unknown CDR encapsulation {enc.hex()}')
        self.buf, self.pos, self.what = buf, _HEAD, what

    def _take(self, fmt: str, size: int, align: int) -> tuple:
        self.pos += _pad(self.pos, align)
        end = self.pos + size
        if end > len(self.buf):
            raise ConversionError(f'{self.what}: truncated at byte {self.pos} '
                                  f'(needs {end}, has {len(self.buf)})')
        out = struct.unpack_from(self.e + fmt, self.buf, self.pos)
        self.pos = end
        return out

    def u32(self) -> int:
        return self._take('I', 4, 4)[0]

    def time_ns(self) -> int:
        sec, nsec = self._take('iI', 8, 4)
        return sec * 1_000_000_000 + nsec

    def string(self) -> str:
        n = self.u32()
        if n == 0 or self.pos + n > len(self.buf):
            raise ConversionError(f'{self.what}: bad string length {n} at byte {self.pos}')
        raw = bytes(self.buf[self.pos:self.pos + n - 1])
        self.pos += n
        try:
            return raw.decode()
        except UnicodeDecodeError as exc:
            raise ConversionError(f'{self.what}: string is not UTF-8: {exc}') from None

    def doubles(self, n: int) -> tuple:
        if n > len(self.buf):
            raise ConversionError(f'{self.what}: sequence of {n} doubles exceeds the buffer')
        return self._take(f'{n}d', 8 * n, 8) if n else ()

    def double_seq(self) -> tuple:
        return self.doubles(self.u32())


def _header_names(frame_id: str, names: Sequence[str]
                  ) -> tuple[bytes, list[tuple[int, int, bytes]]]:
    """The constant bytes after a Header's stamp: its frame id, then a string sequence.

    (JointState's name, JointTrajectory's joint_names.) Returns the bytes (alignment gaps
    zero) and their pieces without the gaps, (start, end, bytes) at message offsets.
    """
    mid = b''
    chunks = []
    for item in [frame_id, None, *names]:
        off = _HEAD + 8 + len(mid)
        gap = _pad(off, 4)
        body = struct.pack('<I', len(names)) if item is None else _string(item, off + gap)
        chunks.append((off + gap, off + gap + len(body), body))
        mid += b'\x00' * gap + body
    return mid, chunks


def _finite(values: Sequence[float]) -> bool:
    if math.isfinite(sum(values)):
        return True
    return all(math.isfinite(v) for v in values)  # overflow of finite values is fine

"""sensor_msgs/JointState bytes for one joint-name list (`JointStateCodec`)."""

from __future__ import annotations

import struct
from types import SimpleNamespace
from typing import Sequence

import numpy as np

from cell.cdr.layout import _finite, _HEAD, _header_names, _LE, _pad, _Reader
from cell.conversions import ConversionError, joint_state_arrays, JointArrays


class JointStateCodec:
    """JointState bytes for one joint-name list (the cell's 6 joints, frame id '').

    Args:
        names: the expected joint names, in the order of the arrays.
        frame_id: the header frame id written (and expected by the fast decode path).
    """

    def __init__(self, names: Sequence[str], frame_id: str = '') -> None:
        self.names = list(names)
        n = len(self.names)
        self._n = n
        # the constant part after the stamp: frame id, name count, names; ``_chunks`` are its
        # pieces without the alignment gaps (which other writers may leave uninitialised)
        mid, chunks = _header_names(frame_id, self.names)
        self._chunks = chunks
        self._mid = mid  # frame id + names, constant
        self._mid_end = _HEAD + 8 + len(mid)
        self._structs: dict[tuple[int, int, int], struct.Struct] = {}
        # fast decode: (position, velocity, effort) offsets when all three have n values
        self._fast = self._layout((n, n, n))
        self._fast_len = self._fast.size

    def _layout(self, counts: tuple[int, int, int]) -> struct.Struct:
        st = self._structs.get(counts)
        if st is None:
            fmt = ['<4siI', f'{len(self._mid)}s']
            off = self._mid_end
            for c in counts:
                p = _pad(off, 4)
                fmt.append(f'{p}xI' if p else 'I')
                off += p + 4
                if c:
                    p = _pad(off, 8)
                    fmt.append(f'{p}x{c}d' if p else f'{c}d')
                    off += p + 8 * c
            st = self._structs[counts] = struct.Struct(''.join(fmt))
        return st

    def encode(self, t_ns: int, position: Sequence[float] | np.ndarray | None = None,
               velocity: Sequence[float] | np.ndarray | None = None,
               effort: Sequence[float] | np.ndarray | None = None) -> bytes:
        """Serialized JointState at ``t_ns`` (a field given as None is empty)."""
        t_ns = int(t_ns)
        sec, nsec = t_ns // 1_000_000_000, t_ns % 1_000_000_000
        n = self._n
        shape = (n,)
        if (type(position) is np.ndarray and type(velocity) is np.ndarray
                and type(effort) is np.ndarray
                and position.shape == velocity.shape == effort.shape == shape):
            # the per-tick case: three full arrays, one precompiled layout
            return self._fast.pack(_LE, sec, nsec, self._mid, n, *position.tolist(), n,
                                   *velocity.tolist(), n, *effort.tolist())
        vals = []
        counts = []
        for v in (position, velocity, effort):
            lst = [] if v is None else (v.tolist() if isinstance(v, np.ndarray)
                                        else [float(x) for x in v])
            if lst and len(lst) != n:
                raise ConversionError(f'JointState field has {len(lst)} values, '
                                      f'expected {n}')
            counts.append(len(lst))
            vals.append(lst)
        args = [_LE, sec, nsec, self._mid]
        for c, lst in zip(counts, vals):
            args.append(c)
            args.extend(lst)
        return self._layout(tuple(counts)).pack(*args)

    def decode(self, buf: bytes, *, require: Sequence[str] = ('position', 'velocity')
               ) -> JointArrays:
        """Validated arrays in the codec's joint order (as ``joint_state_arrays``).

        Raises:
            ConversionError: malformed bytes, wrong or missing names, wrong sizes, NaN/inf.
        """
        n = self._n
        if (len(buf) == self._fast_len and buf[:4] == _LE
                and (buf[_HEAD + 8:self._mid_end] == self._mid
                     or all(buf[a:b] == c for a, b, c in self._chunks))):
            vals = self._fast.unpack(buf)[1:]  # sec, nsec, names, then count, values x 3
            if not vals[3] == vals[n + 4] == vals[2 * n + 5] == n:
                return self._decode_general(buf, require)
            data = vals[4:]  # the three fields, separated by their (finite) counts
            if not _finite(data):
                for k, field in enumerate(('position', 'velocity', 'effort')):
                    v = data[k * (n + 1):k * (n + 1) + n]
                    if not _finite(v):
                        raise ConversionError(f'JointState.{field} has non-finite values: '
                                              f'{list(v)}')
            arr = np.array(data)  # one array, the fields are views of it
            return JointArrays(vals[0] * 1_000_000_000 + vals[1], arr[:n], arr[n + 1:2 * n + 1],
                               arr[2 * n + 2:])
        return self._decode_general(buf, require)

    def _decode_general(self, buf: bytes, require: Sequence[str]) -> JointArrays:
        """Any layout: parsed field by field, validated by `joint_state_arrays` itself."""
        r = _Reader(buf, 'JointState')
        t_ns = r.time_ns()
        r.string()  # frame id: not checked (as joint_state_arrays)
        count = r.u32()
        if count > len(buf):
            raise ConversionError(f'JointState: {count} names exceed the buffer')
        names = [r.string() for _ in range(count)]
        stamp = SimpleNamespace(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
        msg = SimpleNamespace(header=SimpleNamespace(stamp=stamp), name=names,
                              position=r.double_seq(), velocity=r.double_seq(),
                              effort=r.double_seq())
        return joint_state_arrays(msg, self.names, require=require)

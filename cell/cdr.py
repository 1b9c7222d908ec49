"""CDR codecs for the per-tick topics: serialized bytes <-> numpy, without message objects.

At 1 kHz the generic path costs more than the control law: here ``deserialize_message`` of
a JointState plus :func:`cell.conversions.joint_state_arrays` takes ~94 us, a PoseStamped
~46 us, building and serializing a JointState ~35 us (``bench/bench_cdr.py``). These codecs
read and write the same bytes (XCDR1, the encapsulation Fast DDS uses for ROS 2 messages)
with one precompiled ``struct`` layout per message shape, so the hot subscriptions take
``raw=True`` bytes and the hot publishers publish bytes. Every encoder's output is
byte-identical to ``rclpy.serialization.serialize_message`` of the equivalent message, and
every decoder agrees with ``deserialize_message`` (``test/test_cdr.py``, the independent
check); anything the fast layouts do not cover (another frame id, joint order or size, big
endian) goes through a general parser with the same validation as
:mod:`cell.conversions`, raising :class:`~cell.conversions.ConversionError`.

Layout rules (OMG CDR, as in ``rosidl_typesupport_fastrtps``): a 4-byte encapsulation
header (``00 01 00 00`` little endian, ``00 00 00 00`` big endian); primitives aligned to
their size relative to the end of that header; a string is a uint32 length counting the
terminating NUL, then the bytes and the NUL; a sequence is a uint32 count, then its
elements.
"""

from __future__ import annotations

import math
import struct
from types import SimpleNamespace
from typing import Sequence

import numpy as np

from cell.conversions import ConversionError, joint_state_arrays, JointArrays, MarkerFields
from cell.core.sync_reference import ToolState
from cell.core.transforms import matrix_to_quat, quat_to_matrix, TransformError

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


def _finite(values: Sequence[float]) -> bool:
    if math.isfinite(sum(values)):
        return True
    return all(math.isfinite(v) for v in values)  # overflow of finite values is fine


# -- sensor_msgs/JointState ----------------------------------------------------------------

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
        mid = b''
        chunks = []
        for piece in ([frame_id], None, self.names):
            for item in ([None] if piece is None else piece):
                off = _HEAD + 8 + len(mid)
                gap = _pad(off, 4)
                body = (struct.pack('<I', n) if item is None
                        else _string(item, off + gap))
                chunks.append((off + gap, off + gap + len(body), body))
                mid += b'\x00' * gap + body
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


# -- geometry_msgs stamped poses, twists, accelerations ------------------------------------

class StampedCodec:
    """PoseStamped (7 doubles) or TwistStamped / AccelStamped (6 doubles) bytes.

    Args:
        n_values: 7 for a pose (position xyz, quaternion xyzw), 6 for a twist or an
            acceleration (linear xyz, angular xyz).
        frame_id: the header frame id written (and expected by the fast path).
        what: the message name for errors.
    """

    def __init__(self, n_values: int, frame_id: str, what: str) -> None:
        self.n, self.what = n_values, what
        self._mid = _string(frame_id, _HEAD + 8)
        off = _HEAD + 8 + len(self._mid)
        p = _pad(off, 8)
        self._struct = struct.Struct(f'<4siI{len(self._mid)}s{p}x{n_values}d')

    def encode(self, t_ns: int, values: Sequence[float]) -> bytes:
        """Serialized message at ``t_ns`` with these ``n_values`` doubles."""
        t_ns = int(t_ns)
        return self._struct.pack(_LE, t_ns // 1_000_000_000, t_ns % 1_000_000_000,
                                 self._mid, *values)

    def encode_parts(self, t_ns: int, first: np.ndarray, second: np.ndarray) -> bytes:
        """Serialized message at ``t_ns`` with the values of two float arrays, in order."""
        t_ns = int(t_ns)
        return self._struct.pack(_LE, t_ns // 1_000_000_000, t_ns % 1_000_000_000,
                                 self._mid, *first.tolist(), *second.tolist())

    def decode(self, buf: bytes) -> tuple[int, tuple]:
        """(stamp [ns], the doubles), finite.

        Raises:
            ConversionError: malformed bytes or non-finite values.
        """
        vals = self._struct.unpack(buf) if len(buf) == self._struct.size else None
        if vals is not None and vals[0] == _LE and vals[3] == self._mid:
            t_ns = vals[1] * 1_000_000_000 + vals[2]
            vals = vals[4:]
        else:
            r = _Reader(buf, self.what)
            t_ns = r.time_ns()
            r.string()
            vals = r.doubles(self.n)
        if not _finite(vals):
            raise ConversionError(f'{self.what} has non-finite values: {list(vals)}')
        return t_ns, vals


POSE = StampedCodec(7, 'world', 'PoseStamped')
TWIST = StampedCodec(6, 'world', 'TwistStamped')
ACCEL = StampedCodec(6, 'world', 'AccelStamped')


def encode_pose(t_ns: int, position: np.ndarray, quat_xyzw: Sequence[float]) -> bytes:
    """Serialized PoseStamped (frame 'world'): a position and a unit quaternion (x, y, z, w)."""
    return POSE.encode_parts(t_ns, np.asarray(position, float), np.asarray(quat_xyzw, float))


def encode_vectors(codec: StampedCodec, t_ns: int, linear: np.ndarray,
                   angular: np.ndarray) -> bytes:
    """Serialized TwistStamped / AccelStamped (frame 'world')."""
    return codec.encode_parts(t_ns, np.asarray(linear, float), np.asarray(angular, float))


def tool_state_bytes(t_ns: int, tool: ToolState,
                     quat_xyzw: np.ndarray | None = None) -> tuple[bytes, bytes, bytes]:
    """The leader's ee_pose / ee_twist / ee_accel bytes of a ToolState (frame 'world').

    ``quat_xyzw``: ``matrix_to_quat(tool.rotation)`` if the caller has it already.
    """
    quat = matrix_to_quat(tool.rotation) if quat_xyzw is None else quat_xyzw
    return (encode_pose(t_ns, tool.position, quat),
            encode_vectors(TWIST, t_ns, tool.linear_velocity, tool.angular_velocity),
            encode_vectors(ACCEL, t_ns, tool.linear_acceleration, tool.angular_acceleration))


def tool_state_from_bytes(pose: bytes, twist: bytes, accel: bytes) -> ToolState:
    """The leader's ToolState from its ee_pose / ee_twist / ee_accel bytes.

    Same result and validation as :func:`cell.conversions.tool_state_from_msgs`.

    Raises:
        ConversionError: malformed bytes, NaN/inf, an unnormalised quaternion.
    """
    _, p = POSE.decode(pose)
    _, tw = TWIST.decode(twist)
    _, ac = ACCEL.decode(accel)
    try:
        R = quat_to_matrix(p[3:])
    except TransformError as exc:
        raise ConversionError(f'pose orientation: {exc}') from exc
    pos, v, w, a, alpha = np.array(p[:3] + tw + ac).reshape(5, 3)  # one array, row views
    return ToolState(pos, R, v, w, a, alpha)


def tool_state_received(tool: ToolState, quat_xyzw: np.ndarray) -> ToolState:
    """What :func:`tool_state_from_bytes` decodes from ``tool_state_bytes(t, tool, quat)``.

    Without the bytes: CDR carries float64 exactly, so only the rotation changes on the
    way, rebuilt from the quaternion sent (``quat_xyzw = matrix_to_quat(tool.rotation)``).
    The vectors are ``tool``'s own arrays, not copies. (For ``cell simulate``, whose
    controller sees the leader through its messages; test_cdr checks the equality.)
    """
    return ToolState(tool.position, quat_to_matrix(tuple(quat_xyzw.tolist())),
                     tool.linear_velocity, tool.angular_velocity, tool.linear_acceleration,
                     tool.angular_acceleration)


def stamp_of(buf: bytes) -> int:
    """Header stamp [ns] of any message that starts with a std_msgs/Header.

    Raises:
        ConversionError: too short or an unknown encapsulation.
    """
    if len(buf) >= _HEAD + 8 and buf[:4] == _LE:  # (per message of the leader: no reader)
        sec, nsec = _STAMP.unpack_from(buf, _HEAD)
        return sec * 1_000_000_000 + nsec
    r = _Reader(buf, 'message')
    return r.time_ns()


# -- rosgraph_msgs/Clock ----------------------------------------------------------------

_CLOCK = struct.Struct('<4siI')
_STAMP = struct.Struct('<iI')


def encode_clock(t_ns: int) -> bytes:
    """Serialized rosgraph_msgs/Clock at ``t_ns`` (``serialize_message(clock_msg(t_ns))``)."""
    t_ns = int(t_ns)
    return _CLOCK.pack(_LE, t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def decode_clock(buf: bytes) -> int:
    """The time [ns] of a serialized rosgraph_msgs/Clock.

    Raises:
        ConversionError: malformed bytes or an unknown encapsulation.
    """
    if len(buf) == _CLOCK.size and buf[:4] == _LE:
        _, sec, nsec = _CLOCK.unpack(buf)
        return sec * 1_000_000_000 + nsec
    r = _Reader(buf, 'Clock', 8)
    return r.time_ns()


# -- std_msgs/Float64MultiArray (the per-step records) -------------------------------------

def encode_float64_array(values: Sequence[float] | np.ndarray) -> bytes:
    """Serialized Float64MultiArray with an empty layout (a ros2_control forward command).

    The bytes of ``serialize_message(Float64MultiArray(data=values))`` (alignment padding
    written as zeros).
    """
    lst = values.tolist() if isinstance(values, np.ndarray) else [float(v) for v in values]
    # layout: no dimensions, data_offset 0; then the data (uint32 count at payload 8,
    # the doubles from payload 16, 8-aligned)
    return struct.pack(f'<4sIIIxxxx{len(lst)}d', _LE, 0, 0, len(lst), *lst)


class ArrayCodec:
    """Float64MultiArray bytes with one dimension whose label names the fields.

    Byte-identical to ``serialize_message(cell.conversions.array_msg(fields, values))``.
    """

    def __init__(self, label: str, size: int) -> None:
        self.size = size
        mid = struct.pack('<I', 1) + _string(label, _HEAD + 4)
        off = _HEAD + len(mid)
        mid += b'\x00' * _pad(off, 4) + struct.pack('<II', size, size)
        off = _HEAD + len(mid)
        mid += b'\x00' * _pad(off, 4) + struct.pack('<I', 0)  # data_offset
        off = _HEAD + len(mid)
        p = _pad(off, 4)
        off += p + 4
        p2 = _pad(off, 8)
        self._struct = struct.Struct(f'<4s{len(mid)}s{p}xI{p2}x{size}d')
        self._mid = mid

    def encode(self, values: Sequence[float] | np.ndarray) -> bytes:
        """Serialized array of ``size`` values."""
        lst = values.tolist() if isinstance(values, np.ndarray) else list(values)
        if len(lst) != self.size:
            raise ConversionError(f'array has {len(lst)} values, expected {self.size}')
        return self._struct.pack(_LE, self._mid, self.size, *lst)


# -- visualization_msgs/MarkerArray (the camera's obstacles) -------------------------------

# Marker action / type constants (visualization_msgs/Marker)
MARKER_ADD, MARKER_DELETE, MARKER_DELETEALL = 0, 2, 3


def _layout(off: int, parts: Sequence[tuple[str, int, int]]) -> tuple[struct.Struct, int]:
    """The struct of consecutive (code, size, alignment) items from payload ``off``; size."""
    pos, fmt = off, ['<']
    for code, size, align in parts:
        p = _pad(pos, align)
        if p:
            fmt.append(f'{p}x')
        fmt.append(code)
        pos += p + size
    return struct.Struct(''.join(fmt)), pos - off


def _string_parts(n: int) -> tuple[tuple[str, int, int], ...]:
    """A string of n bytes: its length (counting the NUL), then the bytes and the NUL."""
    return (('I', 4, 4), (f'{n + 1}s', n + 1, 1))


def _marker_mid(n_points: int) -> tuple[tuple[str, int, int], ...]:
    """A marker from ``id`` to the length of ``text``: n points, the rest empty."""
    points = ((f'{3 * n_points}d', 24 * n_points, 8),) if n_points else ()
    return (('iii', 12, 4), ('7d', 56, 8), ('3d', 24, 8), ('4f', 16, 4), ('iI', 8, 4),
            ('?', 1, 1), ('I', 4, 4), *points, ('I', 4, 4), *_string_parts(0), ('iI', 8, 4),
            *_string_parts(0), *_string_parts(0), ('I', 4, 4), ('I', 4, 4), ('I', 4, 4))


# After ``text``: mesh_resource, mesh_file (empty), mesh_use_embedded_materials
_MARKER_TAIL = (*_string_parts(0), *_string_parts(0), ('I', 4, 4), ('?', 1, 1))
_MARKER_LAYOUTS: dict[tuple[int, ...], tuple[struct.Struct, int]] = {}


def _marker_layout(off: int, n_frame: int, n_ns: int, n_text: int,
                   n_points: int) -> tuple[struct.Struct, int]:
    """The struct of one marker starting at ``off`` (its strings' byte lengths); its end.

    Cached by (off mod 8, lengths): the layout only depends on those.
    """
    key = (off % 8, n_frame, n_ns, n_text, n_points)
    hit = _MARKER_LAYOUTS.get(key)
    if hit is None:
        hit = _MARKER_LAYOUTS[key] = _layout(off, (
            ('iI', 8, 4), *_string_parts(n_frame), *_string_parts(n_ns),
            *_marker_mid(n_points), (f'{n_text + 1}s', n_text + 1, 1), *_MARKER_TAIL))
    return hit[0], off + hit[1]


def encode_marker_array(markers: Sequence[MarkerFields]) -> bytes:
    """Serialized MarkerArray of these markers.

    Deserializes (``rclpy.serialization.deserialize_message``) to the message with these
    fields and every other field at its default (test_cdr.py), at a small fraction of the
    cost of building Marker objects. Alignment padding is written as zeros.
    """
    pieces = [_LE, struct.pack('<I', len(markers))]
    off = _HEAD + 4
    for m in markers:
        frame, ns, text = m.frame_id.encode(), m.ns.encode(), m.text.encode()
        pts = m.points
        st, end = _marker_layout(off, len(frame), len(ns), len(text), len(pts))
        pieces.append(st.pack(
            m.sec, m.nanosec, len(frame) + 1, frame, len(ns) + 1, ns, m.id, m.type, m.action,
            *m.position, *m.orientation, *m.scale, *m.color, 0, 0, False, len(pts),
            *(c for p in pts for c in p), 0,
            1, b'', 0, 0, 1, b'', 1, b'', 0, 0, len(text) + 1, text, 1, b'', 1, b'', 0, False))
        off = end
    return b''.join(pieces)


class _MarkerReader(_Reader):
    """The MarkerArray parts of the general reader."""

    def i32s(self, n: int) -> tuple:
        return self._take(f'{n}i', 4 * n, 4)

    def f32s(self, n: int) -> tuple:
        return self._take(f'{n}f', 4 * n, 4)

    def skip_seq(self, elem_size: int, align: int) -> None:
        """Skip a sequence of fixed-size elements (count, then count elements)."""
        n = self.u32()
        if n:
            self.pos += _pad(self.pos, align)
            end = self.pos + n * elem_size
            if end > len(self.buf):
                raise ConversionError(f'{self.what}: sequence of {n} elements at byte '
                                      f'{self.pos} exceeds the buffer')
            self.pos = end

    def flag(self) -> None:
        self._take('?', 1, 1)


# From ``id`` to the length of ``text``, every sequence and string between them empty
_MARKER_MID = _marker_mid(0)
_MIDS = [_layout(_HEAD + k, _MARKER_MID) for k in range(8)]
_TAILS = [_layout(_HEAD + k, _MARKER_TAIL) for k in range(8)]
_U32 = struct.Struct('<I')
_STAMP_FRAME = struct.Struct('<iII')


def _fast_marker(buf: bytes, off: int) -> tuple[MarkerFields, int] | None:
    """One marker at ``off`` if its optional parts are empty (what the cell sends); its end.

    None when it is not that shape (the general parser reads it then).
    """
    a = off + _pad(off, 4)
    sec, nanosec, n_frame = _STAMP_FRAME.unpack_from(buf, a)
    q = a + 12 + n_frame
    frame = buf[a + 12:q - 1]
    q += _pad(q, 4)
    if n_frame == 0 or q + 4 > len(buf):
        return None
    (n_ns,) = _U32.unpack_from(buf, q)
    ns_at = q + 4
    q = ns_at + n_ns
    if n_ns == 0:
        return None
    st, size = _MIDS[(q - _HEAD) % 8]
    if q + size > len(buf):
        return None
    v = st.unpack_from(buf, q)
    # v: 0-2 id type action, 3-9 pose, 10-12 scale, 13-16 color, 17-18 lifetime, 19 locked,
    # 20 points, 21 colors, 22-23 texture_resource, 24-25 texture stamp, 26-27 its frame,
    # 28-29 format, 30 texture data, 31 uv coordinates, 32 text length
    if (v[20] or v[21] or v[22] != 1 or v[26] != 1 or v[28] != 1 or v[30] or v[31]
            or v[32] == 0):
        return None
    q += size
    text_end = q + v[32]
    st, size = _TAILS[(text_end - _HEAD) % 8]
    if text_end + size > len(buf):
        return None
    t = st.unpack_from(buf, text_end)
    if t[0] != 1 or t[2] != 1 or t[4]:
        return None
    try:
        fields = MarkerFields(sec, nanosec, frame.decode(), buf[ns_at:ns_at + n_ns - 1].decode(),
                              v[0], v[1], v[2], v[3:6], v[6:10], v[10:13], v[13:17],
                              buf[q:text_end - 1].decode())
    except UnicodeDecodeError:
        return None
    return fields, text_end + size


def _general_marker(r: _MarkerReader) -> MarkerFields:
    """One marker at the reader's position, any content (the parts not recorded skipped)."""
    sec, nanosec = r.i32s(2)
    frame = r.string()
    ns = r.string()
    mid, mtype, action = r.i32s(3)
    pose = r.doubles(7)
    scale = r.doubles(3)
    color = r.f32s(4)
    r.i32s(2)                 # lifetime
    r.flag()                  # frame_locked
    flat = r.doubles(3 * r.u32())  # points
    points = tuple(flat[i:i + 3] for i in range(0, len(flat), 3))
    r.skip_seq(16, 4)         # colors
    r.string()                # texture_resource
    r.i32s(2)                 # texture.header.stamp
    r.string()                # texture.header.frame_id
    r.string()                # texture.format
    r.skip_seq(1, 1)          # texture.data
    r.skip_seq(8, 4)          # uv_coordinates
    text = r.string()
    r.string()                # mesh_resource
    r.string()                # mesh_file.filename
    r.skip_seq(1, 1)          # mesh_file.data
    r.flag()                  # mesh_use_embedded_materials
    return MarkerFields(sec, nanosec & 0xFFFFFFFF, frame, ns, mid, mtype, action, pose[:3],
                        pose[3:], scale, color, text, points)


def decode_marker_array(buf: bytes) -> list[MarkerFields]:
    """The markers of a serialized MarkerArray (any content; see :class:`MarkerFields`).

    Markers shaped as the cell sends them (no points, colours, texture or mesh) are read
    with precompiled layouts, any other through the general parser.

    Raises:
        ConversionError: malformed or truncated bytes, an unknown encapsulation.
    """
    r = _MarkerReader(buf, 'MarkerArray', 4)  # (an empty array is its count alone)
    n = r.u32()
    if n > len(buf):
        raise ConversionError(f'MarkerArray: {n} markers exceed the buffer')
    fast = r.e == '<'
    out = []
    for _ in range(n):
        hit = _fast_marker(buf, r.pos) if fast and r.pos + 16 <= len(buf) else None
        if hit is None:
            out.append(_general_marker(r))
        else:
            out.append(hit[0])
            r.pos = hit[1]
    return out

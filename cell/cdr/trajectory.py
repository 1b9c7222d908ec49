"""trajectory_msgs/JointTrajectory bytes of one point: a joint state with its q̈ (`MotionCodec`).

The leader's one message per tick (``leader/state``): header.stamp = t_k, ``joint_names``
the arm's six, one point with positions q, velocities q̇, accelerations q̈ (the step's, over
[t_k, t_k + dt]) and effort (the motor torque), ``time_from_start`` 0 (the point is the state
at the stamp). sensor_msgs/JointState has no accelerations; JointTrajectoryPoint is ROS's
standard vector of all four per joint, with a stamp in the trajectory's header.

Joints are matched by name as in :func:`cell.conversions.joint_state_arrays` (any order,
among others). A message with another number of points or a non-zero ``time_from_start`` is
rejected (it is not one state); positions and velocities must be finite, one per name;
accelerations that are missing or not finite are reported, not raised
(``JointMotion.acceleration`` None with ``acceleration_error``): the joint state is still
valid, only the tool acceleration derived from it is not (the controller's
``rejected_leader_tool``).
"""

from __future__ import annotations

import math
import struct
from types import SimpleNamespace
from typing import NamedTuple, Sequence

import numpy as np

from cell.cdr.layout import _finite, _HEAD, _header_names, _LE, _pad, _Reader
from cell.conversions import ConversionError, joint_state_arrays

_WHAT = 'JointTrajectory'


class JointMotion(NamedTuple):
    """A one-point JointTrajectory as arrays in the codec's joint order.

    acceleration: None when the message's accelerations are missing or not finite
    (``acceleration_error`` says how); else the (n,) array.
    """

    stamp_ns: int
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray | None
    effort: np.ndarray
    acceleration_error: str = ''


class MotionCodec:
    """One-point JointTrajectory bytes for one joint-name list (frame id '').

    Args:
        names: the expected joint names, in the order of the arrays.
        frame_id: the header frame id written (and expected by the fast decode path).
    """

    def __init__(self, names: Sequence[str], frame_id: str = '') -> None:
        self.names = list(names)
        n = self._n = len(self.names)
        mid, _ = _header_names(frame_id, self.names)
        self._mid = mid  # frame id, name count, names: constant
        fmt = ['<4siI', f'{len(mid)}s']
        off = _HEAD + 8 + len(mid)
        p = _pad(off, 4)
        fmt.append(f'{p}xI' if p else 'I')  # the point count
        off += p + 4
        for _ in range(4):  # positions, velocities, accelerations, effort
            p = _pad(off, 4)
            fmt.append(f'{p}xI' if p else 'I')
            off += p + 4
            p = _pad(off, 8)
            fmt.append(f'{p}x{n}d' if p else f'{n}d')
            off += p + 8 * n
        p = _pad(off, 4)
        fmt.append(f'{p}xiI' if p else 'iI')  # time_from_start
        self._fast = struct.Struct(''.join(fmt))

    def encode(self, t_ns: int, position: np.ndarray, velocity: np.ndarray,
               acceleration: np.ndarray, effort: np.ndarray) -> bytes:
        """Serialized one-point JointTrajectory at ``t_ns`` (four arrays of n values)."""
        t_ns = int(t_ns)
        n = self._n
        arrays = [np.asarray(a, dtype=float).reshape(-1) for a in
                  (position, velocity, acceleration, effort)]
        for field, a in zip(('positions', 'velocities', 'accelerations', 'effort'), arrays):
            if a.shape != (n,):
                raise ConversionError(f'{_WHAT} point {field} has {a.size} values, '
                                      f'expected {n}')
        args = [_LE, t_ns // 1_000_000_000, t_ns % 1_000_000_000, self._mid, 1]
        for a in arrays:
            args.append(n)
            args.extend(a.tolist())
        args.extend((0, 0))
        return self._fast.pack(*args)

    def decode(self, buf: bytes) -> JointMotion:
        """Validated arrays in the codec's joint order (module docstring).

        Raises:
            ConversionError: malformed bytes, not one point, a non-zero time_from_start,
                wrong or missing names, wrong sizes, non-finite positions/velocities/effort.
        """
        n = self._n
        if (len(buf) == self._fast.size and buf[:4] == _LE
                and buf[_HEAD + 8:_HEAD + 8 + len(self._mid)] == self._mid):
            vals = self._fast.unpack(buf)
            # encapsulation, sec, nsec, names, point count, then count + values x 4, tfs
            counts = vals[5], vals[6 + n], vals[7 + 2 * n], vals[8 + 3 * n]
            if vals[4] == 1 and counts == (n, n, n, n):
                data = vals[5:9 + 4 * n]
                arr = np.array(data)  # one array, the fields are views of it
                fields = [arr[k * (n + 1) + 1:(k + 1) * (n + 1)] for k in range(4)]
                return self._checked(vals[1] * 1_000_000_000 + vals[2], fields, vals[-2:],
                                     _finite(data))
        return self._decode_general(buf)

    def _checked(self, t_ns: int, fields: list, tfs: tuple, all_finite: bool) -> JointMotion:
        if tfs != (0, 0):
            raise ConversionError(f'{_WHAT} point time_from_start is {tfs[0]} s {tfs[1]} ns, '
                                  'expected 0 (a state at header.stamp)')
        pos, vel, acc, eff = fields
        err = ''
        if not all_finite:
            for field, v in (('positions', pos), ('velocities', vel), ('effort', eff)):
                if not np.all(np.isfinite(v)):
                    raise ConversionError(f'{_WHAT} point {field} has non-finite values: '
                                          f'{v.tolist()}')
            if not np.all(np.isfinite(acc)):
                err = f'{_WHAT} point accelerations has non-finite values: {acc.tolist()}'
                acc = None
        return JointMotion(t_ns, pos, vel, acc, eff, err)

    def _decode_general(self, buf: bytes) -> JointMotion:
        """Any layout: parsed field by field, names matched as joint_state_arrays does."""
        r = _Reader(buf, _WHAT)
        t_ns = r.time_ns()
        r.string()  # frame id: not checked (as joint_state_arrays)
        count = r.u32()
        if count > len(buf):
            raise ConversionError(f'{_WHAT}: {count} joint names exceed the buffer')
        names = [r.string() for _ in range(count)]
        points = r.u32()
        if points != 1:
            raise ConversionError(f'{_WHAT} has {points} points, expected 1 (the state at '
                                  'header.stamp)')
        pos, vel, acc, eff = (r.double_seq() for _ in range(4))
        tfs = r._take('iI', 8, 4)
        stamp = SimpleNamespace(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
        msg = SimpleNamespace(header=SimpleNamespace(stamp=stamp), name=names, position=pos,
                              velocity=vel, effort=eff)
        try:
            arrays = joint_state_arrays(msg, self.names)
        except ConversionError as exc:  # (named after the trajectory's fields)
            raise ConversionError(str(exc).replace('JointState joint names', f'{_WHAT} '
                                                   'joint_names')
                                  .replace('JointState.position', f'{_WHAT} point positions')
                                  .replace('JointState.velocity', f'{_WHAT} point velocities')
                                  .replace('JointState.effort', f'{_WHAT} point effort')
                                  ) from None
        index = {name: i for i, name in enumerate(names)}
        if len(acc) != len(names):
            return JointMotion(t_ns, arrays.position, arrays.velocity, None, arrays.effort,
                               f'{_WHAT} point accelerations has {len(acc)} values, expected '
                               f'{len(names)} (one per name)')
        picked = np.array([acc[index[j]] for j in self.names])
        return self._checked(t_ns, [arrays.position, arrays.velocity, picked, arrays.effort],
                             tfs, all(math.isfinite(x) for x in picked))

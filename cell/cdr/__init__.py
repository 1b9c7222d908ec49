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

The package, one module per message family: `layout` (the CDR primitives: header, alignment,
strings, the bounded reader), `joint_state`, `stamped` (poses, twists, accelerations, the
leader's tool state, any header's stamp), `clock`, `arrays` (Float64MultiArray), `markers`
(MarkerArray) and `trajectory` (the leader's one-point JointTrajectory: q, q̇, q̈, torque).
Every public name is importable from `cell.cdr` itself, as before the split.
"""

from __future__ import annotations

from cell.cdr.arrays import ArrayCodec, encode_float64_array
from cell.cdr.clock import decode_clock, encode_clock
from cell.cdr.joint_state import JointStateCodec
from cell.cdr.markers import (decode_marker_array, encode_marker_array, MARKER_ADD,
                              MARKER_DELETE, MARKER_DELETEALL)
from cell.cdr.stamped import (ACCEL, encode_pose, encode_vectors, POSE, stamp_of, StampedCodec,
                              tool_state_bytes, tool_state_from_bytes, tool_state_received,
                              TWIST)
from cell.cdr.trajectory import JointMotion, MotionCodec

__all__ = [
    'ArrayCodec', 'encode_float64_array', 'decode_clock', 'encode_clock', 'JointStateCodec',
    'decode_marker_array', 'encode_marker_array', 'MARKER_ADD', 'MARKER_DELETE',
    'MARKER_DELETEALL', 'ACCEL', 'encode_pose', 'encode_vectors', 'POSE', 'stamp_of',
    'StampedCodec', 'tool_state_bytes', 'tool_state_from_bytes', 'tool_state_received', 'TWIST',
    'JointMotion', 'MotionCodec',
]

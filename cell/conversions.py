"""Message <-> core conversions of the cell package (the only place that knows both).

Obstacles travel on ``camera/obstacles`` as a ``visualization_msgs/MarkerArray`` with the
encoding of DESIGN.md section 1, specified in ``docs/obstacle_encoding.md`` and implemented as
plain dicts in :mod:`cell.core.obstacles` (:func:`~cell.core.obstacles.encode_marker_fields`,
:func:`~cell.core.obstacles.decode_marker_fields`). This module only moves those fields into
and out of the ROS messages. It also converts the state topics (joint states, the leader's
tool pose/twist/acceleration, clock, the array-valued records, diagnostics), validating
what it reads: wrong names or sizes, NaN/inf and unnormalised quaternions raise
:class:`ConversionError`.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
import numpy as np
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray

from cell.core.obstacles import (
    Obstacle, ObstacleSpecError, ObstacleState, decode_marker_fields, encode_marker_fields)
from cell.core.observation import ObstacleObservation
from cell.core.records import layout_label, parse_label
from cell.core.sync_reference import ToolState
from cell.core.transforms import matrix_to_quat, quat_to_matrix, TransformError

# Display colour of obstacle markers (not decoded).
OBSTACLE_COLOR_RGBA = (0.9, 0.4, 0.1, 0.6)


def stamp_to_seconds(stamp: Time) -> float:
    """``builtin_interfaces/Time`` -> seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def seconds_to_stamp(t_s: float) -> Time:
    """Seconds -> ``builtin_interfaces/Time`` (t_s >= 0, finite)."""
    if not math.isfinite(t_s) or t_s < 0.0:
        raise ObstacleSpecError('stamp', 'must be a finite time >= 0', t_s)
    sec = int(math.floor(t_s))
    nanosec = int(round((t_s - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return Time(sec=sec, nanosec=nanosec)


class MarkerFields(NamedTuple):
    """The fields of one visualization_msgs/Marker that the cell reads or writes.

    Attributes:
        sec, nanosec: ``header.stamp``.
        frame_id: ``header.frame_id``.
        ns, id, type, action: as in the message.
        position: ``pose.position`` (x, y, z).
        orientation: ``pose.orientation`` (x, y, z, w).
        scale: (x, y, z).
        color: (r, g, b, a) (float32 on the wire).
        text: ``text``.
        points: ``points`` as (x, y, z) tuples (line lists: capsules, closest points).

    Encoded with every other field empty or zero (lifetime 0, no colours, texture or mesh);
    decoded from any Marker, the other fields skipped (bounds-checked).
    """

    sec: int
    nanosec: int
    frame_id: str
    ns: str
    id: int
    type: int
    action: int
    position: tuple
    orientation: tuple
    scale: tuple
    color: tuple
    text: str
    points: tuple = ()


def marker_record(marker: Marker) -> MarkerFields:
    """The :class:`MarkerFields` of a Marker message."""
    h, p, q, sc, c = marker.header, marker.pose.position, marker.pose.orientation, \
        marker.scale, marker.color
    return MarkerFields(int(h.stamp.sec), int(h.stamp.nanosec), h.frame_id, marker.ns,
                        int(marker.id), int(marker.type), int(marker.action), (p.x, p.y, p.z),
                        (q.x, q.y, q.z, q.w), (sc.x, sc.y, sc.z), (c.r, c.g, c.b, c.a),
                        marker.text, tuple((pt.x, pt.y, pt.z) for pt in marker.points))


def observation_record(obstacle: Obstacle, obs: ObstacleObservation,
                       frame_id: str = 'world') -> MarkerFields:
    """:func:`observation_to_marker` as plain fields (for :func:`cell.cdr.encode_marker_array`)."""
    state = ObstacleState(obs.pose[:3, 3], obs.pose[:3, :3], _Z3, _Z3, _Z3, _Z3)
    fields = encode_marker_fields(obstacle, state)
    stamp = seconds_to_stamp(float(obs.stamp_s))
    return MarkerFields(stamp.sec, stamp.nanosec, frame_id, fields['ns'], int(fields['id']),
                        int(fields['type']), Marker.ADD, tuple(fields['position']),
                        tuple(fields['orientation']), tuple(fields['scale']),
                        OBSTACLE_COLOR_RGBA, fields['text'])


def obstacle_to_marker(obstacle: Obstacle, state: ObstacleState, stamp: Time | float,
                       frame_id: str = 'world') -> Marker:
    """Encode one obstacle at one state as a Marker (action ADD).

    Args:
        obstacle: the obstacle (id, name, shape).
        state: its state at capture time (pose used; twist not encoded).
        stamp: capture time, a ``Time`` or seconds.
        frame_id: ``header.frame_id``.

    Returns:
        the marker, ``header.stamp`` = capture time.
    """
    fields = encode_marker_fields(obstacle, state)
    m = Marker()
    m.header.frame_id = frame_id
    m.header.stamp = stamp if isinstance(stamp, Time) else seconds_to_stamp(float(stamp))
    m.ns = fields['ns']
    m.id = int(fields['id'])
    m.type = int(fields['type'])
    m.action = Marker.ADD
    px, py, pz = fields['position']
    m.pose.position.x, m.pose.position.y, m.pose.position.z = px, py, pz
    qx, qy, qz, qw = fields['orientation']
    m.pose.orientation.x, m.pose.orientation.y = qx, qy
    m.pose.orientation.z, m.pose.orientation.w = qz, qw
    sx, sy, sz = fields['scale']
    m.scale.x, m.scale.y, m.scale.z = sx, sy, sz
    m.color.r, m.color.g, m.color.b, m.color.a = OBSTACLE_COLOR_RGBA
    m.text = fields['text']
    return m


_Z3 = np.zeros(3)


def observation_to_marker(obstacle: Obstacle, obs: ObstacleObservation,
                          frame_id: str = 'world') -> Marker:
    """Encode a camera observation (its measured pose, capture stamp) as a Marker.

    Args:
        obstacle: the obstacle seen (for its name and shape; `obs.id` must be its id).
        obs: what the camera measured.
        frame_id: ``header.frame_id``.
    """
    state = ObstacleState(obs.pose[:3, 3], obs.pose[:3, :3], _Z3, _Z3, _Z3, _Z3)
    return obstacle_to_marker(obstacle, state, obs.stamp_s, frame_id)


def obstacles_to_marker_array(obstacles: Sequence[Obstacle], states: Sequence[ObstacleState],
                              stamp: Time | float, frame_id: str = 'world') -> MarkerArray:
    """All obstacles of one camera frame as one MarkerArray (same stamp)."""
    if len(obstacles) != len(states):
        raise ObstacleSpecError('states', f'must have one entry per obstacle '
                                f'({len(obstacles)})', len(states))
    out = MarkerArray()
    out.markers = [obstacle_to_marker(o, s, stamp, frame_id) for o, s in zip(obstacles, states)]
    return out


def markers_to_obstacles(msg: MarkerArray, frame_id: str | None = 'world'
                         ) -> list[ObstacleObservation]:
    """Decode a camera MarkerArray into obstacles.

    ``DELETE`` and ``DELETEALL`` markers carry no obstacle and are skipped (the camera
    publishes every obstacle in every frame).

    Args:
        msg: the MarkerArray.
        frame_id: required ``header.frame_id`` of every marker (None: accept any).

    Returns:
        list of :class:`ObstacleObservation` ``(id, shape, pose, stamp_s)``, in message order.

    Raises:
        ObstacleSpecError: bad type, scale <= 0, NaN/inf, unnormalised quaternion, bad JSON
            ``text``, wrong frame, negative or duplicate id; the message names the marker,
            e.g. ``markers[3] (ns 'sphere/ball', id 7).scale[0] must be > 0, got -0.2``.
    """
    return obstacles_from_records([marker_record(m) for m in msg.markers], frame_id)


def obstacles_from_records(markers: Sequence[MarkerFields], frame_id: str | None = 'world'
                           ) -> list[ObstacleObservation]:
    """Decode camera markers given as :class:`MarkerFields` into obstacles.

    :func:`markers_to_obstacles` for e.g. :func:`cell.cdr.decode_marker_array` of a
    MarkerArray's bytes: the same rules, results and errors.
    """
    out: list[ObstacleObservation] = []
    seen: dict[int, int] = {}
    for i, marker in enumerate(markers):
        if marker.action in (Marker.DELETE, Marker.DELETEALL):
            continue
        path = f'markers[{i}] (ns {marker.ns!r}, id {marker.id})'
        if marker.action != Marker.ADD:
            raise ObstacleSpecError(f'{path}.action', 'must be ADD, DELETE or DELETEALL',
                                    marker.action)
        if frame_id is not None and marker.frame_id != frame_id:
            raise ObstacleSpecError(f'{path}.header.frame_id', f'must be {frame_id!r}',
                                    marker.frame_id)
        if marker.id < 0:
            raise ObstacleSpecError(f'{path}.id', 'must be >= 0', marker.id)
        if marker.id in seen:
            raise ObstacleSpecError(f'{path}.id', f'duplicates markers[{seen[marker.id]}]',
                                    marker.id)
        seen[marker.id] = i
        shape, pose = decode_marker_fields(
            {'type': marker.type, 'ns': marker.ns, 'id': marker.id,
             'position': marker.position, 'orientation': marker.orientation,
             'scale': marker.scale, 'text': marker.text}, path)
        out.append(ObstacleObservation(marker.id, shape, pose,
                                       float(marker.sec) + 1e-9 * float(marker.nanosec)))
    return out


# -- state topics -------------------------------------------------------------------------

WORLD_FRAME = 'world'


class ConversionError(ValueError):
    """A message is malformed: wrong size or names, NaN/inf, bad quaternion."""


# -- time -------------------------------------------------------------------------------

def time_msg(t_ns: int) -> Time:
    """builtin_interfaces/Time from integer nanoseconds."""
    t_ns = int(t_ns)
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def stamp_ns(stamp: Time) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def clock_msg(t_ns: int) -> Clock:
    """rosgraph_msgs/Clock at t_ns."""
    return Clock(clock=time_msg(t_ns))


# -- joint states and commands ----------------------------------------------------------

class JointArrays(NamedTuple):
    """A JointState as arrays, reordered to the expected joint names."""

    stamp_ns: int
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


def joint_state_msg(t_ns: int, names: Sequence[str], position: np.ndarray | None = None,
                    velocity: np.ndarray | None = None,
                    effort: np.ndarray | None = None) -> JointState:
    """sensor_msgs/JointState (empty arrays for the fields not given)."""
    msg = JointState()
    msg.header.stamp = time_msg(t_ns)
    msg.name = list(names)
    msg.position = [] if position is None else np.asarray(position, float).tolist()
    msg.velocity = [] if velocity is None else np.asarray(velocity, float).tolist()
    msg.effort = [] if effort is None else np.asarray(effort, float).tolist()
    return msg


def joint_state_arrays(msg: JointState, names: Sequence[str], *,
                       require: Sequence[str] = ('position', 'velocity')) -> JointArrays:
    """Validate a JointState against the expected joint names and return arrays.

    Joints are matched by name: they may come in any order and among other joints (a
    superset: one ``joint_state_broadcaster`` for two arms publishes both arms' joints in one
    message; the extra joints are ignored, their values unchecked). Each field in `require`
    must have one value per name in the message, finite for the expected joints; other
    fields may be empty (then zeros).

    Raises:
        ConversionError: an expected name missing, a name repeated, wrong sizes, NaN/inf.
    """
    n = len(names)
    got = list(msg.name)
    index: dict[str, int] = {}
    for i, name in enumerate(got):
        if name in index:
            raise ConversionError(f'JointState joint names list {name!r} twice: {got}')
        index[name] = i
    missing = [j for j in names if j not in index]
    if missing:
        raise ConversionError(f'JointState joint names lack {missing} (has {got}, '
                              f'expected {list(names)})')
    m = len(got)
    order = [index[j] for j in names]
    out = []
    for field in ('position', 'velocity', 'effort'):
        values = np.asarray(getattr(msg, field), dtype=float)
        if len(values) == 0 and field not in require:
            out.append(np.zeros(n))
            continue
        if len(values) != m:
            raise ConversionError(f'JointState.{field} has {len(values)} values, expected {m} '
                                  f'(one per name)')
        picked = values[order]
        if not np.all(np.isfinite(picked)):
            raise ConversionError(f'JointState.{field} has non-finite values: {picked}')
        out.append(picked)
    return JointArrays(stamp_ns(msg.header.stamp), *out)


# -- tool state -------------------------------------------------------------------------

def pose_msg(t_ns: int, position: np.ndarray, rotation: np.ndarray,
             frame_id: str = WORLD_FRAME) -> PoseStamped:
    """geometry_msgs/PoseStamped from a position and a rotation matrix."""
    msg = PoseStamped()
    msg.header.stamp = time_msg(t_ns)
    msg.header.frame_id = frame_id
    p, q = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = (float(x) for x in position)
    q.x, q.y, q.z, q.w = (float(x) for x in matrix_to_quat(rotation))
    return msg


def _linear_angular(cls: type, field: str, t_ns: int, linear: np.ndarray,
                    angular: np.ndarray, frame_id: str):
    """A stamped message whose `field` holds a (linear, angular) pair of Vector3."""
    msg = cls()
    msg.header.stamp = time_msg(t_ns)
    msg.header.frame_id = frame_id
    body = getattr(msg, field)
    for vec, values in ((body.linear, linear), (body.angular, angular)):
        vec.x, vec.y, vec.z = (float(x) for x in values)
    return msg


def twist_msg(t_ns: int, linear: np.ndarray, angular: np.ndarray,
              frame_id: str = WORLD_FRAME) -> TwistStamped:
    """geometry_msgs/TwistStamped."""
    return _linear_angular(TwistStamped, 'twist', t_ns, linear, angular, frame_id)


def accel_msg(t_ns: int, linear: np.ndarray, angular: np.ndarray,
              frame_id: str = WORLD_FRAME) -> AccelStamped:
    """geometry_msgs/AccelStamped."""
    return _linear_angular(AccelStamped, 'accel', t_ns, linear, angular, frame_id)


def _vec3(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=float)


def pose_arrays(msg: PoseStamped) -> tuple[np.ndarray, np.ndarray]:
    """(position, rotation) of a PoseStamped; rejects NaN and unnormalised quaternions."""
    p = _vec3(msg.pose.position)
    o = msg.pose.orientation
    if not np.all(np.isfinite(p)):
        raise ConversionError(f'pose position is not finite: {p}')
    try:
        R = quat_to_matrix(np.array([o.x, o.y, o.z, o.w], dtype=float))
    except TransformError as exc:
        raise ConversionError(f'pose orientation: {exc}') from exc
    return p, R


def tool_state_from_msgs(pose: PoseStamped, twist: TwistStamped,
                         accel: AccelStamped) -> ToolState:
    """Build the leader's ToolState from its ee_pose / ee_twist / ee_accel messages."""
    p, R = pose_arrays(pose)
    vals = [_vec3(twist.twist.linear), _vec3(twist.twist.angular),
            _vec3(accel.accel.linear), _vec3(accel.accel.angular)]
    for v in vals:
        if not np.all(np.isfinite(v)):
            raise ConversionError(f'leader twist/accel has non-finite values: {v}')
    return ToolState(p, R, *vals)


# -- arrays and diagnostics -------------------------------------------------------------

def array_msg(fields: Sequence[str], values: np.ndarray) -> Float64MultiArray:
    """Float64MultiArray whose single dimension's label names the fields."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=layout_label(fields), size=len(fields),
                                          stride=len(fields))]
    msg.data = np.asarray(values, dtype=float).tolist()
    return msg


def array_fields(msg: Float64MultiArray) -> dict[str, float]:
    """Field name -> value of an array message made by array_msg."""
    names = parse_label(msg.layout.dim[0].label) if msg.layout.dim else []
    return dict(zip(names, msg.data))


def diagnostic_msg(t_ns: int, name: str, hardware_id: str, level: int, message: str,
                   values: dict[str, object]) -> DiagnosticArray:
    """diagnostic_msgs/DiagnosticArray with one status (level: 0 OK, 1 WARN, 2 ERROR)."""
    arr = DiagnosticArray()
    arr.header.stamp = time_msg(t_ns)
    st = DiagnosticStatus(level=bytes([level]), name=name, message=message,
                          hardware_id=hardware_id)
    st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    arr.status = [st]
    return arr

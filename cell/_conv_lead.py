"""Messages <-> numpy for the cell's state topics (merged into cell.conversions)."""

from __future__ import annotations

from typing import NamedTuple, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
import numpy as np
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from cell.core.records import layout_label, parse_label
from cell.core.sync_reference import ToolState
from cell.core.transforms import matrix_to_quat, quat_to_matrix, TransformError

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

    Joints may come in any order (reordered by name). Each field in `require` must have
    one finite value per joint; other fields may be empty (then zeros).

    Raises:
        ConversionError: wrong or missing names, wrong sizes, NaN/inf values.
    """
    n = len(names)
    got = list(msg.name)
    if sorted(got) != sorted(names) or len(got) != n:
        raise ConversionError(f'joint names {got} do not match the expected {list(names)}')
    order = [got.index(j) for j in names]
    out = []
    for field in ('position', 'velocity', 'effort'):
        values = np.asarray(getattr(msg, field), dtype=float)
        if len(values) == 0 and field not in require:
            out.append(np.zeros(n))
            continue
        if len(values) != n:
            raise ConversionError(f'JointState.{field} has {len(values)} values, expected {n}')
        if not np.all(np.isfinite(values)):
            raise ConversionError(f'JointState.{field} has non-finite values: {values}')
        out.append(values[order])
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


def twist_msg(t_ns: int, linear: np.ndarray, angular: np.ndarray,
              frame_id: str = WORLD_FRAME) -> TwistStamped:
    """geometry_msgs/TwistStamped."""
    msg = TwistStamped()
    msg.header.stamp = time_msg(t_ns)
    msg.header.frame_id = frame_id
    v, w = msg.twist.linear, msg.twist.angular
    v.x, v.y, v.z = (float(x) for x in linear)
    w.x, w.y, w.z = (float(x) for x in angular)
    return msg


def accel_msg(t_ns: int, linear: np.ndarray, angular: np.ndarray,
              frame_id: str = WORLD_FRAME) -> AccelStamped:
    """geometry_msgs/AccelStamped."""
    msg = AccelStamped()
    msg.header.stamp = time_msg(t_ns)
    msg.header.frame_id = frame_id
    a, al = msg.accel.linear, msg.accel.angular
    a.x, a.y, a.z = (float(x) for x in linear)
    al.x, al.y, al.z = (float(x) for x in angular)
    return msg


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
    """ToolState from the leader's ee_pose / ee_twist / ee_accel messages."""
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

"""Message <-> core conversions of the cell package (the only place that knows both).

Obstacles travel on ``camera/obstacles`` as a ``visualization_msgs/MarkerArray`` with the
encoding of DESIGN.md section 1, specified in ``docs/obstacle_encoding.md`` and implemented as
plain dicts in :mod:`cell.core.obstacles` (:func:`~cell.core.obstacles.encode_marker_fields`,
:func:`~cell.core.obstacles.decode_marker_fields`). This module only moves those fields into
and out of the ROS messages.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

from builtin_interfaces.msg import Time
import numpy as np
from visualization_msgs.msg import Marker, MarkerArray

from cell.core.obstacles import (
    Obstacle, ObstacleSpecError, ObstacleState, Shape, decode_marker_fields,
    encode_marker_fields)

# Display colour of obstacle markers (not decoded).
OBSTACLE_COLOR_RGBA = (0.9, 0.4, 0.1, 0.6)


class MarkerObstacle(NamedTuple):
    """One obstacle decoded from a marker.

    Attributes:
        id: the stable obstacle id (``marker.id``).
        shape: the decoded shape.
        pose: (4, 4) world <- obstacle at capture time.
        stamp_s: capture time ``header.stamp`` [s].
    """

    id: int
    shape: Shape
    pose: np.ndarray
    stamp_s: float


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


def obstacles_to_marker_array(obstacles: Sequence[Obstacle], states: Sequence[ObstacleState],
                              stamp: Time | float, frame_id: str = 'world') -> MarkerArray:
    """All obstacles of one camera frame as one MarkerArray (same stamp)."""
    if len(obstacles) != len(states):
        raise ObstacleSpecError('states', f'must have one entry per obstacle '
                                f'({len(obstacles)})', len(states))
    out = MarkerArray()
    out.markers = [obstacle_to_marker(o, s, stamp, frame_id) for o, s in zip(obstacles, states)]
    return out


def marker_fields(marker: Marker) -> dict[str, object]:
    """The plain fields of a Marker (inverse of the copy in :func:`obstacle_to_marker`)."""
    p, q, s = marker.pose.position, marker.pose.orientation, marker.scale
    return {
        'type': int(marker.type),
        'ns': marker.ns,
        'id': int(marker.id),
        'position': (p.x, p.y, p.z),
        'orientation': (q.x, q.y, q.z, q.w),
        'scale': (s.x, s.y, s.z),
        'text': marker.text,
    }


def markers_to_obstacles(msg: MarkerArray, frame_id: str | None = 'world'
                         ) -> list[MarkerObstacle]:
    """Decode a camera MarkerArray into obstacles.

    ``DELETE`` and ``DELETEALL`` markers carry no obstacle and are skipped (the camera
    publishes every obstacle in every frame).

    Args:
        msg: the MarkerArray.
        frame_id: required ``header.frame_id`` of every marker (None: accept any).

    Returns:
        list of :class:`MarkerObstacle` ``(id, shape, pose, stamp_s)``, in message order.

    Raises:
        ObstacleSpecError: bad type, scale <= 0, NaN/inf, unnormalised quaternion, bad JSON
            ``text``, wrong frame, negative or duplicate id; the message names the marker,
            e.g. ``markers[3] (ns 'sphere/ball', id 7).scale[0] must be > 0, got -0.2``.
    """
    out: list[MarkerObstacle] = []
    seen: dict[int, int] = {}
    for i, marker in enumerate(msg.markers):
        if marker.action in (Marker.DELETE, Marker.DELETEALL):
            continue
        path = f'markers[{i}] (ns {marker.ns!r}, id {marker.id})'
        if marker.action != Marker.ADD:
            raise ObstacleSpecError(f'{path}.action', 'must be ADD, DELETE or DELETEALL',
                                    marker.action)
        if frame_id is not None and marker.header.frame_id != frame_id:
            raise ObstacleSpecError(f'{path}.header.frame_id', f'must be {frame_id!r}',
                                    marker.header.frame_id)
        if marker.id < 0:
            raise ObstacleSpecError(f'{path}.id', 'must be >= 0', marker.id)
        if marker.id in seen:
            raise ObstacleSpecError(f'{path}.id', f'duplicates markers[{seen[marker.id]}]',
                                    marker.id)
        seen[marker.id] = i
        shape, pose = decode_marker_fields(marker_fields(marker), path)
        out.append(MarkerObstacle(int(marker.id), shape, pose,
                                  stamp_to_seconds(marker.header.stamp)))
    return out

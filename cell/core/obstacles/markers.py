"""The marker encoding of an obstacle (DESIGN.md section 1; docs/obstacle_encoding.md).

Plain dicts (:func:`encode_marker_fields`, :func:`decode_marker_fields`); ``cell.conversions``
turns these into ROS messages.
"""

from __future__ import annotations

import json
from typing import Any, Mapping

import numpy as np

from cell.core.obstacles.config import shape_from_config, shape_to_config
from cell.core.obstacles.fields import (as_vec, check_keys, ObstacleSpecError, pose_matrix,
                                        quat_tuple, unit_quaternion)
from cell.core.obstacles.motions import ObstacleState
from cell.core.obstacles.obstacle import Obstacle
from cell.core.obstacles.shapes import (bounding_box, Box, Composite, Cylinder, Ellipsoid,
                                        HalfSpace, Shape, Sphere, Superellipsoid)
from cell.core.transforms import quat_to_matrix

# ``visualization_msgs/Marker.CUBE``.
MARKER_CUBE = 1
# ``visualization_msgs/Marker.SPHERE``.
MARKER_SPHERE = 2
# ``visualization_msgs/Marker.CYLINDER``.
MARKER_CYLINDER = 3

# Side length of the thin CUBE that displays a half-space marker [m] (not decoded).
PLANE_DISPLAY_SIZE_M = 4.0
# Thickness of the thin CUBE that displays a half-space marker [m] (not decoded).
PLANE_DISPLAY_THICKNESS_M = 0.002
# Display box side used for an unbounded composite marker [m] (not decoded).
UNBOUNDED_DISPLAY_SIZE_M = 4.0

NS_PREFIX: dict[type, str] = {
    HalfSpace: 'plane', Sphere: 'sphere', Ellipsoid: 'ellipsoid',
    Superellipsoid: 'superellipsoid', Box: 'box', Cylinder: 'cylinder',
    Composite: 'composite',
}


def _marker_ns(shape: Shape, name: str) -> str:
    prefix = NS_PREFIX[type(shape)]
    return f'{prefix}/{name}' if name else prefix


def marker_name(ns: str) -> str:
    """Obstacle name carried by a marker ``ns`` ('<kind>/<name>'); '' if there is none."""
    return ns.split('/', 1)[1] if '/' in ns else ''


def encode_marker_fields(obstacle: Obstacle, state: ObstacleState) -> dict[str, Any]:
    """Encode an obstacle at a state as plain marker fields (docs/obstacle_encoding.md).

    Returns:
        dict with ``type`` (int, visualization_msgs Marker type), ``ns`` ('<kind>/<name>'),
        ``id``, ``position`` (x, y, z) [m], ``orientation`` (x, y, z, w), ``scale`` (x, y, z)
        [m] and ``text`` ('' or JSON parameters).
    """
    shape = obstacle.shape
    q = quat_tuple(state.rotation)
    text = ''
    if isinstance(shape, HalfSpace):
        mtype = MARKER_CUBE
        scale = (PLANE_DISPLAY_SIZE_M, PLANE_DISPLAY_SIZE_M, PLANE_DISPLAY_THICKNESS_M)
    elif isinstance(shape, Sphere):
        mtype, scale = MARKER_SPHERE, (2.0 * shape.radius_m,) * 3
    elif isinstance(shape, Ellipsoid):
        mtype, scale = MARKER_SPHERE, tuple(2.0 * a for a in shape.semi_axes_m)
    elif isinstance(shape, Box):
        mtype, scale = MARKER_CUBE, tuple(shape.size_m)
    elif isinstance(shape, Cylinder):
        mtype = MARKER_CYLINDER
        scale = (2.0 * shape.radius_m, 2.0 * shape.radius_m, shape.height_m)
    elif isinstance(shape, Superellipsoid):
        mtype, scale = MARKER_CUBE, tuple(2.0 * a for a in shape.semi_axes_m)
        text = json.dumps({'e1': shape.e1, 'e2': shape.e2}, sort_keys=True)
    else:
        lo, hi = bounding_box(shape)
        half = np.maximum(np.abs(lo), np.abs(hi))
        half = np.where(np.isfinite(half), half, 0.5 * UNBOUNDED_DISPLAY_SIZE_M)
        mtype, scale = MARKER_CUBE, tuple(float(2.0 * h) for h in half)
        cfg = shape_to_config(shape)
        text = json.dumps({'op': cfg['op'], 'children': cfg['children']}, sort_keys=True)
    return {
        'type': mtype,
        'ns': _marker_ns(shape, obstacle.name),
        'id': obstacle.id,
        'position': tuple(float(v) for v in state.position),
        'orientation': q,
        'scale': tuple(float(v) for v in scale),
        'text': text,
    }


def _json_text(text: object, field: str) -> dict[str, Any]:
    if not isinstance(text, str) or not text:
        raise ObstacleSpecError(field, 'must carry the JSON shape parameters', text)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ObstacleSpecError(field, f'is not valid JSON ({err.msg})', text) from None
    if not isinstance(data, dict):
        raise ObstacleSpecError(field, 'must be a JSON object', text)
    return data


def decode_marker_fields(fields: Mapping[str, Any],
                         path: str = 'marker') -> tuple[Shape, np.ndarray]:
    """Decode plain marker fields (as produced by :func:`encode_marker_fields`).

    Args:
        fields: dict with ``type``, ``ns``, ``position``, ``orientation``, ``scale``, ``text``
            (``id`` is not needed here).
        path: name of the marker in error messages, e.g. ``markers[3]``.

    Returns:
        (shape, pose 4x4 world <- obstacle).

    Raises:
        ObstacleSpecError: unknown type, NaN/inf, scale <= 0, unnormalised quaternion, bad
            JSON parameters, a cylinder with scale.x != scale.y.
    """
    ns = fields.get('ns', '')
    if not isinstance(ns, str):
        raise ObstacleSpecError(f'{path}.ns', 'must be a string', ns)
    mtype = fields.get('type')
    position = as_vec(fields.get('position'), f'{path}.pose.position')
    quat = unit_quaternion(as_vec(fields.get('orientation'), f'{path}.pose.orientation', 4),
                           f'{path}.pose.orientation')
    scale = as_vec(fields.get('scale'), f'{path}.scale', positive=True)
    pose = pose_matrix(position, quat_to_matrix(quat))
    text = fields.get('text', '')
    try:
        shape = _decode_shape(ns, mtype, scale, text, path)
    except ObstacleSpecError:
        raise
    except (TypeError, ValueError, KeyError) as err:  # pragma: no cover - defensive
        raise ObstacleSpecError(f'{path}.text', f'cannot be decoded ({err})', text) from None
    return shape, pose


def _decode_shape(ns: str, mtype: object, scale: tuple[float, ...], text: object,
                  path: str) -> Shape:
    known_types = (MARKER_CUBE, MARKER_SPHERE, MARKER_CYLINDER)
    if ns.startswith('plane'):
        if mtype not in known_types:
            raise ObstacleSpecError(f'{path}.type', 'must be CUBE, SPHERE or CYLINDER',
                                    mtype)
        return HalfSpace()
    if ns.startswith('superellipsoid'):
        data = _json_text(text, f'{path}.text')
        check_keys(data, f'{path}.text', ('e1', 'e2'), ('e1', 'e2'))
        try:
            return Superellipsoid(tuple(0.5 * s for s in scale), data['e1'], data['e2'])
        except ObstacleSpecError as err:
            raise err.with_prefix(f'{path}.text') from None
    if ns.startswith('composite'):
        data = _json_text(text, f'{path}.text')
        data = dict(data)
        data['type'] = 'composite'
        return shape_from_config(data, f'{path}.text')
    if mtype == MARKER_SPHERE:
        sx, sy, sz = scale
        equal = max(sx, sy, sz) - min(sx, sy, sz) <= 1e-12 * max(sx, sy, sz)
        if equal and not ns.startswith('ellipsoid'):
            return Sphere(0.5 * sx)
        return Ellipsoid((0.5 * sx, 0.5 * sy, 0.5 * sz))
    if mtype == MARKER_CUBE:
        return Box(scale)
    if mtype == MARKER_CYLINDER:
        sx, sy, sz = scale
        if abs(sx - sy) > 1e-9 * max(sx, sy):
            raise ObstacleSpecError(f'{path}.scale', 'of a CYLINDER must have x == y '
                                    '(diameter)', scale)
        return Cylinder(0.5 * sx, sz)
    raise ObstacleSpecError(f'{path}.type', 'must be SPHERE (2), CUBE (1) or CYLINDER (3) '
                            "unless ns starts with 'plane', 'superellipsoid' or 'composite'",
                            mtype)

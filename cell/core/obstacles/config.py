"""Obstacles, shapes and motions from the plain dicts of a scenario YAML (and shapes back).

The keys are those of ``docs/scenario_format.md``; every error names the field under its path,
e.g. ``obstacles[2].shape.radius_m must be > 0, got -0.1``.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from cell.core.obstacles.fields import (as_vec, check_keys, ObstacleSpecError, pose_matrix,
                                        quat_tuple, require_mapping, unit_quaternion, ZERO3)
from cell.core.obstacles.motions import CableSwing, Circular, Falling, Linear, Motion, Static
from cell.core.obstacles.obstacle import Obstacle
from cell.core.obstacles.shapes import (Box, Composite, Cylinder, Ellipsoid, HalfSpace, Shape,
                                        shape_kind, Sphere, Superellipsoid)
from cell.core.transforms import quat_to_matrix, rpy_to_matrix

_SHAPE_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    'half_space': ((), ()),
    'sphere': (('radius_m',), ('radius_m',)),
    'ellipsoid': (('semi_axes_m',), ('semi_axes_m',)),
    'superellipsoid': (('semi_axes_m', 'e1', 'e2'), ('semi_axes_m', 'e1', 'e2')),
    'box': (('size_m',), ('size_m',)),
    'cylinder': (('radius_m', 'height_m'), ('radius_m', 'height_m')),
    'composite': (('op', 'children'), ('op', 'children')),
}
_SHAPE_CLASSES: dict[str, type] = {
    'half_space': HalfSpace, 'sphere': Sphere, 'ellipsoid': Ellipsoid,
    'superellipsoid': Superellipsoid, 'box': Box, 'cylinder': Cylinder,
}


def shape_from_config(d: object, path: str = 'shape') -> Shape:
    """Parse a shape dict ``{type: sphere, radius_m: 0.1}`` (see docs/obstacle_encoding.md).

    Composite: ``{type: composite, op: union|intersection, children: [{shape: {...},
    xyz_m: [..], rpy_rad: [..] | quat_xyzw: [..]}, ...]}``.

    Raises:
        ObstacleSpecError: naming the offending field under ``path``.
    """
    d = require_mapping(d, path)
    kind = d.get('type')
    if kind == 'halfspace' or kind == 'plane':
        kind = 'half_space'
    if kind not in _SHAPE_KEYS:
        raise ObstacleSpecError(f'{path}.type', f'must be one of {tuple(_SHAPE_KEYS)}',
                                kind)
    allowed, required = _SHAPE_KEYS[kind]
    check_keys(d, path, ('type',) + allowed, required)
    if kind == 'composite':
        children_cfg = d['children']
        if not isinstance(children_cfg, Sequence) or isinstance(children_cfg, str):
            raise ObstacleSpecError(f'{path}.children', 'must be a list', children_cfg)
        children = []
        for i, child in enumerate(children_cfg):
            cpath = f'{path}.children[{i}]'
            child = require_mapping(child, cpath)
            check_keys(child, cpath, ('shape', 'xyz_m', 'rpy_rad', 'quat_xyzw'), ('shape',))
            shape = shape_from_config(child['shape'], f'{cpath}.shape')
            xyz = as_vec(child.get('xyz_m', ZERO3), f'{cpath}.xyz_m')
            if 'rpy_rad' in child and 'quat_xyzw' in child:
                raise ObstacleSpecError(f'{cpath}', 'must give rpy_rad or quat_xyzw, not both')
            if 'quat_xyzw' in child:
                q = as_vec(child['quat_xyzw'], f'{cpath}.quat_xyzw', 4)
                rot = quat_to_matrix(unit_quaternion(q, f'{cpath}.quat_xyzw'))
            else:
                rot = rpy_to_matrix(as_vec(child.get('rpy_rad', ZERO3), f'{cpath}.rpy_rad'))
            children.append((shape, pose_matrix(xyz, rot)))
        try:
            return Composite(d['op'], tuple(children))
        except ObstacleSpecError as err:
            raise err.with_prefix(path) from None
    kwargs = {k: d[k] for k in allowed}
    try:
        return _SHAPE_CLASSES[kind](**kwargs)
    except ObstacleSpecError as err:
        raise err.with_prefix(path) from None


def shape_to_config(shape: Shape) -> dict[str, Any]:
    """Inverse of :func:`shape_from_config` (child poses as xyz_m + quat_xyzw); JSON-able."""
    kind = shape_kind(shape)
    if isinstance(shape, HalfSpace):
        return {'type': kind}
    if isinstance(shape, Sphere):
        return {'type': kind, 'radius_m': shape.radius_m}
    if isinstance(shape, Ellipsoid):
        return {'type': kind, 'semi_axes_m': list(shape.semi_axes_m)}
    if isinstance(shape, Superellipsoid):
        return {'type': kind, 'semi_axes_m': list(shape.semi_axes_m), 'e1': shape.e1,
                'e2': shape.e2}
    if isinstance(shape, Box):
        return {'type': kind, 'size_m': list(shape.size_m)}
    if isinstance(shape, Cylinder):
        return {'type': kind, 'radius_m': shape.radius_m, 'height_m': shape.height_m}
    children = []
    for child, pose in shape.children:
        p = np.array(pose)
        children.append({'shape': shape_to_config(child), 'xyz_m': [float(v) for v in p[:3, 3]],
                         'quat_xyzw': list(quat_tuple(p[:3, :3]))})
    return {'type': kind, 'op': shape.op, 'children': children}


_MOTION_KEYS: dict[str, tuple[type, tuple[str, ...], tuple[str, ...]]] = {
    'static': (Static, ('position_m', 'rpy_rad'), ('position_m',)),
    'linear': (Linear, ('start_m', 'velocity_mps', 'rpy_rad', 'period_s'),
               ('start_m', 'velocity_mps')),
    'circular': (Circular, ('centre_m', 'radius_m', 'rate_radps', 'normal', 'phase_rad',
                            'rpy_rad', 'co_rotate'), ('centre_m', 'radius_m', 'rate_radps')),
    'cable_swing': (CableSwing, ('pivot_m', 'cable_length_m', 'amplitude_rad', 'omega_radps',
                                 'swing_direction', 'spin_rate_radps', 'phase_rad',
                                 'rpy_rad'), ('pivot_m', 'cable_length_m', 'amplitude_rad')),
    'falling': (Falling, ('start_m', 'velocity_mps', 'gravity_mps2', 'period_s', 'rpy_rad'),
                ('start_m',)),
}


def motion_from_config(d: object, path: str = 'motion') -> Motion:
    """Parse a motion dict ``{type: static|linear|circular|cable_swing|falling, ...}``.

    Raises:
        ObstacleSpecError: naming the offending field under ``path``.
    """
    d = require_mapping(d, path)
    kind = d.get('type')
    if kind not in _MOTION_KEYS:
        raise ObstacleSpecError(f'{path}.type', f'must be one of {tuple(_MOTION_KEYS)}', kind)
    cls, allowed, required = _MOTION_KEYS[kind]
    check_keys(d, path, ('type',) + allowed, required)
    kwargs = {k: d[k] for k in allowed if k in d}
    try:
        return cls(**kwargs)
    except ObstacleSpecError as err:
        raise err.with_prefix(path) from None


def obstacles_from_config(items: object, path: str = 'obstacles') -> list[Obstacle]:
    """Parse the ``obstacles:`` list of a scenario.

    Each entry: ``{id: int, name: str, shape: {...}, motion: {...} (default static at the
    origin), field: distance|ttc (default distance)}``. Ids must be unique.

    Args:
        items: list of dicts (as loaded from YAML).
        path: name of the list in error messages.

    Returns:
        the obstacles, in order.

    Raises:
        ObstacleSpecError: e.g. ``obstacles[2].shape.radius_m must be > 0, got -0.1``.
    """
    if items is None:
        return []
    if not isinstance(items, Sequence) or isinstance(items, (str, bytes)):
        raise ObstacleSpecError(path, 'must be a list', items)
    out: list[Obstacle] = []
    seen: dict[int, int] = {}
    for i, item in enumerate(items):
        ipath = f'{path}[{i}]'
        d = require_mapping(item, ipath)
        check_keys(d, ipath, ('id', 'name', 'shape', 'motion', 'field'), ('id', 'shape'))
        shape = shape_from_config(d['shape'], f'{ipath}.shape')
        motion = motion_from_config(d.get('motion', {'type': 'static', 'position_m': ZERO3}),
                                    f'{ipath}.motion')
        try:
            obs = Obstacle(d['id'], d.get('name', f'obstacle_{d["id"]}'), shape, motion,
                           d.get('field', 'distance'))
        except ObstacleSpecError as err:
            raise err.with_prefix(ipath) from None
        if obs.id in seen:
            raise ObstacleSpecError(f'{ipath}.id', f'duplicates obstacles[{seen[obs.id]}].id',
                                    obs.id)
        seen[obs.id] = i
        out.append(obs)
    return out

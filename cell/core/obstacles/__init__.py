"""Obstacle specification shared by camera, controller and plant (DESIGN.md sections 1 and 3).

Pure package (numpy and yaml-like dicts only). It defines

* the shapes of thesis ch. 4.1 as frozen dataclasses, each in its own local frame:
  :class:`HalfSpace`, :class:`Sphere`, :class:`Ellipsoid`, :class:`Superellipsoid`,
  :class:`Box`, :class:`Cylinder` and the R-function tree :class:`Composite`;
* scenario motions giving pose, twist and acceleration at time t (analytic derivatives):
  :class:`Static`, :class:`Linear`, :class:`Circular`, :class:`CableSwing`, :class:`Falling`;
* :class:`Obstacle` (stable id, name, shape, motion, repulsive field) and
  :func:`obstacles_from_config` for the scenario YAML;
* the marker encoding of DESIGN.md section 1 as plain dicts (:func:`encode_marker_fields`,
  :func:`decode_marker_fields`); ``cell.conversions`` turns these into ROS messages.
  The encoding is specified in ``docs/obstacle_encoding.md``.

Poses are 4x4 homogeneous matrices (world <- local). Every error is an
:class:`ObstacleSpecError` whose message names the offending field.

The modules, one concept each: :mod:`~cell.core.obstacles.shapes`,
:mod:`~cell.core.obstacles.motions`, :mod:`~cell.core.obstacles.obstacle`,
:mod:`~cell.core.obstacles.config` (the scenario YAML), :mod:`~cell.core.obstacles.markers`
(the marker encoding) and :mod:`~cell.core.obstacles.fields` (the error and the validated
conversions every field goes through). This package re-exports their public names.
"""

from cell.core.obstacles.config import (motion_from_config, obstacles_from_config,
                                        shape_from_config, shape_to_config)
from cell.core.obstacles.fields import (ObstacleSpecError, pose_matrix, PoseTuple,
                                        QUATERNION_NORM_TOL)
from cell.core.obstacles.markers import (decode_marker_fields, encode_marker_fields,
                                         MARKER_CUBE, MARKER_CYLINDER, MARKER_SPHERE,
                                         marker_name, NS_PREFIX, PLANE_DISPLAY_SIZE_M,
                                         PLANE_DISPLAY_THICKNESS_M, UNBOUNDED_DISPLAY_SIZE_M)
from cell.core.obstacles.motions import (CableSwing, Circular, Falling, GRAVITY_MPS2, Linear,
                                         Motion, MOTION_CABLE_SWING, MOTION_CIRCULAR,
                                         MOTION_COLS, MOTION_FALLING, MOTION_LINEAR, motion_row,
                                         MOTION_TYPES, ObstacleState, Static)
from cell.core.obstacles.obstacle import FIELDS, Obstacle
from cell.core.obstacles.shapes import (bounding_box, bounding_sphere, Box, Composite,
                                        COMPOSITE_OPS, contains, convex_parts, Cylinder,
                                        Ellipsoid, HalfSpace, PRIMITIVE_TYPES, Shape,
                                        shape_kind, SHAPE_TYPES, Sphere, Superellipsoid,
                                        SUPERELLIPSOID_EXPONENT_RANGE, superellipsoid_gauge,
                                        transform_points)

__all__ = [
    'bounding_box', 'bounding_sphere', 'Box', 'CableSwing', 'Circular', 'Composite',
    'COMPOSITE_OPS', 'contains', 'convex_parts', 'Cylinder', 'decode_marker_fields',
    'Ellipsoid', 'encode_marker_fields', 'Falling', 'FIELDS', 'GRAVITY_MPS2', 'HalfSpace',
    'Linear', 'MARKER_CUBE', 'MARKER_CYLINDER', 'marker_name', 'MARKER_SPHERE', 'Motion',
    'MOTION_CABLE_SWING', 'MOTION_CIRCULAR', 'MOTION_COLS', 'MOTION_FALLING',
    'motion_from_config', 'MOTION_LINEAR', 'motion_row', 'MOTION_TYPES', 'NS_PREFIX',
    'Obstacle', 'obstacles_from_config', 'ObstacleSpecError', 'ObstacleState',
    'PLANE_DISPLAY_SIZE_M', 'PLANE_DISPLAY_THICKNESS_M', 'pose_matrix', 'PoseTuple',
    'PRIMITIVE_TYPES', 'QUATERNION_NORM_TOL', 'Shape', 'shape_from_config', 'shape_kind',
    'shape_to_config', 'SHAPE_TYPES', 'Sphere', 'Static', 'Superellipsoid',
    'SUPERELLIPSOID_EXPONENT_RANGE', 'superellipsoid_gauge', 'transform_points',
    'UNBOUNDED_DISPLAY_SIZE_M',
]

"""The convex parts of an obstacle set handed to the compiled estimator (thesis ch. 4).

:func:`build_estimator` describes a layout's parts once per obstacle set to the C++
estimator (``_sd_estimator.Estimator``, one ``add_*`` call per part with its named shape
parameters); per tick only the poses and velocities are written (``obuf`` of
:class:`~.distance_packing.PackedInputs`), then the estimator runs. Also the codes both
compiled backends share: the output columns, the range modes, the input errors.
"""

from __future__ import annotations

import math

import numpy as np

from cell.core.obstacles import (
    Box, Composite, Cylinder, Ellipsoid, HalfSpace, Sphere, Superellipsoid)
from follower_controller.core.shapes import QuadricBatch, SuperellipsoidBatch, is_quadric

try:  # built by `pip install -e .` (setup.py); SteepestDescentDistance says so when missing
    from follower_controller.core import _sd_estimator
    SD_ESTIMATOR_IMPORT_ERROR = ''
    # the estimator's constants (see sd_distance's docstring), defined in the C++
    KAPPA_MAX_PER_M = _sd_estimator.KAPPA_MAX_PER_M
    KINK_COS = _sd_estimator.KINK_COS
    WRONG_SIDE_M = _sd_estimator.WRONG_SIDE_M
    ACCEL_COS = _sd_estimator.ACCEL_COS
    ACCEL_MAX = _sd_estimator.ACCEL_MAX
    ACCEL_MIN_M = _sd_estimator.ACCEL_MIN_M
    TRUST_MIN_RATIO = _sd_estimator.TRUST_MIN_RATIO
except ImportError as exc:  # pragma: no cover - depends on the build
    _sd_estimator = None
    SD_ESTIMATOR_IMPORT_ERROR = str(exc)

# the child types of an intersection composite (the C++ ChildType)
CHILD_HALF, CHILD_SPHERE, CHILD_ELLIPSOID, CHILD_SUPER, CHILD_BOX, CHILD_CYLINDER = range(6)
RHO_NONE, RHO_SCALAR, RHO_ARRAY = 0, 1, 2
ERR_SEGMENTS, ERR_RADIUS, ERR_POSES, ERR_RHO = 1, 2, 3, 4
OUT_COLS = 13  # output float columns: d, p_rob 3, p_obs 3, normal 3, velocity 3
# their offsets: distance, point_robot, point_obstacle, normal, point_obstacle_velocity
OUT_D, OUT_P_ROBOT, OUT_P_OBSTACLE, OUT_NORMAL, OUT_VELOCITY = 0, 1, 4, 7, 10


def _child(child, pose: np.ndarray) -> tuple[int, np.ndarray, list[float]]:
    """(type, pose, parameters) of a primitive child of an intersection composite."""
    if isinstance(child, HalfSpace):
        return CHILD_HALF, pose, []
    if isinstance(child, Sphere):
        return CHILD_SPHERE, pose, [child.radius_m]
    if isinstance(child, Ellipsoid):
        return CHILD_ELLIPSOID, pose, list(child.semi_axes_m)
    if isinstance(child, Superellipsoid):
        return CHILD_SUPER, pose, [*child.semi_axes_m, child.e1, child.e2]
    if isinstance(child, Box):
        return CHILD_BOX, pose, list(child.size_m)
    if isinstance(child, Cylinder):
        return CHILD_CYLINDER, pose, [child.radius_m, child.height_m]
    raise TypeError(f'not a primitive: {child!r}')


def _add_part(est, part) -> None:
    """Describe one convex part (``distance_packing.Part``) to the estimator."""
    shape = part.shape
    local = None if part.local_pose is None else np.asarray(part.local_pose, float)
    centre = np.asarray(part.centre, float)
    radius = float(part.radius) if math.isfinite(part.radius) else 0.0
    if isinstance(shape, HalfSpace):
        est.add_halfspace(part.obs_index, local)
    elif is_quadric(shape):
        qb = QuadricBatch([shape])
        est.add_quadric(part.obs_index, local, centre, radius, qb.weight[0], qb.coef[0],
                        qb.bias[0], qb.size[0], qb.axis[0])
    elif isinstance(shape, Superellipsoid):
        sb = SuperellipsoidBatch([shape])
        est.add_superellipsoid(part.obs_index, local, centre, radius, sb.inv_a[0],
                               float(sb.scale[0]), float(sb.p1[0]), float(sb.p2[0]),
                               sb.axis[0])
    elif isinstance(shape, Composite) and shape.op == 'intersection':
        est.add_intersection(part.obs_index, local, centre, radius,
                             [_child(c, np.array(p, dtype=float)) for c, p in shape.children])
    else:
        raise TypeError(f'not a convex part: {shape!r}')


def build_estimator(parts, n_seg: int, n_obs: int, settings: dict):
    """The compiled estimator of a layout's convex parts, its pair states zeroed.

    Args:
        parts: the layout's parts (``distance_packing.Part``: obs_index, shape, local_pose,
            centre, radius), obstacle-major.
        n_seg: number of segments.
        n_obs: number of obstacles.
        settings: h1, h2, cold_step, cold_iterations, iterations, tolerance, contact [SI].

    Returns:
        ``_sd_estimator.Estimator`` with rows ``s * K + k``.
    """
    if _sd_estimator is None:  # pragma: no cover - depends on the build
        raise ImportError('follower_controller.core._sd_estimator is not built (pip install -e '
                          f'. or scripts/bootstrap.sh): {SD_ESTIMATOR_IMPORT_ERROR}')
    est = _sd_estimator.Estimator(_sd_estimator.Settings(**settings), n_seg, n_obs)
    for part in parts:
        _add_part(est, part)
    est.seal()
    return est

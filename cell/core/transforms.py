"""Rigid transforms: rotations, quaternions, roll-pitch-yaw (thesis 3.44-3.46), poses.

The package's one home for them (the compiled kernels, which cannot call Pinocchio, carry
their own Rodrigues/Exp: `fast_kernels.exp3`, cell/include/lfc/rodrigues.hpp). Quaternions
and Exp are Pinocchio's (`pin.Quaternion`, `pin.exp3`) with the package's input checks
around them; roll-pitch-yaw is the closed form of R_z R_y R_x (Pinocchio's
`rpy.rpyToMatrix` to round-off: test_robot.py).

Conventions: quaternions are (x, y, z, w) as in geometry_msgs; homogeneous transforms are
4x4 numpy arrays; rpy follows URDF (fixed axes x, y, z = R_z(yaw) R_y(pitch) R_x(roll)).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pinocchio as pin


class TransformError(ValueError):
    """A rotation or quaternion input is not valid (NaN, zero norm, not orthonormal)."""


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors.

    numpy 2.4's np.cross costs about 50 us per call on 3-vectors here (it moves axes and
    broadcasts); this scalar form on Python floats costs about 2 us. Use it on every hot path
    (or a compiled kernel).
    """
    a0, a1, a2 = a.tolist() if type(a) is np.ndarray else a
    b0, b1, b2 = b.tolist() if type(b) is np.ndarray else b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def skew(v: np.ndarray) -> np.ndarray:
    """Return the 3x3 cross-product matrix [v]x such that [v]x w = v x w."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rot_x(a: float) -> np.ndarray:
    """Rotation about x by `a` [rad]."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation about y by `a` [rad]."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation about z by `a` [rad]."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_matrix(rpy: Sequence[float]) -> np.ndarray:
    """Rotation of fixed-axis roll, pitch, yaw (URDF) [rad]: R_z(yaw) R_y(pitch) R_x(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr = math.cos(r), math.sin(r)
    cp, sp = math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def axis_angle(axis: Sequence[float], angle_rad: float) -> np.ndarray:
    """Rotation about a unit ``axis`` by ``angle_rad`` [rad] (Exp of axis * angle) -> (3, 3)."""
    return pin.exp3(np.asarray(axis, dtype=float) * float(angle_rad))


def pose(xyz: np.ndarray, rotation: np.ndarray | None = None) -> np.ndarray:
    """Build a 4x4 homogeneous transform from a translation [m] and a 3x3 rotation."""
    T = np.eye(4)
    T[:3, 3] = xyz
    if rotation is not None:
        T[:3, :3] = rotation
    return T


def pose_from_xyz_rpy(xyz: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    """4x4 transform from xyz [m] and URDF rpy [rad]."""
    return pose(np.asarray(xyz, dtype=float), rpy_to_matrix(np.asarray(rpy, dtype=float)))


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    Ti = np.eye(4)
    R = T[:3, :3]
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ T[:3, 3]
    return Ti


def quat_to_matrix(q_xyzw: np.ndarray, *, tol: float = 1e-3) -> np.ndarray:
    """Unit quaternion (x, y, z, w) to a rotation matrix.

    Raises:
        TransformError: the quaternion has NaN/inf or its norm is off 1 by more than `tol`
            (an unnormalised quaternion is a bug upstream; it is not silently fixed).
    """
    if type(q_xyzw) is tuple and len(q_xyzw) == 4:  # e.g. decoded doubles: no array needed
        x, y, z, w = map(float, q_xyzw)
    else:
        q = np.asarray(q_xyzw, dtype=float)
        if q.shape != (4,):
            raise TransformError(f'quaternion must be 4 finite numbers, got {q_xyzw!r}')
        x, y, z, w = q.tolist()  # (float math: a 4-vector is cheaper without numpy)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n):
        raise TransformError(f'quaternion must be 4 finite numbers, got {q_xyzw!r}')
    if abs(n - 1.0) > tol:
        raise TransformError(f'quaternion is not normalised: |q| = {n:.6f}')
    return pin.Quaternion(w / n, x / n, y / n, z / n).toRotationMatrix()


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to a unit quaternion (x, y, z, w) with w >= 0."""
    c = pin.Quaternion(np.asarray(R, dtype=float)).normalized().coeffs()
    return -c if c[3] < 0.0 else c.copy()


def matrix_to_rpy_thesis(R: np.ndarray) -> np.ndarray:
    """Roll-pitch-yaw Phi = (phi, theta, psi) of R = Rz(phi) Ry(theta) Rx(psi) (3.44-3.45)."""
    psi = math.atan2(R[2, 1], R[2, 2])
    phi = math.atan2(R[1, 0], R[0, 0])
    theta = math.atan2(-R[2, 0], math.cos(phi) * R[0, 0] + math.sin(phi) * R[1, 0])
    return np.array([phi, theta, psi])


def rotation_angle(R: np.ndarray) -> float:
    """Angle [rad] of the rotation R (geodesic distance to identity), robust near 0 and pi."""
    c = (np.trace(R) - 1.0) * 0.5
    s = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return math.atan2(s, min(1.0, max(-1.0, c)))

"""Scenario motions: pose, twist and acceleration of an obstacle frame at time t.

:class:`Static`, :class:`Linear`, :class:`Circular`, :class:`CableSwing`, :class:`Falling`, each
with analytic derivatives, and :func:`motion_row`, a motion as one row of the compiled motion
table.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import NamedTuple, Sequence, Union

import numpy as np

from cell.core.obstacles.fields import (as_float, as_unit, as_vec, ObstacleSpecError,
                                        pose_matrix, ZERO3)
from cell.core.transforms import rpy_to_matrix

# Default magnitude of gravity for :class:`Falling` and :class:`CableSwing` [m/s^2].
GRAVITY_MPS2 = 9.81


class ObstacleState(NamedTuple):
    """Pose, twist and acceleration of an obstacle frame in the world at one time.

    Attributes:
        position: (3,) origin of the obstacle frame [m].
        rotation: (3, 3) world <- obstacle rotation.
        linear_velocity: (3,) velocity of the origin [m/s].
        angular_velocity: (3,) angular velocity, world frame [rad/s].
        linear_acceleration: (3,) acceleration of the origin [m/s^2].
        angular_acceleration: (3,) angular acceleration, world frame [rad/s^2].
    """

    position: np.ndarray
    rotation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    angular_acceleration: np.ndarray

    def pose(self) -> np.ndarray:
        """Pose of the obstacle frame as a 4x4 matrix."""
        return pose_matrix(self.position, self.rotation)


def _state(p: np.ndarray, r: np.ndarray, v: Sequence[float] = ZERO3, w: Sequence[float] = ZERO3,
           a: Sequence[float] = ZERO3, al: Sequence[float] = ZERO3) -> ObstacleState:
    return ObstacleState(np.asarray(p, dtype=float), np.asarray(r, dtype=float),
                         np.asarray(v, dtype=float), np.asarray(w, dtype=float),
                         np.asarray(a, dtype=float), np.asarray(al, dtype=float))


def _check_time(t_s: float) -> float:
    t = float(t_s)
    if not math.isfinite(t):
        raise ObstacleSpecError('t_s', 'must be finite', t_s)
    return t


@dataclass(frozen=True)
class Static:
    """An obstacle at rest at ``position_m`` [m] with orientation ``rpy_rad`` [rad]."""

    position_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float] = ZERO3

    def __post_init__(self) -> None:
        """Validate finite 3-vectors."""
        object.__setattr__(self, 'position_m', as_vec(self.position_m, 'position_m'))
        object.__setattr__(self, 'rpy_rad', as_vec(self.rpy_rad, 'rpy_rad'))

    def state(self, t_s: float) -> ObstacleState:
        """State at time ``t_s`` [s] (constant)."""
        _check_time(t_s)
        return _state(self.position_m, rpy_to_matrix(self.rpy_rad))


@dataclass(frozen=True)
class Linear:
    """Constant velocity ``velocity_mps`` [m/s] from ``start_m`` [m], fixed orientation.

    With ``period_s`` set the obstacle goes back and forth: out along the velocity for half a
    period, back for the other half (a triangle wave; the acceleration is zero except for the
    velocity reversal at the turning instants, which it does not report).
    """

    start_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    rpy_rad: tuple[float, float, float] = ZERO3
    period_s: float | None = None

    def __post_init__(self) -> None:
        """Validate finite vectors and a positive period."""
        object.__setattr__(self, 'start_m', as_vec(self.start_m, 'start_m'))
        object.__setattr__(self, 'velocity_mps', as_vec(self.velocity_mps, 'velocity_mps'))
        object.__setattr__(self, 'rpy_rad', as_vec(self.rpy_rad, 'rpy_rad'))
        if self.period_s is not None:
            object.__setattr__(self, 'period_s',
                               as_float(self.period_s, 'period_s', positive=True))

    def state(self, t_s: float) -> ObstacleState:
        """State at time ``t_s`` [s]."""
        t = _check_time(t_s)
        v = self.velocity_mps
        if self.period_s is None:
            tau, sign = t, 1.0
        else:
            tau = t % self.period_s
            half = 0.5 * self.period_s
            if tau < half:
                sign = 1.0
            else:
                tau, sign = self.period_s - tau, -1.0
        p0 = self.start_m
        return _state([p0[i] + v[i] * tau for i in range(3)], rpy_to_matrix(self.rpy_rad),
                      [sign * v[i] for i in range(3)])


def _cross_f(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """Cross product a x b on Python floats (np.cross: ~50 us per call on 3-vectors here)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _plane_basis_f(normal: Sequence[float]) -> tuple[tuple[float, float, float],
                                                     tuple[float, float, float]]:
    """In-plane axes (e1, e2 = n x e1) of the plane with unit ``normal``, as float tuples."""
    n0, n1, n2 = (float(v) for v in normal)
    ref = (1.0, 0.0, 0.0) if abs(n0) < 0.9 else (0.0, 1.0, 0.0)
    c = ref[0] * n0 + ref[1] * n1 + ref[2] * n2
    e = (ref[0] - c * n0, ref[1] - c * n1, ref[2] - c * n2)
    k = 1.0 / math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    e1 = (e[0] * k, e[1] * k, e[2] * k)
    return e1, _cross_f((n0, n1, n2), e1)


def _axis_angle_f(k: Sequence[float], angle_rad: float) -> list[list[float]]:
    """Rodrigues rotation about a unit axis on floats (rows); `transforms.axis_angle` on arrays."""
    x, y, z = k
    s, c = math.sin(angle_rad), math.cos(angle_rad)
    t = 1.0 - c
    return [[c + t * x * x, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, c + t * y * y, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, c + t * z * z]]


def _matmul_f(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> list[list[float]]:
    """3x3 product of row lists."""
    return [[a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)]
            for i in range(3)]


@dataclass(frozen=True)
class Circular:
    """Circle of ``radius_m`` [m] about ``centre_m`` [m] in the plane with unit ``normal``.

    Angle ``theta(t) = phase_rad + rate_radps * t``, counter-clockwise about ``normal``,
    measured from the in-plane axis e1 (the world x axis projected on the plane, or y if the
    normal is close to x). With ``co_rotate`` the obstacle also turns about ``normal`` at the
    same rate (so it keeps facing the centre); otherwise its orientation stays ``rpy_rad``.
    """

    centre_m: tuple[float, float, float]
    radius_m: float
    rate_radps: float
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    phase_rad: float = 0.0
    rpy_rad: tuple[float, float, float] = ZERO3
    co_rotate: bool = False

    def __post_init__(self) -> None:
        """Validate: positive radius, finite rate and phase, nonzero normal."""
        object.__setattr__(self, 'centre_m', as_vec(self.centre_m, 'centre_m'))
        object.__setattr__(self, 'radius_m', as_float(self.radius_m, 'radius_m', positive=True))
        object.__setattr__(self, 'rate_radps', as_float(self.rate_radps, 'rate_radps'))
        object.__setattr__(self, 'normal', as_unit(self.normal, 'normal'))
        object.__setattr__(self, 'phase_rad', as_float(self.phase_rad, 'phase_rad'))
        object.__setattr__(self, 'rpy_rad', as_vec(self.rpy_rad, 'rpy_rad'))
        if not isinstance(self.co_rotate, bool):
            raise ObstacleSpecError('co_rotate', 'must be a bool', self.co_rotate)

    def state(self, t_s: float) -> ObstacleState:
        """State at time ``t_s`` [s]."""
        t = _check_time(t_s)
        e1, e2 = _plane_basis_f(self.normal)
        w = self.rate_radps
        th = self.phase_rad + w * t
        c, s = math.cos(th), math.sin(th)
        rho = self.radius_m
        u = [c * e1[i] + s * e2[i] for i in range(3)]  # unit radial direction
        cm = self.centre_m
        p = [cm[i] + rho * u[i] for i in range(3)]
        v = [rho * w * (c * e2[i] - s * e1[i]) for i in range(3)]
        a = [-rho * w * w * u[i] for i in range(3)]
        r0 = rpy_to_matrix(self.rpy_rad)
        if not self.co_rotate:
            return _state(p, r0, v, ZERO3, a)
        n = self.normal
        rot = _matmul_f(_axis_angle_f(n, w * t), r0.tolist())
        return _state(p, rot, v, (w * n[0], w * n[1], w * n[2]), a)


@dataclass(frozen=True)
class CableSwing:
    """A body hanging on a cable from ``pivot_m`` [m]: pendulum swing plus spin about the cable.

    Swing angle ``theta(t) = amplitude_rad * sin(omega_radps * t + phase_rad)`` about the
    horizontal axis ``h = d x z`` (``d`` = unit horizontal ``swing_direction``, so positive
    theta displaces the body along ``d``); ``omega_radps`` defaults to the small-angle pendulum
    rate sqrt(g / cable_length_m). The body frame is at cable_length_m [m] below the pivot
    along the cable and also spins about the cable axis at ``spin_rate_radps`` [rad/s]:

    ``R(t) = Rot(h, theta) Rot(z, spin_rate_radps * t) R(rpy_rad)``,
    ``p(t) = pivot + cable_length_m * Rot(h, theta) (0, 0, -1)``.
    """

    pivot_m: tuple[float, float, float]
    cable_length_m: float
    amplitude_rad: float
    omega_radps: float | None = None
    swing_direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    spin_rate_radps: float = 0.0
    phase_rad: float = 0.0
    rpy_rad: tuple[float, float, float] = ZERO3

    def __post_init__(self) -> None:
        """Validate: positive cable length, |amplitude| < pi/2, horizontal swing direction."""
        object.__setattr__(self, 'pivot_m', as_vec(self.pivot_m, 'pivot_m'))
        object.__setattr__(self, 'cable_length_m',
                           as_float(self.cable_length_m, 'cable_length_m', positive=True))
        amp = as_float(self.amplitude_rad, 'amplitude_rad')
        if abs(amp) >= 0.5 * math.pi:
            raise ObstacleSpecError('amplitude_rad', 'must be in (-pi/2, pi/2)', amp)
        object.__setattr__(self, 'amplitude_rad', amp)
        if self.omega_radps is None:
            object.__setattr__(self, 'omega_radps',
                               math.sqrt(GRAVITY_MPS2 / self.cable_length_m))
        else:
            object.__setattr__(self, 'omega_radps',
                               as_float(self.omega_radps, 'omega_radps', positive=True))
        d = np.array(as_vec(self.swing_direction, 'swing_direction'))
        d[2] = 0.0
        if np.linalg.norm(d) < 1e-9:
            raise ObstacleSpecError('swing_direction', 'must have a horizontal component',
                                    self.swing_direction)
        d /= np.linalg.norm(d)
        object.__setattr__(self, 'swing_direction', (float(d[0]), float(d[1]), 0.0))
        object.__setattr__(self, 'spin_rate_radps',
                           as_float(self.spin_rate_radps, 'spin_rate_radps'))
        object.__setattr__(self, 'phase_rad', as_float(self.phase_rad, 'phase_rad'))
        object.__setattr__(self, 'rpy_rad', as_vec(self.rpy_rad, 'rpy_rad'))

    def state(self, t_s: float) -> ObstacleState:
        """State at time ``t_s`` [s]."""
        t = _check_time(t_s)
        w = float(self.omega_radps)  # type: ignore[arg-type]
        arg = w * t + self.phase_rad
        th = self.amplitude_rad * math.sin(arg)
        thd = self.amplitude_rad * w * math.cos(arg)
        thdd = -w * w * th
        d = self.swing_direction
        h = (d[1], -d[0], 0.0)  # d x e_z (unit: d is a horizontal unit vector)
        r_swing = _axis_angle_f(h, th)
        spin = self.spin_rate_radps
        phi = spin * t
        cz, sz = math.cos(phi), math.sin(phi)
        rot = _matmul_f(_matmul_f(r_swing, [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]]),
                        rpy_to_matrix(self.rpy_rad).tolist())
        axis = (r_swing[0][2], r_swing[1][2], r_swing[2][2])  # R_swing e_z
        L = self.cable_length_m
        r_vec = (-L * axis[0], -L * axis[1], -L * axis[2])
        pv = self.pivot_m
        p = (pv[0] + r_vec[0], pv[1] + r_vec[1], pv[2] + r_vec[2])
        hr = _cross_f(h, r_vec)
        hhr = _cross_f(h, hr)
        v = [thd * x for x in hr]
        a = [thdd * hr[i] + thd * thd * hhr[i] for i in range(3)]
        omega = [thd * h[i] + spin * axis[i] for i in range(3)]
        ha = _cross_f(h, axis)
        alpha = [thdd * h[i] + spin * thd * ha[i] for i in range(3)]
        return _state(p, rot, v, omega, a, alpha)


@dataclass(frozen=True)
class Falling:
    """A body falling under gravity from ``start_m`` [m] with ``velocity_mps`` [m/s] at t = 0.

    ``p(t) = start + v0 tau + g tau^2 / 2`` with g = (0, 0, -gravity_mps2) and tau = t, or
    tau = t mod ``period_s`` when set (the ball restarts from the top every period). Fixed
    orientation ``rpy_rad``.
    """

    start_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float] = ZERO3
    gravity_mps2: float = GRAVITY_MPS2
    period_s: float | None = None
    rpy_rad: tuple[float, float, float] = ZERO3

    def __post_init__(self) -> None:
        """Validate finite vectors, nonnegative gravity, positive period."""
        object.__setattr__(self, 'start_m', as_vec(self.start_m, 'start_m'))
        object.__setattr__(self, 'velocity_mps', as_vec(self.velocity_mps, 'velocity_mps'))
        object.__setattr__(self, 'gravity_mps2',
                           as_float(self.gravity_mps2, 'gravity_mps2', nonnegative=True))
        if self.period_s is not None:
            object.__setattr__(self, 'period_s',
                               as_float(self.period_s, 'period_s', positive=True))
        object.__setattr__(self, 'rpy_rad', as_vec(self.rpy_rad, 'rpy_rad'))

    def state(self, t_s: float) -> ObstacleState:
        """State at time ``t_s`` [s]."""
        t = _check_time(t_s)
        tau = t if self.period_s is None else t % self.period_s
        g = (0.0, 0.0, -self.gravity_mps2)
        v0, p0 = self.velocity_mps, self.start_m
        p = [p0[i] + v0[i] * tau + 0.5 * g[i] * tau * tau for i in range(3)]
        return _state(p, rpy_to_matrix(self.rpy_rad), [v0[i] + g[i] * tau for i in range(3)],
                      ZERO3, g)


Motion = Union[Static, Linear, Circular, CableSwing, Falling]
MOTION_TYPES = (Static, Linear, Circular, CableSwing, Falling)
# The motion table of the C++ motions (cell/core/_motions.cpp, `motion_states`): the kinds
# of column 0 and the length of a `motion_row` (the extension's LINEAR ... MOTION_COLS).
MOTION_LINEAR, MOTION_CIRCULAR, MOTION_CABLE_SWING, MOTION_FALLING = 1.0, 2.0, 3.0, 4.0
MOTION_COLS = 28


def motion_row(motion: Motion) -> list[float] | None:
    """The motion's parameters as one row of the C++ motion table, None for Static.

    Layout (cell.core._motions.motion_states): [kind, R0 (9, row major), params...],
    kind 1 Linear (start, velocity, period or 0), 2 Circular (centre, e1, e2, normal,
    radius, rate, phase, co_rotate), 3 CableSwing (pivot, length, amplitude, omega,
    direction x y, spin rate, phase), 4 Falling (start, velocity, gravity, period or 0).
    The C++ repeats each motion's `state` arithmetic (test/test_world.py compares them).
    """
    if isinstance(motion, Static):
        return None
    row = [0.0] + rpy_to_matrix(motion.rpy_rad).ravel().tolist()
    if isinstance(motion, Linear):
        row += [1.0 * x for x in motion.start_m + motion.velocity_mps]
        row += [motion.period_s or 0.0]
        row[0] = MOTION_LINEAR
    elif isinstance(motion, Circular):
        e1, e2 = _plane_basis_f(motion.normal)
        row += [*motion.centre_m, *e1, *e2, *motion.normal, motion.radius_m,
                motion.rate_radps, motion.phase_rad, float(motion.co_rotate)]
        row[0] = MOTION_CIRCULAR
    elif isinstance(motion, CableSwing):
        d = motion.swing_direction
        row += [*motion.pivot_m, motion.cable_length_m, motion.amplitude_rad,
                float(motion.omega_radps), d[0], d[1],  # type: ignore[arg-type]
                motion.spin_rate_radps, motion.phase_rad]
        row[0] = MOTION_CABLE_SWING
    elif isinstance(motion, Falling):
        row += [*motion.start_m, *motion.velocity_mps, motion.gravity_mps2,
                motion.period_s or 0.0]
        row[0] = MOTION_FALLING
    else:
        raise ObstacleSpecError('motion', 'must be a motion', motion)
    return [float(x) for x in row] + [0.0] * (MOTION_COLS - len(row))

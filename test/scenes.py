"""Random moving obstacle scenes and swinging capsules shared by the distance-backend tests."""

from __future__ import annotations

import math

import numpy as np

from cell.core.obstacles import (
    Box, Composite, Cylinder, Ellipsoid, HalfSpace, Sphere, Superellipsoid, pose_matrix)
from cell.core.transforms import rpy_to_matrix
from follower_controller.core.distance import PosedObstacle

PRIMITIVES = [Sphere(0.15), Box((0.3, 0.4, 0.5)), Ellipsoid((0.1, 0.2, 0.3)),
              Cylinder(0.1, 0.6), Superellipsoid((0.2, 0.2, 0.3), 0.5, 0.8), Sphere(0.1),
              Box((0.2, 0.2, 0.2)), Cylinder(0.15, 0.3), Ellipsoid((0.2, 0.1, 0.15)),
              Superellipsoid((0.25, 0.2, 0.3), 1.4, 1.1)]
COMPOSITES = [
    Composite('union', ((Box((0.2, 0.2, 0.2)), pose_matrix([0.15, 0, 0])),
                        (Sphere(0.12), pose_matrix([-0.15, 0, 0])))),
    Composite('intersection', ((Sphere(0.3), pose_matrix([0.15, 0, 0])),
                               (Sphere(0.3), pose_matrix([-0.15, 0, 0])))),
    Composite('intersection', ((Box((0.4, 0.3, 0.3)), np.eye(4)),
                               (Cylinder(0.2, 0.5), pose_matrix([0.05, 0, 0],
                                                                rpy_to_matrix([0.3, 0, 0]))),
                               (Ellipsoid((0.3, 0.25, 0.2)), np.eye(4)))),
    Composite('intersection', ((Superellipsoid((0.2, 0.25, 0.3), 0.6, 0.9), np.eye(4)),
                               (HalfSpace(), pose_matrix([0, 0, 0.1])))),
]


def segments(rng, n_seg, t):
    """Random capsules swinging through the scene (some zero length, some pass through)."""
    base = rng.uniform(-0.3, 0.3, (n_seg, 3))
    u = rng.normal(size=(n_seg, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    length = np.where(rng.uniform(size=n_seg) < 0.2, 0.0, rng.uniform(0.1, 0.7, n_seg))
    return base, u, length, rng.uniform(0.02, 0.12, n_seg)


def segments_at(seg, t):
    base, u, length, r = seg
    c = base + 0.25 * np.sin(3.0 * t + np.arange(len(base)))[:, None] * u[::-1]
    return c - 0.5 * length[:, None] * u, c + 0.5 * length[:, None] * u, r


def make_scene(rng, shapes, half=True):
    obs = []
    if half:
        obs.append((HalfSpace(), pose_matrix([0, 0, -0.6], rpy_to_matrix([0.1, -0.05, 0])),
                    None, None))
    for shape in shapes:
        pose = pose_matrix(rng.uniform(-0.6, 0.6, 3), rpy_to_matrix(rng.uniform(-3, 3, 3)))
        obs.append((shape, pose, rng.normal(size=3) * 0.5, rng.normal(size=3)))
    return obs


def obstacles_at(scene, t, ids=None):
    out = []
    for i, (shape, pose, v, w) in enumerate(scene):
        p = pose.copy()
        if v is not None:
            p[:3, 3] += v * math.sin(t)
            p[:3, :3] = rpy_to_matrix(w * t) @ p[:3, :3]
        out.append(PosedObstacle(i if ids is None else ids[i], shape, p,
                                 None if v is None else v * math.cos(t), w))
    return out


def tick_packed(est, a, b, r, key, poses, twist, range_m):
    """One tick of a backend the way the controller calls it: `packed`, then `tick_packed`.

    twist: (2N, 3) linear then angular velocities, or None (zero velocities).
    """
    kl = est.packed(a.shape[0], key)
    kl.poses4[...] = poses
    kl.rho[...] = range_m
    if twist is not None:
        kl.twist2[...] = twist
    return est.tick_packed(kl, np.ascontiguousarray(a, dtype=float),
                           np.ascontiguousarray(b, dtype=float),
                           np.ascontiguousarray(r, dtype=float), twist is not None)

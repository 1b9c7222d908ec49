"""The look-ahead (`follower_controller.core.lookahead`): its predictor and its detours.

The predictor against the closed form of the motion it observes (a box on a circle seen by
a noisy 30 Hz camera), beside the constant-velocity extrapolation it replaces; the detour
search on a made trap (a sphere parked on the arm's nominal path): it must evade, predict
more clearance than the nominal path, and hand the law a desired tool state that is the
forward kinematics of its own joint path.
"""

from __future__ import annotations

import math

import numpy as np

from cell.core.cell_config import load_cell_config
from cell.core.obstacles.shapes import Box, Sphere
from cell.core.robot import load_robot
from follower_controller.core.controller import FollowerController
from follower_controller.core.config import ControllerConfig
from follower_controller.core.lookahead import Lookahead
from follower_controller.core.tracker import TrackStack


def _stack(ids, shapes, poses, vel, stamps) -> TrackStack:
    T = np.asarray(poses, float)
    v = np.asarray(vel, float)
    twist = np.vstack([v, np.zeros_like(v)])
    return TrackStack(list(ids), list(shapes), [(i, s) for i, s in zip(ids, shapes)], T,
                      twist, twist[:len(ids)], twist[len(ids):], np.asarray(stamps, float),
                      np.ones(len(ids)), list(stamps), float(min(stamps)))


def _lookahead() -> tuple[Lookahead, FollowerController]:
    cell = load_cell_config()
    robot = load_robot(cell.follower)
    ctl = FollowerController(ControllerConfig(lookahead=True), robot, load_robot(cell.leader),
                             cell.sync_offset)
    return ctl._lookahead, ctl


def test_the_predictor_follows_a_circle() -> None:
    la, _ = _lookahead()
    r, w, rng = 0.27, 0.83, np.random.default_rng(3)
    centre = np.array([2.0, -0.4, 1.7])

    def at(t: float) -> np.ndarray:
        return centre + r * np.array([math.cos(w * t), math.sin(w * t), 0.0])

    box = Box((0.15, 0.1, 0.13))
    t = 0.0
    for k in range(31):   # one second of frames at 30 Hz, 1.3 mm noise
        t = k / 30.0
        T = np.eye(4)
        T[:3, 3] = at(t) + rng.normal(0.0, 1.3e-3, 3)
        vel = r * w * np.array([-math.sin(w * t), math.cos(w * t), 0.0])
        st = _stack([11], [box], [T], [vel], [t])
        la._observe(st)
    h = np.array([0.5, 1.0])
    pred = la._predict(0, st, h)   # (the stack's first and only track, id 11)
    truth = np.array([at(t + x) for x in h])
    linear = st.T[0, :3, 3][None, :] + st.v[0][None, :] * h[:, None]
    err = np.linalg.norm(pred - truth, axis=1)
    err_lin = np.linalg.norm(linear - truth, axis=1)
    # constant velocity misses the chord: r (1 - cos(w h)) = 22 mm at 0.5 s, 89 mm at 1 s
    assert err_lin[1] > 0.08
    # the quadratic fit's noise grows with the extrapolation (~sigma * 30 / sqrt(N) at one
    # window ahead): ~7 mm per axis at 1 s for sigma = 1.3 mm, N = 31
    assert err[0] < 0.015 and err[1] < 0.03 and err[1] < err_lin[1] / 3


def test_a_static_track_stays_put() -> None:
    la, _ = _lookahead()
    T = np.eye(4)
    T[:3, 3] = [1.8, 0.0, 1.2]
    for k in range(20):
        st = _stack([3], [Sphere(0.1)], [T], [[0.0, 0.0, 0.0]], [k / 30.0])
        la._observe(st)
    pred = la._predict(0, st, np.array([0.3, 1.5]))
    assert np.allclose(pred, T[:3, 3], atol=1e-9)


def test_a_parked_sphere_on_the_nominal_path_is_evaded() -> None:
    la, ctl = _lookahead()
    robot = ctl.follower
    q = np.array([0.0, -1.6, 1.6, 0.0, 0.6, 0.0])
    q_ref = q + np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    T_ref = robot.frame_pose(q_ref)
    des = np.zeros((8, 3))
    des[0], des[1:4] = T_ref[:3, 3], T_ref[:3, :3]
    # a sphere where the tool passes halfway to the reference, coming at the tool at 0.3
    # m/s: staying put closes too (a trap, not a crossing the arm could wait behind)
    mid = robot.frame_pose(q + 0.5 * (q_ref - q))[:3, 3]
    here = robot.frame_pose(q)[:3, 3]
    T = np.eye(4)
    T[:3, 3] = mid
    vel = 0.3 * (here - mid) / np.linalg.norm(here - mid)
    st = _stack([5], [Sphere(0.08)], [T], [vel], [0.0])
    rows = la.desired(0.0, q, np.zeros(6), des, st, robot.elbow_up(q))
    assert la.predicted_clearance_m < 0.0          # the nominal path goes through it
    assert la.evading and rows is not None
    assert la.detour_clearance_m > la.predicted_clearance_m + la.config.improve_m
    # the rows are the FK of the detour's joint path at t = 0: where the arm is, at rest
    T_now = robot.frame_pose(q)
    assert np.allclose(rows[0], T_now[:3, 3], atol=1e-9)
    assert np.allclose(rows[1:4], T_now[:3, :3], atol=1e-9)
    assert np.allclose(rows[4:6], 0.0, atol=1e-2)   # (a forward difference over 1 ms at τ = 0)

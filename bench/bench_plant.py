"""Benchmark: per-step cost of the plant side and the simulated leader, median and p99.

Run: .venv/bin/python bench/bench_plant.py [--n 5000]
Rows: the shared integrator (RK4, the default, vs semi-implicit Euler; one C++ call each),
the arm's model update (RobotModel.kinematics in C++ and, interleaved call by call with it
so that both see the same load, the Python calls of `_reference_kinematics`: the `[ref]`
row), one plant step, the ground-truth clearance monitor (10 obstacles, 5 of them moving, +
the leader arm + the follower's self pairs: with per-pair readout, minimum only, with the
obstacle states already cached for that time (so the cost of the motions of
cell.core.obstacles is left out), and with all obstacles static), the obstacle motions alone
(the C++ rows, and the World's states built on them), a camera tick at the 1 kHz plant rate
(most ticks capture nothing) and a tick that captures a frame, and one leader step.
"""

from __future__ import annotations

import argparse
import time
from typing import Callable

import numpy as np

from cell.core.cell_config import load_cell_config
from cell.core.dynamics import DynamicsConfig, RigidBodyDynamics
from cell.core.robot import load_robot
from leader_sim.core.leader import LeaderArm
from leader_sim.core.paths import paths_from_config
from plant_sim.core.camera import CameraModel
from plant_sim.core.config import CameraConfig
from plant_sim.core.monitor import ClearanceMonitor
from plant_sim.core.plant import FollowerPlant
from plant_sim.core.world import World

Q_F = np.array([0.1, -1.2, 1.6, 0.2, 0.7, -0.3])
Q_L = np.array([-0.1, -1.0, 1.5, 0.0, 0.5, 0.2])


def obstacles(moving: bool) -> list[dict]:
    """10 obstacles: floor, 3 walls, 6 bodies (5 of them moving unless moving=False)."""
    def static(p, rpy=(0.0, 0.0, 0.0)):
        return {'type': 'static', 'position_m': list(p), 'rpy_rad': list(rpy)}
    out = [
        {'id': 1, 'name': 'floor', 'shape': {'type': 'half_space'},
         'motion': static((0.0, 0.0, 0.0))},
        {'id': 2, 'name': 'wall_x', 'shape': {'type': 'half_space'},
         'motion': static((3.5, 0.0, 0.0), (0.0, -1.5708, 0.0))},
        {'id': 3, 'name': 'wall_y', 'shape': {'type': 'half_space'},
         'motion': static((0.0, 1.8, 0.0), (1.5708, 0.0, 0.0))},
        {'id': 4, 'name': 'wall_my', 'shape': {'type': 'half_space'},
         'motion': static((0.0, -1.8, 0.0), (-1.5708, 0.0, 0.0))},
        {'id': 5, 'name': 'ball', 'shape': {'type': 'sphere', 'radius_m': 0.1},
         'motion': {'type': 'falling', 'start_m': [1.7, 0.0, 2.5], 'period_s': 2.0}},
        {'id': 6, 'name': 'box', 'shape': {'type': 'box', 'size_m': [0.2, 0.3, 0.1]},
         'motion': {'type': 'cable_swing', 'pivot_m': [1.4, 0.3, 2.4], 'cable_length_m': 0.8,
                    'amplitude_rad': 0.3, 'spin_rate_radps': 0.5}},
        {'id': 7, 'name': 'cyl', 'shape': {'type': 'cylinder', 'radius_m': 0.1,
                                           'height_m': 0.5},
         'motion': {'type': 'circular', 'centre_m': [1.5, 0.0, 1.2], 'radius_m': 0.4,
                    'rate_radps': 0.5}},
        {'id': 8, 'name': 'ell', 'shape': {'type': 'ellipsoid', 'semi_axes_m': [0.1, 0.2, 0.15]},
         'motion': {'type': 'linear', 'start_m': [1.2, -0.6, 1.2], 'velocity_mps': [0, 0.2, 0],
                    'period_s': 6.0}},
        {'id': 9, 'name': 'sphere_2', 'shape': {'type': 'sphere', 'radius_m': 0.15},
         'motion': {'type': 'circular', 'centre_m': [1.3, 0.0, 1.7], 'radius_m': 0.3,
                    'rate_radps': 1.0}},
        {'id': 10, 'name': 'superellipsoid', 'shape': {'type': 'superellipsoid',
                                                       'semi_axes_m': [0.1, 0.1, 0.1],
                                                       'e1': 0.5, 'e2': 0.5},
         'motion': static((1.9, 0.6, 1.0))},
    ]
    if not moving:
        for o in out:
            o['motion'] = static((1.5, 0.0, 1.0)) if o['shape']['type'] != 'half_space' \
                else o['motion']
    return out


def timed(fn: Callable[[int], object], n: int) -> np.ndarray:
    """Time fn(k) for k = w..w+n-1 after w = n // 10 warm-up calls (k = 0..w-1) [us]."""
    w = max(1, n // 10)
    for k in range(w):
        fn(k)
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn(w + i)
        out[i] = time.perf_counter_ns() - t0
    return out / 1e3


def timed_interleaved(fns: list[Callable[[int], object]], n: int) -> list[np.ndarray]:
    """`timed` of several functions, interleaved call by call (the same load on all) [us]."""
    w = max(1, n // 10)
    for k in range(w):
        for fn in fns:
            fn(k)
    out = np.empty((len(fns), n))
    for i in range(n):
        for j, fn in enumerate(fns):
            t0 = time.perf_counter_ns()
            fn(w + i)
            out[j, i] = time.perf_counter_ns() - t0
    return list(out / 1e3)


def main() -> None:
    """Print the benchmark table."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--n', type=int, default=5000)
    n = ap.parse_args().n
    cell = load_cell_config()
    follower, leader = load_robot(cell.follower), load_robot(cell.leader)
    g = follower.gravity(Q_F)
    rng = np.random.default_rng(0)
    taus = g + rng.normal(0.0, 5.0, (n + n // 10 + 1, 6))
    rows = []

    def pair(label: str, fa: Callable[[int], object], fb: Callable[[int], object],
             m: int = n) -> None:
        ta, tb = timed_interleaved([fa, fb], m)
        rows.extend(((label, ta), (f'{label} [ref]', tb)))

    for integ in ('rk4', 'semi_implicit_euler'):
        dyn = RigidBodyDynamics(follower, DynamicsConfig(integrator=integ), q0=Q_F)
        rows.append((f'dynamics.step ({integ})', timed(lambda k, d=dyn: d.step(taus[k], 1e-3),
                                                       n)))
    vs = rng.normal(0.0, 0.5, (n + n // 10 + 1, 6))
    pair('RobotModel.kinematics', lambda k: follower.kinematics(Q_F, vs[k]),
         lambda k: follower._reference_kinematics(Q_F, vs[k]))
    plant = FollowerPlant(load_robot(cell.follower), q0=Q_F)
    rows.append(('FollowerPlant.step (RK4)', timed(lambda k: plant.step(taus[k]), n)))
    world = World.from_config(obstacles(moving=True))
    mon = ClearanceMonitor(follower, world, leader)
    label = f'monitor.check, {mon.n_pairs} pairs'
    rows.append((f'{label}, per-pair readout', timed(
        lambda k: mon.check(k * 1e-3, Q_F, Q_L), n)))
    rows.append((f'{label}, min only', timed(
        lambda k: mon.check(k * 1e-3, Q_F, Q_L, per_pair=False), n)))
    world.states(0.5)
    rows.append((f'{label}, 5 moving, states cached', timed(
        lambda k: mon.check(0.5, Q_F, Q_L), n)))
    still = ClearanceMonitor(follower, World.from_config(obstacles(moving=False)), leader)
    rows.append((f'{label}, static obstacles', timed(
        lambda k: still.check(k * 1e-3, Q_F, Q_L), n)))
    rows.append(('World.motion_rows (5 moving, C++)', timed(
        lambda k: world.motion_rows(k * 1e-3 + 2e-4), n)))
    rows.append(('World.states (5 moving, 5 static)', timed(
        lambda k: world.states(k * 1e-3 + 1e-4), n)))
    cam = CameraModel(World.from_config(obstacles(moving=True)), CameraConfig())
    rows.append(('CameraModel.tick at 1 kHz (30 Hz frames)', timed(
        lambda k: cam.tick(k * 1e-3), n)))
    cam2 = CameraModel(World.from_config(obstacles(moving=True)), CameraConfig(latency_s=0.0))
    m = max(50, n // 30)
    rows.append(('CameraModel.tick capturing a frame (10 obst.)', timed(
        lambda k: cam2.tick(k / 30.0), m)))
    arm = LeaderArm(load_robot(cell.leader), paths_from_config({'type': 'figure_eight'}))
    rows.append(('LeaderArm.step (figure_eight, RK4)', timed(lambda k: arm.step(k * 1e-3), n)))
    print(f'{"what":52s} {"median us":>10s} {"p99 us":>10s}')
    for name, t in rows:
        print(f'{name:52s} {np.median(t):10.1f} {np.percentile(t, 99):10.1f}')


if __name__ == '__main__':
    main()

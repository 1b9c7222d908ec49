"""Benchmark: all robot-obstacle pairs per control tick, steepest descent vs coal.

A 6-segment arm (KR16-like link capsules) against 10 mixed obstacles (half-space, spheres,
boxes, ellipsoids, cylinders, a superellipsoid) that move every tick. The six variants
(two backends; all pairs, the broad phase of ``update``, and the sparse ``near`` the
controller calls, which returns only the pairs within range; the estimator runs in its C++
implementation ``_sd_estimator``, coal in the C++ batch ``_coal_pairs``) are timed side by
side on the same inputs, interleaved tick by tick so that they see the same machine load.
Prints median and p99 per tick and the error of the estimator against coal.

``--baseline DIR``: also time the steepest-descent variants of another checkout (e.g. one of
main: ``git worktree add /tmp/sd_old main`` and its built extensions) in a worker process
that imports from DIR, stepped tick by tick with this one (same scene, same inputs), and
print its rows beside these ("before" / "after").

Usage: ``.venv/bin/python bench/bench_distance.py [--ticks 2000] [--rho 0.3] [--baseline DIR]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import timeit

import numpy as np

if __name__ == '__main__' and '--worker' in sys.argv:  # import from the baseline checkout
    sys.path.insert(0, sys.argv[sys.argv.index('--worker') + 1])
else:
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from cell.core.obstacles import (  # noqa: E402
    Box, Cylinder, Ellipsoid, HalfSpace, Sphere, Superellipsoid, pose_matrix)
from cell.core.transforms import rpy_to_matrix  # noqa: E402
from follower_controller.core.distance import (  # noqa: E402
    CoalDistance, DistanceConfig, PosedObstacle, make_distance_backend)

SHAPES = [HalfSpace(), Sphere(0.15), Box((0.3, 0.4, 0.5)), Ellipsoid((0.1, 0.2, 0.3)),
          Cylinder(0.1, 0.6), Superellipsoid((0.2, 0.2, 0.3), 0.5, 0.8), Sphere(0.1),
          Box((0.2, 0.2, 0.2)), Cylinder(0.15, 0.3), Ellipsoid((0.2, 0.1, 0.15))]


def arm(t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Six capsules of a KR16-like arm in a slowly changing pose (world) [m]."""
    q1 = 0.3 * np.sin(0.7 * t_s)
    q2 = -0.4 + 0.3 * np.sin(0.5 * t_s)
    q3 = 0.2 * np.sin(0.9 * t_s)
    base = np.array([0.0, 0.0, 0.0])
    shoulder = np.array([0.0, 0.0, 0.675])
    c1, s1 = np.cos(q1), np.sin(q1)
    fwd = np.array([c1, s1, 0.0])
    a2 = shoulder + 0.26 * fwd
    elbow = a2 + 0.68 * (np.cos(q2) * fwd + np.sin(q2) * np.array([0, 0, 1.0]))
    wrist = elbow + 0.67 * (np.cos(q2 + q3) * fwd + np.sin(q2 + q3) * np.array([0, 0, 1.0]))
    flange = wrist + 0.158 * fwd
    tool = flange + 0.15 * fwd
    pts = np.array([base, shoulder, a2, elbow, wrist, flange, tool])
    return pts[:-1], pts[1:], np.array([0.2, 0.12, 0.12, 0.09, 0.07, 0.06])


def scene(rng: np.random.Generator) -> tuple[list, list]:
    """Return static base poses and per-obstacle velocities of the scene.

    Obstacles are placed near the arm (>= 0.15 m clearance at the start, so that no pair is
    in contact and the error column compares like with like).
    """
    a, b, r = arm(0.0)
    poses, vels = [], []
    for shape in SHAPES:
        if isinstance(shape, HalfSpace):
            poses.append(pose_matrix([0.0, 0.0, -0.05]))
            vels.append(np.zeros(3))
            continue
        while True:
            pose = pose_matrix([rng.uniform(0.4, 1.6), rng.uniform(-0.7, 0.7),
                                rng.uniform(0.3, 1.3)], rpy_to_matrix(rng.uniform(-3, 3, 3)))
            d = CoalDistance().update(a, b, r, [PosedObstacle(0, shape, pose)]).distance
            if d.min() > 0.15:
                break
        poses.append(pose)
        vels.append(rng.normal(size=3) * 0.1)
    return poses, vels


def obstacles_at(t_s: float, poses: list, vels: list) -> list[PosedObstacle]:
    """Obstacles moving (back and forth) and turning slowly."""
    out = []
    for i, (shape, pose, vel) in enumerate(zip(SHAPES, poses, vels)):
        p = pose.copy()
        if not isinstance(shape, HalfSpace):
            p[:3, 3] += vel * np.sin(t_s)
            p[:3, :3] = rpy_to_matrix([0.0, 0.0, 0.5 * t_s]) @ p[:3, :3]
        out.append(PosedObstacle(i, shape, p, vel * np.cos(t_s), np.array([0, 0, 0.5])))
    return out


def _inputs(tick: int, controller_size: bool, poses: list, vels: list) -> tuple:
    """The segments and obstacles of a tick (both processes make the same)."""
    t = tick * 0.001
    a, b, r = arm(t)
    if controller_size:  # the leader's 5 capsules, 2.5 m away, facing the follower
        la, lb, lr = arm(t + 0.3)
        flip = np.array([-1.0, -1.0, 1.0])
        a = np.vstack([a, la[1:] * flip + [2.5, 0, 0]])
        b = np.vstack([b, lb[1:] * flip + [2.5, 0, 0]])
        r = np.concatenate([r, lr[1:]])
    return a, b, r, obstacles_at(t, poses, vels)


def _sd_variants(rho: float, iterations: int | None) -> dict:
    """The steepest-descent variants: (label, config, sparse)."""
    extra = {} if iterations is None else {'iterations_per_tick': iterations}
    return {'all pairs': (DistanceConfig(**extra), False),
            f'broad phase {rho} m': (DistanceConfig(rho_max_m=rho, **extra), False),
            f'near {rho} m (sparse)': (DistanceConfig(**extra), True)}


def _step(est, sparse: bool, a, b, r, obs, rho: float) -> tuple:
    """One timed call: (result, elapsed [s])."""
    t0 = time.perf_counter()
    out = est.near(a, b, r, obs, rho) if sparse else est.update(a, b, r, obs)
    return out, time.perf_counter() - t0


def worker(args: argparse.Namespace) -> None:
    """The baseline's steepest-descent variants, one tick per line read from stdin.

    Replies with one JSON line per tick: the elapsed time of each variant [s] and the
    all-pairs distances.
    """
    global SHAPES
    if args.controller_size:
        SHAPES = SHAPES + SHAPES[1:] + [Sphere(0.12)]
    poses, vels = scene(np.random.default_rng(0))
    variants = _sd_variants(args.rho, args.iterations)
    backends = {k: (make_distance_backend(c), sparse) for k, (c, sparse) in variants.items()}
    print('ready', flush=True)
    for line in sys.stdin:
        a, b, r, obs = _inputs(int(line), args.controller_size, poses, vels)
        times, dist = {}, None
        for key, (est, sparse) in backends.items():
            out, times[key] = _step(est, sparse, a, b, r, obs, args.rho)
            if key == 'all pairs':
                dist = out.distance.tolist()
        print(json.dumps({'t': times, 'd': dist}), flush=True)


def _start_baseline(args: argparse.Namespace) -> subprocess.Popen:
    """The worker process on the baseline checkout, once it has made its estimators."""
    cmd = [sys.executable, os.path.abspath(__file__), '--worker', os.path.abspath(args.baseline),
           '--rho', str(args.rho)]
    if args.iterations is not None:
        cmd += ['--iterations', str(args.iterations)]
    if args.controller_size:
        cmd.append('--controller-size')
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            cwd=os.path.abspath(args.baseline))
    if proc.stdout.readline().strip() != 'ready':
        raise SystemExit('bench_distance: the baseline worker did not start')
    return proc


def main() -> None:
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--ticks', type=int, default=2000)
    parser.add_argument('--rho', type=float, default=0.3, help='broad-phase rho_max_m [m]')
    parser.add_argument('--iterations', type=int, default=None,
                        help='estimator iterations per tick (default: DistanceConfig)')
    parser.add_argument('--controller-size', action='store_true',
                        help='the controller case: 20 obstacles, 6 follower + 5 leader capsules')
    parser.add_argument('--baseline', default=None,
                        help='checkout whose steepest-descent variants run beside these')
    parser.add_argument('--worker', default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker is not None:
        worker(args)
        return
    rng = np.random.default_rng(0)
    global SHAPES
    if args.controller_size:
        SHAPES = SHAPES + SHAPES[1:] + [Sphere(0.12)]
    poses, vels = scene(rng)
    extra = {} if args.iterations is None else {'iterations_per_tick': args.iterations}
    variants = {
        ('steepest_descent', 'all pairs'): DistanceConfig(**extra),
        ('steepest_descent', f'broad phase {args.rho} m'): DistanceConfig(
            rho_max_m=args.rho, **extra),
        ('coal', 'all pairs'): DistanceConfig(distance_backend='coal'),
        ('coal', f'broad phase {args.rho} m'): DistanceConfig(
            distance_backend='coal', rho_max_m=args.rho),
    }
    near_keys = [('steepest_descent', f'near {args.rho} m (sparse)'),
                 ('coal', f'near {args.rho} m (sparse)')]
    for key in near_keys:
        variants[key] = DistanceConfig(distance_backend=key[0], **(
            extra if key[0] == 'steepest_descent' else {}))
    backends = {k: make_distance_backend(c) for k, c in variants.items()}
    times = {k: [] for k in variants}
    first_call = {}
    evaluated = {k: [] for k in variants}
    errors, n_pen = [], []
    base = _start_baseline(args) if args.baseline else None
    base_times = {k: [] for k in _sd_variants(args.rho, args.iterations)}
    base_gap = []
    warm = 50
    for tick in range(args.ticks + warm):
        a, b, r, obs = _inputs(tick, args.controller_size, poses, vels)
        if base is not None:  # the baseline's tick runs while this one does
            base.stdin.write(f'{tick}\n')
            base.stdin.flush()
        outs = {}
        for key, est in backends.items():
            sparse = key in near_keys
            outs[key], elapsed = _step(est, sparse, a, b, r, obs, args.rho)
            if tick == 0:
                first_call[key] = elapsed
            if tick >= warm:
                times[key].append(elapsed)
                evaluated[key].append(len(outs[key].distance) if sparse
                                      else int(outs[key].evaluated.sum()))
        if tick >= warm:
            sd = outs[('steepest_descent', 'all pairs')]
            ref = outs[('coal', 'all pairs')]
            outside = ref.distance + np.repeat(r, len(SHAPES)) > 0.01  # axis not in contact
            errors.append(np.abs(sd.distance - ref.distance)[outside].max())
            n_pen.append(int((~outside).sum()))
        if base is not None:
            reply = json.loads(base.stdout.readline())
            if tick >= warm:
                for key, elapsed in reply['t'].items():
                    base_times[key].append(elapsed)
                base_gap.append(float(np.max(np.abs(
                    np.array(reply['d']) - outs[('steepest_descent', 'all pairs')].distance))))
    if base is not None:
        base.stdin.close()
        base.wait()
    x = np.random.default_rng(1).random((60, 3))
    floor_mul = min(timeit.repeat(lambda: x * x, number=2000, repeat=5)) / 2000
    floor_dot = min(timeit.repeat(lambda: np.einsum('ij,ij->i', x, x), number=2000,
                                  repeat=5)) / 2000
    n_seg = 11 if args.controller_size else 6
    n_pairs = n_seg * len(SHAPES)
    print(f'all pairs of {n_seg} capsules x {len(SHAPES)} mixed obstacles ({n_pairs} pairs), '
          f'{args.ticks} ticks, moving obstacles, load avg {os.getloadavg()[0]:.2f}')
    print(f'{"backend":18s} {"pairs":26s} {"evaluated":>9s} {"median [us]":>12s} '
          f'{"p99 [us]":>10s}')
    for key in variants:
        us = np.array(times[key]) * 1e6
        print(f'{key[0]:18s} {key[1]:26s} {np.mean(evaluated[key]):9.1f} '
              f'{np.median(us):12.1f} {np.percentile(us, 99):10.1f}')
    if base is not None:
        print(f'\nsteepest descent before ({args.baseline}) and after (this checkout), the same '
              f'ticks interleaved [us]')
        print(f'{"pairs":26s} {"before median":>14s} {"p99":>8s} {"after median":>13s} '
              f'{"p99":>8s} {"speed-up":>9s}')
        for label, before in base_times.items():
            b_us = np.array(before) * 1e6
            a_us = np.array(times[('steepest_descent', label)]) * 1e6
            print(f'{label:26s} {np.median(b_us):14.1f} {np.percentile(b_us, 99):8.1f} '
                  f'{np.median(a_us):13.1f} {np.percentile(a_us, 99):8.1f} '
                  f'{np.median(b_us) / np.median(a_us):8.2f}x')
        print(f'max |after - before| all-pairs distance over the ticks {max(base_gap) * 1e3:.3f} '
              f'mm (median tick {np.median(base_gap) * 1e3:.4f} mm)')
    print('evaluated: pairs evaluated exactly per tick (sparse near: pairs returned, those '
          'within range)')
    cfg = variants[('steepest_descent', 'all pairs')]
    print(f'steepest descent: {cfg.iterations_per_tick} iteration(s)/tick, step '
          f'{cfg.step_normal_m * 1e3:.1f} mm; max |sd - coal| over all non-contact pairs and '
          f'ticks {max(errors) * 1e3:.3f} mm (median of per-tick max '
          f'{np.median(errors) * 1e3:.4f} mm); pairs with the axis in contact: '
          f'{np.mean(n_pen):.1f} per tick')
    first = first_call[('steepest_descent', 'all pairs')]
    print(f'steepest descent first call (relayout: the parts described to the estimator): '
          f'{first * 1e3:.0f} ms')
    print(f'numpy call floor on this machine: x * x on (60, 3) {floor_mul * 1e6:.2f} us, '
          f'row-wise einsum {floor_dot * 1e6:.2f} us')


if __name__ == '__main__':
    main()

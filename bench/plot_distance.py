"""Figure in the style of thesis fig. 4.8: an arm moving near a box, estimated distances.

Top: snapshots of a planar three-link arm (capsule axes) moving near a rotated box, with the
shortest-distance lines of the steepest-descent estimator (thesis 4.15) from each link to the
box. Bottom: the estimator's clearance per link against coal's exact signed distance over
time (1 kHz ticks, warm-started, ``iterations_per_tick`` of the default config), and their
difference.

Usage: ``.venv/bin/python bench/plot_distance.py [--out out/fig48.png]``
"""

from __future__ import annotations

import argparse
import os
import sys

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from cell.core.obstacles import Box, pose_matrix  # noqa: E402
from cell.core.transforms import rpy_to_matrix  # noqa: E402
from follower_controller.core.distance import (  # noqa: E402
    CoalDistance, DistanceConfig, PosedObstacle, SteepestDescentDistance)

LINKS_M = (0.6, 0.5, 0.35)
RADIUS_M = 0.04
BOX = Box((0.32, 0.5, 0.26))
BOX_POSE = pose_matrix([0.9, 0.0, 0.32], rpy_to_matrix([0.0, 0.45, 0.0]))
COLORS = ('tab:blue', 'tab:orange', 'tab:green')


def arm_points(t_s: float) -> np.ndarray:
    """Joint positions (4, 3) of the planar arm (x-z plane) at time t [m]."""
    q = np.array([1.05 + 0.45 * np.sin(1.3 * t_s), -1.25 + 0.55 * np.sin(1.9 * t_s + 0.4),
                  -0.6 + 0.7 * np.sin(2.3 * t_s + 1.0)])
    pts = [np.zeros(3)]
    angle = 0.0
    for qi, li in zip(q, LINKS_M):
        angle += qi
        pts.append(pts[-1] + li * np.array([np.cos(angle), 0.0, np.sin(angle)]))
    return np.array(pts)


def box_outline() -> np.ndarray:
    """Corners of the box section in the x-z plane (closed polygon) [m]."""
    hx, _, hz = 0.5 * np.asarray(BOX.size_m)
    corners = np.array([[-hx, 0, -hz], [hx, 0, -hz], [hx, 0, hz], [-hx, 0, hz], [-hx, 0, -hz]])
    return corners @ BOX_POSE[:3, :3].T + BOX_POSE[:3, 3]


def main() -> None:
    """Simulate, then write the PNG."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', default='out/fig48.png')
    parser.add_argument('--duration', type=float, default=3.0, help='[s]')
    args = parser.parse_args()
    cfg = DistanceConfig()
    sd, ref = SteepestDescentDistance(cfg), CoalDistance()
    obs = [PosedObstacle(1, BOX, BOX_POSE)]
    r = np.full(3, RADIUS_M)
    n = int(round(args.duration / cfg.dt_s))
    times = np.arange(n) * cfg.dt_s
    d_sd = np.empty((n, 3))
    d_cd = np.empty((n, 3))
    snaps = []
    snap_every = n // 6
    for k, t in enumerate(times):
        pts = arm_points(t)
        out = sd.update(pts[:-1], pts[1:], r, obs)
        d_sd[k] = out.distance
        d_cd[k] = ref.update(pts[:-1], pts[1:], r, obs).distance
        if k % snap_every == snap_every // 2:
            snaps.append((t, pts, out.point_robot.copy(), out.point_obstacle.copy()))
    fig = plt.figure(figsize=(11, 7.6))
    grid = fig.add_gridspec(3, len(snaps), height_ratios=[1.3, 1.0, 0.55], hspace=0.5,
                            top=0.9, bottom=0.07, left=0.07, right=0.98)
    outline = box_outline()
    for i, (t, pts, pr, po) in enumerate(snaps):
        ax = fig.add_subplot(grid[0, i])
        ax.fill(outline[:, 0], outline[:, 2], color='0.8', edgecolor='0.3')
        ax.plot(pts[:, 0], pts[:, 2], '-o', color='k', lw=2.5, ms=3)
        for j in range(3):
            ax.plot([pr[j, 0], po[j, 0]], [pr[j, 2], po[j, 2]], '-', color=COLORS[j], lw=1.5)
            ax.plot(po[j, 0], po[j, 2], '.', color=COLORS[j], ms=6)
        ax.set_title(f't = {t:.2f} s', fontsize=9)
        ax.set_aspect('equal')
        ax.set_xlim(-0.3, 1.3)
        ax.set_ylim(-0.35, 1.25)
        ax.tick_params(labelsize=7)
        if i == 0:
            ax.set_ylabel('z [m]')
        else:
            ax.set_yticklabels([])
        ax.set_xlabel('x [m]', fontsize=8)
    ax = fig.add_subplot(grid[1, :])
    for j in range(3):
        ax.plot(times, d_cd[:, j], '-', color=COLORS[j], lw=3.0, alpha=0.35,
                label=f'link {j + 1} coal (exact)')
        ax.plot(times, d_sd[:, j], '--', color=COLORS[j], lw=1.2,
                label=f'link {j + 1} steepest descent')
    ax.axhline(0.0, color='k', lw=0.6)
    ax.set_ylabel('clearance [m]')
    ax.set_title('capsule-box clearance: estimator (4.15, warm-started, '
                 f'{cfg.iterations_per_tick} iteration/tick at 1 kHz) vs coal', fontsize=10)
    ax.legend(fontsize=7, ncol=3, loc='upper right')
    ax.grid(alpha=0.3)
    ax = fig.add_subplot(grid[2, :])
    for j in range(3):
        ax.plot(times, (d_sd[:, j] - d_cd[:, j]) * 1e3, color=COLORS[j], lw=1.0)
    ax.set_xlabel('t [s]')
    ax.set_ylabel('sd - coal [mm]')
    err = np.abs(d_sd - d_cd)
    ax.set_title(f'max |error| {err.max() * 1e3:.3f} mm (after the first tick: '
                 f'{err[1:].max() * 1e3:.3f} mm)', fontsize=9)
    ax.grid(alpha=0.3)
    fig.suptitle('Shortest distances between a moving arm and a box (cf. thesis fig. 4.8)')
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f'wrote {args.out}; max |sd - coal| = {err.max() * 1e3:.3f} mm, '
          f'min clearance {d_cd.min():.3f} m')


if __name__ == '__main__':
    main()

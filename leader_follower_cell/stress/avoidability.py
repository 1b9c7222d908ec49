"""Whether a scenario is avoidable, decided before the run (:func:`classify`).

The rule is :class:`~leader_follower_cell.stress.rules.AvoidabilityRules`'s, explained in
:mod:`leader_follower_cell.stress`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from leader_follower_cell.stress.geometry import (arm_distance, cell_geometry, CellGeometry,
                                                  clearances, coal_distance, CoalPart)
from leader_follower_cell.stress.rules import Avoidability, AvoidabilityRules, ObstacleCheck


def obstacle_speed_mps(motion: Any, r_rot_m: float, duration_s: float,
                       dt_s: float = 0.01) -> float:
    """Largest surface speed of a moving frame over [0, duration_s]: max |v| + |w| r [m/s]."""
    best = 0.0
    for t in np.arange(0.0, duration_s + 1e-9, dt_s):
        st = motion.state(float(t))
        best = max(best, float(np.linalg.norm(st.linear_velocity))
                   + float(np.linalg.norm(st.angular_velocity)) * r_rot_m)
    return best


def classify(scenario: Any, rules: AvoidabilityRules = AvoidabilityRules()) -> Avoidability:
    """Decide whether a scenario's obstacles are avoidable (package docstring).

    Args:
        scenario: a `cell.core.scenario.Scenario` (e.g. `load_spec(generate_scenario(k))`).
        rules: the thresholds.

    The initial configurations are the run's own
    (`leader_follower_cell.assembly.initial_configurations`); the leader's later ones the thesis IK
    of its path, each nearest the one before.
    """
    from cell.core.initial_pose import initial_configuration, InitialPoseError
    from cell.core.obstacles import bounding_sphere, HalfSpace
    from cell.core.transforms import pose
    from leader_follower_cell.assembly import initial_configurations, leader_config_for
    from leader_sim.core.paths import paths_from_config

    geo = cell_geometry()
    lcfg = leader_config_for(scenario)
    q_l0, q_f0 = initial_configurations(scenario, geo.cell, lcfg)
    path = paths_from_config(scenario.leader['path'])
    times = np.arange(0.0, scenario.duration_s + 1e-9, rules.sample_dt_s)
    leader_poses, leader_speed = [], 0.0
    q = q_l0
    for t in times:
        st = path.state(float(t))
        leader_speed = max(leader_speed, float(np.linalg.norm(st.linear_velocity)))
        try:
            q = initial_configuration(geo.leader.robot, pose(st.position, st.rotation),
                                      elbow='any', preferred_q=q).q
        except InitialPoseError:
            pass  # out of reach: the leader stays where it was
        leader_poses.append(geo.leader.body_poses(q))
    follower0 = geo.follower.body_poses(q_f0)
    v_f = geo.follower.tool_speed_mps(q_f0)
    limit = rules.speed_fraction * v_f
    checks = []
    for ob in scenario.obstacles:
        c, r = bounding_sphere(ob.shape)
        r_rot = 0.0 if isinstance(ob.shape, HalfSpace) else float(np.linalg.norm(c)) + float(r)
        speed = obstacle_speed_mps(ob.motion, r_rot, scenario.duration_s, rules.sample_dt_s)
        start, column, leader = clearances(geo, ob, follower0, times, leader_poses)
        checks.append(_check(ob.id, ob.name, speed, start, column, leader, limit, rules))
    # the leader arm as the follower's obstacle
    start = min(arm_distance([CoalPart(b.geometry)], T, geo.follower, follower0)
                for b, T in zip(geo.leader.bodies, leader_poses[0]))
    column = min(coal_distance(b.geometry, T, geo.column, geo.column_pose)
                 for lp in leader_poses for b, T in zip(geo.leader.bodies, lp))
    checks.append(_check(-1, 'leader_arm', leader_speed, start, column, math.inf, limit, rules))
    checks.append(_reference_check(geo, path, times, q_f0, rules))
    return Avoidability(all(not c.reasons for c in checks), v_f, limit, tuple(checks))


def _reference_check(geo: CellGeometry, path: Any, times: np.ndarray, q_f0: np.ndarray,
                     rules: AvoidabilityRules) -> ObstacleCheck:
    """Whether the follower can follow its reference at all (the 'reference' check, id -2).

    The reference is the leader's path composed with the cell's offset; its thesis IK on
    the follower's initial elbow branch, each sample nearest the one before, must exist at
    every sample, move no joint faster than `reference_speed_fraction` of its speed limit
    between samples (a path that leaves the branch's reach shows as a jump of a joint by
    ~π: the arm has to cross its limits) and stay `reference_limit_margin_rad` inside the
    joint limits. A follower whose reference leaves its reach is held at its limits, where
    it has lost the joints an escape from an obstacle needs: such a seed is judged on
    divergence only.
    """
    from cell.core.initial_pose import initial_configuration, InitialPoseError
    from cell.core.sync_reference import compose_offset
    from cell.core.transforms import pose

    robot = geo.follower.robot
    elbow = 'up' if robot.elbow_up(q_f0) else 'down'
    lo, hi = robot.limits.lower, robot.limits.upper
    vmax = np.asarray(robot.limits.velocity, dtype=float) * rules.reference_speed_fraction
    reasons: list[str] = []
    q_prev, t_prev = np.asarray(q_f0, dtype=float), 0.0
    for t in times:
        des = compose_offset(path.state(float(t)), geo.cell.sync_offset)
        try:
            q = initial_configuration(robot, pose(des.position, des.rotation), elbow=elbow,
                                      preferred_q=q_prev).q
        except InitialPoseError:
            reasons.append(f"the follower's reference leaves its reach at t = {t:.2f} s")
            break
        dt = float(t) - t_prev
        if dt > 0.0:
            rate = np.abs(q - q_prev) / dt
            j = int(np.argmax(rate / vmax))
            if rate[j] > vmax[j]:
                reasons.append(f"the follower's reference needs A{j + 1} at {rate[j]:.1f} "
                               f'rad/s at t = {t:.2f} s (> {vmax[j]:.1f}: off its elbow-'
                               f'{elbow} branch)')
                break
        room = np.minimum(q - lo, hi - q)
        j = int(np.argmin(room))
        if room[j] < rules.reference_limit_margin_rad:
            reasons.append(f"the follower's reference takes A{j + 1} to "
                           f'{math.degrees(room[j]):.1f} deg from its limit at t = {t:.2f} s')
            break
        q_prev, t_prev = q, float(t)
    return ObstacleCheck(-2, 'reference', 0.0, math.inf, math.inf, math.inf, tuple(reasons))


def _check(oid: int, name: str, speed: float, start: float, column: float, leader: float,
           limit: float, rules: AvoidabilityRules) -> ObstacleCheck:
    reasons = []
    if speed > limit:
        reasons.append(f'speed {speed:.2f} m/s > {limit:.2f} m/s')
    if start < rules.start_margin_m:
        reasons.append(f"starts {1e3 * start:.0f} mm from the follower's meshes "
                       f'(< {1e3 * rules.start_margin_m:.0f} mm)')
    if column < rules.column_margin_m:
        reasons.append(f'comes {1e3 * column:.0f} mm from the fixed column '
                       f'(< {1e3 * rules.column_margin_m:.0f} mm)')
    if leader < rules.leader_margin_m:
        reasons.append(f'the leader reaches {1e3 * leader:.0f} mm to it '
                       f'(< {1e3 * rules.leader_margin_m:.0f} mm)')
    return ObstacleCheck(oid, name, speed, start, column, leader, tuple(reasons))

"""Ground-truth clearance monitor (plant_sim/core/monitor.py): the controller's capsule
view against independent closed forms, and the monitor's interface.

(The real-shape pairs are checked against coal on independent placements in
test_mesh_monitor.py.) Capsule endpoints come from RobotModel.segments (batched homogeneous
transforms), not from the monitor's Pinocchio twin. Capsule vs half-space and vs sphere
distances are computed by hand (signed, penetration included); capsule vs capsule (leader
and self pairs) by brute-force sampling of both segments, within the sampling bound.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from cell.core.cell_config import load_cell_config
from cell.core.robot import load_robot
from plant_sim.core.errors import WorldError
from plant_sim.core.monitor import bounding_capsule, ClearanceMonitor, KIND_LEADER, KIND_SELF
from plant_sim.core.world import World

FLOOR_Z = 0.05
OBSTACLES = [
    {'id': 1, 'name': 'floor', 'shape': {'type': 'half_space'},
     'motion': {'type': 'static', 'position_m': [0.0, 0.0, FLOOR_Z]}},
    # a wall behind the follower: solid for x >= 3.2, outward normal -x (Ry(-90°) z)
    {'id': 2, 'name': 'wall', 'shape': {'type': 'half_space'},
     'motion': {'type': 'static', 'position_m': [3.2, 0.0, 0.0],
                'rpy_rad': [0.0, -math.pi / 2, 0.0]}},
    {'id': 3, 'name': 'ball', 'shape': {'type': 'sphere', 'radius_m': 0.15},
     'motion': {'type': 'circular', 'centre_m': [1.8, 0.0, 1.1], 'radius_m': 0.3,
                'rate_radps': 1.0}},
    {'id': 4, 'name': 'big', 'shape': {'type': 'sphere', 'radius_m': 0.3},
     'motion': {'type': 'static', 'position_m': [1.9, 0.5, 0.8]}},
]


@pytest.fixture(scope='module')
def cell():
    return load_cell_config()


@pytest.fixture(scope='module')
def robots(cell):
    return load_robot(cell.follower), load_robot(cell.leader)


@pytest.fixture(scope='module')
def world():
    return World.from_config(OBSTACLES)


def point_segment(p, a, b):
    d = b - a
    t = np.clip(((p - a) @ d) / (d @ d), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * d)))


def segment_segment_sampled(a0, b0, a1, b1, n=401):
    s = np.linspace(0.0, 1.0, n)[:, None]
    P = a0 + s * (b0 - a0)
    Q = a1 + s * (b1 - a1)
    d = np.sqrt(((P[:, None, :] - Q[None, :, :]) ** 2).sum(axis=-1)).min()
    bound = 0.5 * (np.linalg.norm(b0 - a0) + np.linalg.norm(b1 - a1)) / (n - 1)
    return float(d), float(bound)


def random_qs(rng, robot, n):
    lo, hi = robot.limits.lower, robot.limits.upper
    return [rng.uniform(0.8 * lo, 0.8 * hi) for _ in range(n)]


def capsule_view(follower, leader, world, t, qf, ql, *, self_pairs=True):
    """(lower, upper) bounds of the smallest capsule distance and the pair names that attain
    a lower bound within 1e-6 of the minimum: obstacles by closed form (exact), capsule
    pairs by sampling (within its bound)."""
    seg = follower.segments(qf)
    names = [c.name for c in follower.capsules]
    states = world.states(t)
    vals = []  # (lower, upper, name)
    for i, c in enumerate(names):
        a, b, r = seg.a[i], seg.b[i], seg.radius[i]
        for w in states:
            if w.obstacle.name in ('floor', 'wall'):
                n, p0 = w.pose[:3, 2], w.pose[:3, 3]
                d = min(n @ (a - p0), n @ (b - p0)) - r
            else:
                d = point_segment(w.pose[:3, 3], a, b) - r - w.obstacle.shape.radius_m
            vals.append((d, d, f'follower/{c}~{w.obstacle.name}'))
        if leader is not None:
            sl = leader.segments(ql)
            for j, lc in enumerate(names):
                d, bound = segment_segment_sampled(a, b, sl.a[j], sl.b[j])
                d -= r + sl.radius[j]
                vals.append((d - bound, d, f'follower/{c}~leader/{lc}'))
    if self_pairs:
        for i, j in follower.self_pairs:
            d, bound = segment_segment_sampled(seg.a[i], seg.b[i], seg.a[j], seg.b[j])
            d -= seg.radius[i] + seg.radius[j]
            vals.append((d - bound, d, f'follower/{names[i]}~follower/{names[j]}'))
    lo = min(v[0] for v in vals)
    hi = min(v[1] for v in vals)
    return lo, hi, {v[2] for v in vals if v[0] <= hi + 1e-9}


def test_capsule_view_matches_closed_forms(robots, world):
    follower, leader = robots
    mon = ClearanceMonitor(follower, world, leader)
    rng = np.random.default_rng(0)
    n_neg = 0
    for i, (qf, ql) in enumerate(zip(random_qs(rng, follower, 12), random_qs(rng, leader, 12))):
        if i % 2:  # the arms reaching towards each other: their capsules meet
            qf[0], ql[0] = rng.uniform(-0.2, 0.2, 2)
            qf[1], ql[1] = -0.1, -0.1
            qf[2], ql[2] = rng.uniform(-0.3, 0.3, 2)
        t = 0.37 * i
        rep = mon.check(t, qf, ql)
        lo, hi, names = capsule_view(follower, leader, world, t, qf, ql)
        assert lo - 1e-6 <= rep.capsule_min_distance_m <= hi + 1e-6
        assert rep.capsule_min_pair in names
        n_neg += hi < 0.0
    assert n_neg > 2, 'no penetrating capsule case was exercised'


def test_capsule_view_without_leader_and_self_pairs(robots, world):
    follower, _ = robots
    mon = ClearanceMonitor(follower, world, None, self_pairs=False)
    q = np.array([0.1, -1.2, 1.3, 0.2, 0.5, 0.1])
    rep = mon.check(0.3, q)
    lo, hi, names = capsule_view(follower, None, world, 0.3, q, None, self_pairs=False)
    assert rep.capsule_min_distance_m == pytest.approx(hi, abs=1e-9) and lo == hi
    assert rep.capsule_min_pair in names
    assert not any('~leader/' in n or '~follower/' in n for n in mon.capsule_pair_names)


def test_collision_flag_and_min_pair(robots):
    """A ball on the camera tool's axis, 30 mm beyond its end face: the real tool (a
    cylinder r = 50 mm) is cut 20 mm deep, the tool capsule (its own radius) deeper."""
    follower, _ = robots
    q = np.array([0.0, -1.2, 1.6, 0.0, 0.5, 0.0])
    data = follower.model.createData()
    pin.framesForwardKinematics(follower.model, data, q)
    T = data.oMf[follower.model.getFrameId('camera_tool')]
    axis = T.rotation[:, 0]  # the tool's cylinder runs 0.15 m along the frame's x
    end = T.translation + 0.15 * axis
    centre = end + 0.03 * axis
    ball = {'id': 9, 'name': 'ball', 'shape': {'type': 'sphere', 'radius_m': 0.05},
            'motion': {'type': 'static', 'position_m': centre.tolist()}}
    world = World.from_config([ball])
    mon = ClearanceMonitor(follower, world, None, self_pairs=False)
    rep = mon.check(0.0, q)
    assert rep.collision and rep.min_pair == 'follower/camera_tool~ball'
    assert rep.min_distance_m == pytest.approx(0.03 - 0.05, abs=1e-7)
    seg = follower.segments(q)
    tool = [c.name for c in follower.capsules].index('tool')
    expected_caps = point_segment(centre, seg.a[tool], seg.b[tool]) - seg.radius[tool] - 0.05
    assert rep.capsule_min_distance_m <= expected_caps + 1e-9
    slim = mon.check(0.0, q, per_pair=False)
    assert slim.distances_m is None
    assert slim.min_distance_m == pytest.approx(rep.min_distance_m, abs=1e-9)
    # away from the ball: no collision; nearest points are |d| apart, on the ball's surface
    q2 = q.copy()
    q2[0] = 0.5
    rep2 = mon.check(0.0, q2)
    assert not rep2.collision
    k = mon.pair_names.index('follower/camera_tool~ball')
    p1, p2 = mon.nearest_points(k)
    assert np.linalg.norm(p1 - p2) == pytest.approx(rep2.distances_m[k], abs=1e-7)
    assert np.linalg.norm(p2 - centre) == pytest.approx(0.05, abs=1e-7)


def test_pair_bookkeeping(robots, world):
    follower, leader = robots
    full = ClearanceMonitor(follower, world, leader)
    shapes = sorted({n.split('~')[0] for n in full.pair_names})
    n_self = int((full.pair_kinds == KIND_SELF).sum())
    assert full.n_pairs == len(shapes) * (len(world) + len(shapes)) + n_self
    assert n_self > 0 and (full.pair_kinds == KIND_LEADER).sum() == len(shapes) ** 2
    # the self_only capsules (the base's) meet only the arm's own capsules
    n_env = sum(not c.self_only for c in follower.capsules)
    n_lead = sum(not c.self_only for c in leader.capsules)
    assert n_env < len(follower.capsules)   # (the file has one: the test can fail)
    assert len(full.capsule_pair_names) == (n_env * (len(world) + n_lead)
                                            + len(follower.self_pairs))
    base = [c.name for c in follower.capsules if c.self_only]
    assert not any(n.split('~')[0] == f'follower/{b}' and 'follower/' not in n.split('~')[1]
                   for n in full.capsule_pair_names for b in base)
    no_self = ClearanceMonitor(follower, world, None, self_pairs=False)
    assert no_self.n_pairs == len(shapes) * len(world)
    with pytest.raises(WorldError, match='q_leader'):
        full.check(0.0, np.zeros(6))
    rep = full.check(0.0, np.zeros(6), np.zeros(6))
    per = full.min_per_obstacle(rep.distances_m)
    assert set(per) == {1, 2, 3, 4}
    assert per[1] == pytest.approx(min(d for d, n in zip(rep.distances_m, full.pair_names)
                                       if n.endswith('~floor')))
    with pytest.raises(WorldError, match='exact_below_m'):
        ClearanceMonitor(follower, world, None, exact_below_m=-1.0)


def test_union_parts_and_unsupported_shapes(robots):
    follower, _ = robots
    parts = [{'shape': {'type': 'sphere', 'radius_m': 0.1}, 'xyz_m': [0.0, 0.0, 0.0]},
             {'shape': {'type': 'sphere', 'radius_m': 0.1}, 'xyz_m': [0.0, 0.4, 0.0]}]
    union = {'id': 5, 'name': 'pair',
             'shape': {'type': 'composite', 'op': 'union', 'children': parts},
             'motion': {'type': 'static', 'position_m': [1.6, 0.0, 1.0]}}
    mon = ClearanceMonitor(follower, World.from_config([union]), None, self_pairs=False)
    assert 'follower/camera_tool~pair#1' in mon.pair_names
    q = np.array([0.0, -1.2, 1.6, 0.0, 0.5, 0.0])
    rep = mon.check(0.0, q)
    seg = follower.segments(q)
    # the capsule view: closed forms over both parts
    expected = min(point_segment(np.array([1.6, y, 1.0]), a, b) - r - 0.1
                   for y in (0.0, 0.4) for a, b, r in zip(seg.a, seg.b, seg.radius))
    assert rep.capsule_min_distance_m == pytest.approx(expected, abs=1e-7)
    children = [{'shape': {'type': 'half_space'}},
                {'shape': {'type': 'half_space'}, 'rpy_rad': [math.pi, 0.0, 0.0],
                 'xyz_m': [0.0, 0.0, -0.1]}]  # an unbounded slab: no convex hull
    slab = {'id': 6, 'name': 'slab',
            'shape': {'type': 'composite', 'op': 'intersection', 'children': children}}
    with pytest.raises(WorldError, match=r'obstacle 6 \(slab\)'):
        ClearanceMonitor(follower, World.from_config([slab]), None)


def test_checks_depend_on_their_inputs_only(robots):
    """Moving obstacles of every motion: the same (t, q) gives the same numbers whatever was
    checked before, within GJK's tolerance, and bit for bit for the same sequence."""
    follower, leader = robots
    swing = {'id': 8, 'name': 'pair', 'shape': {'type': 'composite', 'op': 'union', 'children': [
        {'shape': {'type': 'sphere', 'radius_m': 0.1}},
        {'shape': {'type': 'box', 'size_m': [0.1, 0.2, 0.3]}, 'xyz_m': [0.0, 0.4, 0.0],
         'rpy_rad': [0.3, 0.2, 0.1]}]},
        'motion': {'type': 'cable_swing', 'pivot_m': [1.4, 0.3, 2.4], 'cable_length_m': 0.8,
                   'amplitude_rad': 0.3, 'spin_rate_radps': 0.5}}
    falling = {'id': 9, 'name': 'drop', 'shape': {'type': 'sphere', 'radius_m': 0.1},
               'motion': {'type': 'falling', 'start_m': [1.7, 0.0, 2.5], 'period_s': 2.0}}
    world = World.from_config(OBSTACLES + [swing, falling])
    a = ClearanceMonitor(follower, world, leader)
    b = ClearanceMonitor(follower, world, leader)
    rng = np.random.default_rng(3)
    qs = list(zip(random_qs(rng, follower, 20), random_qs(rng, leader, 20)))
    seq_a = [a.check(0.13 * i, qf, ql) for i, (qf, ql) in enumerate(qs)]
    seq_b = [b.check(0.13 * i, qf, ql) for i, (qf, ql) in enumerate(qs)]
    for x, y in zip(seq_a, seq_b):
        assert x.distances_m.tobytes() == y.distances_m.tobytes()
        assert (x.min_pair, x.capsule_min_distance_m) == (y.min_pair, y.capsule_min_distance_m)
    for i in reversed(range(len(qs))):  # the other order
        rep = a.check(0.13 * i, *qs[i])
        assert rep.distances_m == pytest.approx(seq_a[i].distances_m, abs=1e-8)
        assert rep.min_pair == seq_a[i].min_pair


def test_bounding_capsule_contains_the_points():
    rng = np.random.default_rng(4)
    for shape in ((0.3, 0.1, 0.05), (0.1, 0.1, 0.1), (1.0, 0.01, 0.01)):
        P = rng.normal(size=(300, 3)) * shape @ np.linalg.qr(rng.normal(size=(3, 3)))[0]
        a, b, r = bounding_capsule(P)
        assert point_segment_all(P, a, b).max() <= r
        # not much larger than needed: the radius is at most the points' spread about the axis
        assert r <= np.linalg.norm(P - P.mean(axis=0), axis=1).max() + 1e-9


def point_segment_all(P, a, b):
    d = b - a
    t = np.clip(((P - a) @ d) / max(d @ d, 1e-300), 0.0, 1.0)
    return np.linalg.norm(P - (a + t[:, None] * d), axis=1)


def test_joint_positions_of_any_array_type(robots, world):
    """Lists, integer and read-only arrays give the numbers of float arrays; sizes checked."""
    follower, leader = robots
    mon = ClearanceMonitor(follower, world, leader)
    q = np.array([0.1, -1.2, 1.3, 0.2, 0.5, 0.1])
    ref = mon.check(0.3, q, q)
    read_only = np.frombuffer(q.tobytes())
    for qf, ql in ((q.tolist(), tuple(q)), (read_only, read_only), (q[:, None], q)):
        rep = mon.check(0.3, qf, ql)
        assert rep.distances_m.tobytes() == ref.distances_m.tobytes()
    zeros = mon.check(0.3, np.zeros(6), np.zeros(6))
    assert mon.check(0.3, np.zeros(6, dtype=int), [0] * 6).distances_m.tobytes() == (
        zeros.distances_m.tobytes())
    with pytest.raises(WorldError, match='6 follower and 6 leader'):
        mon.check(0.3, q[:5], q)
    with pytest.raises(WorldError, match='6 follower and 6 leader'):
        mon.check(0.3, q, np.zeros(7))

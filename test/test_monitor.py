"""Ground-truth clearance monitor (plant_sim/core/monitor.py) vs independent closed forms.

Capsule endpoints come from RobotModel.segments (batched homogeneous transforms), not from
the monitor's own Pinocchio geometry model. Capsule vs half-space and vs sphere distances
are computed by hand (signed, penetration included); capsule vs capsule (leader and self
pairs) by brute-force sampling of both segments, within the sampling bound.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cell.core.cell_config import load_cell_config
from cell.core.robot import load_robot
from plant_sim.core.errors import WorldError
from plant_sim.core.monitor import ClearanceMonitor, KIND_LEADER, KIND_OBSTACLE, KIND_SELF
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


def test_obstacle_pairs_match_closed_forms(robots, world):
    follower, leader = robots
    mon = ClearanceMonitor(follower, world, leader)
    rng = np.random.default_rng(0)
    n_neg = 0
    for i, (qf, ql) in enumerate(zip(random_qs(rng, follower, 6), random_qs(rng, leader, 6))):
        t = 0.37 * i
        rep = mon.check(t, qf, ql)
        seg = follower.segments(qf)
        states = {w.obstacle.name: w for w in world.states(t)}
        for k, name in enumerate(mon.pair_names):
            if mon.pair_kinds[k] != KIND_OBSTACLE:
                continue
            cap, obst = name.split('~')
            c = [x.name for x in follower.capsules].index(cap.split('/')[1])
            a, b, r = seg.a[c], seg.b[c], seg.radius[c]
            w = states[obst]
            if obst in ('floor', 'wall'):
                n = w.pose[:3, 2]
                p0 = w.pose[:3, 3]
                expected = min(n @ (a - p0), n @ (b - p0)) - r
            else:
                expected = point_segment(w.pose[:3, 3], a, b) - r - w.obstacle.shape.radius_m
            assert rep.distances_m[k] == pytest.approx(expected, abs=1e-6), name
            n_neg += expected < 0.0
        assert rep.min_distance_m == pytest.approx(rep.distances_m.min())
        assert rep.collision == (rep.distances_m.min() < 0.0)
    assert n_neg > 0, 'no penetrating case was exercised'


def test_capsule_pairs_match_brute_force_sampling(robots, world):
    """Leader and self pairs: segment distance by sampling both axes, minus the radii."""
    follower, leader = robots
    mon = ClearanceMonitor(follower, world, leader)
    rng = np.random.default_rng(1)
    names_f = [c.name for c in follower.capsules]
    n_neg = 0
    for qf, ql in zip(random_qs(rng, follower, 4), random_qs(rng, leader, 4)):
        # bring the arms together: both reach out horizontally towards each other (the
        # bases are 2.5 m apart, the reach is 1.6 m), so forearms and wrists overlap
        qf[0], ql[0] = rng.uniform(-0.2, 0.2, 2)
        qf[1], ql[1] = -0.1, -0.1
        qf[2], ql[2] = rng.uniform(-0.3, 0.3, 2)
        rep = mon.check(0.0, qf, ql)
        sf, sl = follower.segments(qf), leader.segments(ql)
        for k, name in enumerate(mon.pair_names):
            if mon.pair_kinds[k] == KIND_OBSTACLE:
                continue
            a_name, b_name = (x.split('/')[1] for x in name.split('~'))
            i = names_f.index(a_name)
            other = sl if mon.pair_kinds[k] == KIND_LEADER else sf
            j = names_f.index(b_name)
            d, bound = segment_segment_sampled(sf.a[i], sf.b[i], other.a[j], other.b[j])
            expected = d - sf.radius[i] - other.radius[j]
            got = rep.distances_m[k]
            assert expected - bound - 1e-6 <= got <= expected + 1e-6, name
            n_neg += got < 0.0
    assert n_neg > 0, 'no penetrating capsule pair was exercised'


def test_collision_flag_and_min_pair(robots):
    follower, leader = robots
    q = np.array([0.0, -1.2, 1.6, 0.0, 0.5, 0.0])
    seg = follower.segments(q)
    tool = [c.name for c in follower.capsules].index('tool')
    axis = (seg.b[tool] - seg.a[tool]) / np.linalg.norm(seg.b[tool] - seg.a[tool])
    centre = seg.b[tool] + 0.03 * axis  # 3 cm beyond the tool tip, on its axis
    ball = {'id': 9, 'name': 'ball', 'shape': {'type': 'sphere', 'radius_m': 0.05},
            'motion': {'type': 'static', 'position_m': centre.tolist()}}
    world = World.from_config([ball])
    mon = ClearanceMonitor(follower, world, None, self_pairs=False)
    rep = mon.check(0.0, q)
    assert rep.collision and rep.min_pair == 'follower/tool~ball'
    assert rep.min_distance_m == pytest.approx(0.03 - 0.06 - 0.05, abs=1e-9)
    slim = mon.check(0.0, q, per_pair=False)
    assert slim.distances_m is None and slim.min_distance_m == rep.min_distance_m
    # away from the ball: no collision; nearest points are |d| apart, on the surfaces
    q2 = q.copy()
    q2[0] = 0.5
    rep2 = mon.check(0.0, q2)
    assert not rep2.collision
    k = mon.pair_names.index('follower/tool~ball')
    p1, p2 = mon.nearest_points(k)
    assert np.linalg.norm(p1 - p2) == pytest.approx(rep2.distances_m[k], abs=1e-9)
    assert np.linalg.norm(p2 - centre) == pytest.approx(0.05, abs=1e-9)
    seg2 = follower.segments(q2)
    assert point_segment(p1, seg2.a[tool], seg2.b[tool]) == pytest.approx(0.06, abs=1e-9)


def test_pair_bookkeeping(robots, world):
    follower, leader = robots
    n_caps, n_self = len(follower.capsules), len(follower.self_pairs)
    full = ClearanceMonitor(follower, world, leader)
    assert full.n_pairs == n_caps * (len(world) + len(leader.capsules)) + n_self
    assert (full.pair_kinds == KIND_SELF).sum() == n_self
    no_self = ClearanceMonitor(follower, world, None, self_pairs=False)
    assert no_self.n_pairs == n_caps * len(world)
    with pytest.raises(WorldError, match='q_leader'):
        full.check(0.0, np.zeros(6))
    rep = full.check(0.0, np.zeros(6), np.zeros(6))
    per = full.min_per_obstacle(rep.distances_m)
    assert set(per) == {1, 2, 3, 4}
    assert per[1] == pytest.approx(min(d for d, n in zip(rep.distances_m, full.pair_names)
                                       if n.endswith('~floor')))


def test_union_parts_and_unsupported_shapes(robots):
    follower, _ = robots
    parts = [{'shape': {'type': 'sphere', 'radius_m': 0.1}, 'xyz_m': [0.0, 0.0, 0.0]},
             {'shape': {'type': 'sphere', 'radius_m': 0.1}, 'xyz_m': [0.0, 0.4, 0.0]}]
    union = {'id': 5, 'name': 'pair',
             'shape': {'type': 'composite', 'op': 'union', 'children': parts},
             'motion': {'type': 'static', 'position_m': [1.6, 0.0, 1.0]}}
    mon = ClearanceMonitor(follower, World.from_config([union]), None, self_pairs=False)
    assert 'follower/tool~pair#1' in mon.pair_names
    q = np.array([0.0, -1.2, 1.6, 0.0, 0.5, 0.0])
    rep = mon.check(0.0, q)
    seg = follower.segments(q)
    for k, name in enumerate(mon.pair_names):
        c = [x.name for x in follower.capsules].index(name.split('~')[0].split('/')[1])
        centre = np.array([1.6, 0.4 if name.endswith('#1') else 0.0, 1.0])
        expected = point_segment(centre, seg.a[c], seg.b[c]) - seg.radius[c] - 0.1
        assert rep.distances_m[k] == pytest.approx(expected, abs=1e-6)
    children = [{'shape': {'type': 'half_space'}},
                {'shape': {'type': 'half_space'}, 'rpy_rad': [math.pi, 0.0, 0.0],
                 'xyz_m': [0.0, 0.0, -0.1]}]  # an unbounded slab: no convex hull
    slab = {'id': 6, 'name': 'slab',
            'shape': {'type': 'composite', 'op': 'intersection', 'children': children}}
    with pytest.raises(WorldError, match=r'obstacle 6 \(slab\)'):
        ClearanceMonitor(follower, World.from_config([slab]), None)


def test_views_give_the_numbers_of_the_bindings(robots, monkeypatch):
    """The placement and distance views vs pin.SE3 placements and DistanceResult proxies."""
    import plant_sim.core.monitor as monitor_module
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
    fast = ClearanceMonitor(follower, world, leader)
    assert not fast._plain_parts and fast._distances is not None  # (views on this build)
    monkeypatch.setattr(monitor_module, '_placement_view', lambda gm: None)
    monkeypatch.setattr(monitor_module, '_distance_view', lambda results: None)
    slow = ClearanceMonitor(follower, world, leader)
    assert slow._plain_parts and slow._distances is None
    rng = np.random.default_rng(3)
    objs_f, objs_s = fast.geom_model.geometryObjects, slow.geom_model.geometryObjects
    for i, (qf, ql) in enumerate(zip(random_qs(rng, follower, 40), random_qs(rng, leader, 40))):
        t = 0.13 * i
        per_pair = i % 5 > 0
        a, b = fast.check(t, qf, ql, per_pair=per_pair), slow.check(t, qf, ql, per_pair=per_pair)
        assert (a.min_distance_m, a.min_pair, a.collision) == (
            b.min_distance_m, b.min_pair, b.collision)
        assert (a.distances_m is None) == (b.distances_m is None)
        if a.distances_m is not None:
            assert a.distances_m.tobytes() == b.distances_m.tobytes()
            assert a.distances_m.tobytes() == np.array(
                [r.min_distance for r in fast.geom_data.distanceResults]).tobytes()
        for g in range(fast.geom_model.ngeoms):
            pa, pb = objs_f[g].placement, objs_s[g].placement
            assert pa.rotation.tobytes() == pb.rotation.tobytes()
            assert pa.translation.tobytes() == pb.translation.tobytes()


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

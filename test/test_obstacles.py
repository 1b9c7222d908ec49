"""Obstacle specification: motions, config parsing, marker encoding, coal geometry."""

from __future__ import annotations

import json
import math

import coal
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from visualization_msgs.msg import Marker, MarkerArray

from cell.conversions import markers_to_obstacles, obstacle_to_marker, obstacles_to_marker_array
from cell.core import coal_geometry as cg
from cell.core.obstacles import (
    MARKER_CUBE, MARKER_CYLINDER, MARKER_SPHERE, Box, CableSwing, Circular, Composite,
    Cylinder, Ellipsoid, Falling, HalfSpace, Linear, Obstacle, ObstacleSpecError, Sphere,
    Static, Superellipsoid, contains, convex_parts, decode_marker_fields,
    encode_marker_fields, obstacles_from_config, pose_matrix, shape_from_config,
    shape_to_config, transform_points)
from cell.core.transforms import matrix_to_quat, quat_to_matrix, rpy_to_matrix

MOTIONS = {
    'static': Static((0.1, 0.2, 0.3), (0.1, -0.2, 0.3)),
    'linear': Linear((0.0, 1.0, 0.5), (0.3, -0.2, 0.1), (0.2, 0.0, 0.0)),
    'linear_back_forth': Linear((0.0, 1.0, 0.5), (0.3, -0.2, 0.1), period_s=4.0),
    'circular': Circular((1.0, 0.0, 1.0), 0.4, 1.3, normal=(0.2, 0.1, 1.0), phase_rad=0.3),
    'circular_co_rotate': Circular((1.0, 0.0, 1.0), 0.4, -0.8, co_rotate=True,
                                   rpy_rad=(0.1, 0.2, 0.3)),
    'cable_swing': CableSwing((1.5, 0.0, 2.5), 1.2, 0.4, swing_direction=(0.3, 1.0, 0.0),
                              spin_rate_radps=0.7, phase_rad=0.2, rpy_rad=(0.1, 0.0, 0.2)),
    'falling': Falling((1.0, 0.2, 2.0), (0.1, 0.0, 0.5)),
    'falling_restart': Falling((1.0, 0.2, 2.0), (0.1, 0.0, 0.0), period_s=1.5),
}
TIMES = (0.13, 0.71, 1.37, 2.9)  # away from turning points (2.0) and restarts (1.5, 3.0)


def _vee(m):
    return np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / 2.0


@pytest.mark.parametrize('name', sorted(MOTIONS))
def test_motion_derivatives_equal_finite_differences(name):
    """Twist and acceleration equal central differences of the pose (and of the twist)."""
    motion = MOTIONS[name]
    h = 1e-5
    for t in TIMES:
        s0, sp, sm = motion.state(t), motion.state(t + h), motion.state(t - h)
        np.testing.assert_allclose(s0.linear_velocity, (sp.position - sm.position) / (2 * h),
                                   atol=1e-7)
        w_fd = _vee((sp.rotation - sm.rotation) / (2 * h) @ s0.rotation.T)
        np.testing.assert_allclose(s0.angular_velocity, w_fd, atol=1e-7)
        np.testing.assert_allclose(s0.linear_acceleration,
                                   (sp.linear_velocity - sm.linear_velocity) / (2 * h),
                                   atol=1e-6)
        np.testing.assert_allclose(s0.angular_acceleration,
                                   (sp.angular_velocity - sm.angular_velocity) / (2 * h),
                                   atol=1e-6)
        r = s0.rotation
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)


def test_cable_swing_moves_and_rotates_about_the_cable():
    """The swinging box translates, and spins about the cable axis (not only swings)."""
    m = MOTIONS['cable_swing']
    s = m.state(0.5)
    cable = (s.position - np.array(m.pivot_m))
    cable /= np.linalg.norm(cable)
    speeds = [np.linalg.norm(m.state(t).linear_velocity) for t in np.linspace(0, 3, 61)]
    assert max(speeds) > 0.5
    assert abs(s.angular_velocity @ cable) == pytest.approx(0.7, rel=1e-9)  # spin rate
    # cable length is kept
    for t in np.linspace(0.0, 5.0, 11):
        p = m.state(t).position
        assert np.linalg.norm(p - np.array(m.pivot_m)) == pytest.approx(1.2, rel=1e-12)
    # default pendulum rate sqrt(g / L)
    assert CableSwing((0, 0, 2), 1.0, 0.2).omega_radps == pytest.approx(math.sqrt(9.81))


def test_linear_back_and_forth_and_falling_restart():
    """Triangle-wave linear motion returns to the start; the falling ball restarts."""
    lin = MOTIONS['linear_back_forth']
    np.testing.assert_allclose(lin.state(4.0).position, lin.state(0.0).position, atol=1e-12)
    np.testing.assert_allclose(lin.state(1.0).linear_velocity, [0.3, -0.2, 0.1])
    np.testing.assert_allclose(lin.state(3.0).linear_velocity, [-0.3, 0.2, -0.1])
    fall = MOTIONS['falling_restart']
    np.testing.assert_allclose(fall.state(1.5).position, fall.state(0.0).position, atol=1e-12)
    assert fall.state(1.0).position[2] == pytest.approx(2.0 - 0.5 * 9.81)


GOOD = [
    {'id': 1, 'name': 'floor', 'shape': {'type': 'half_space'},
     'motion': {'type': 'static', 'position_m': [0, 0, 0]}},
    {'id': 2, 'name': 'ball', 'field': 'ttc', 'shape': {'type': 'sphere', 'radius_m': 0.15},
     'motion': {'type': 'falling', 'start_m': [1.2, 0, 2.5], 'period_s': 2.0}},
    {'id': 7, 'shape': {'type': 'box', 'size_m': [0.3, 0.4, 0.5]},
     'motion': {'type': 'cable_swing', 'pivot_m': [1.4, 0, 2.6], 'cable_length_m': 1.0,
                'amplitude_rad': 0.3, 'spin_rate_radps': 0.5}},
    {'id': 8, 'shape': {'type': 'composite', 'op': 'union', 'children': [
        {'shape': {'type': 'cylinder', 'radius_m': 0.1, 'height_m': 0.5}},
        {'shape': {'type': 'superellipsoid', 'semi_axes_m': [0.1, 0.2, 0.1], 'e1': 0.5,
                   'e2': 1.0}, 'xyz_m': [0.2, 0, 0], 'rpy_rad': [0, 0.5, 0]}]},
     'motion': {'type': 'circular', 'centre_m': [1, 0, 1], 'radius_m': 0.3,
                'rate_radps': 0.5}},
    {'id': 9, 'shape': {'type': 'ellipsoid', 'semi_axes_m': [0.1, 0.2, 0.3]},
     'motion': {'type': 'linear', 'start_m': [0, 1, 1], 'velocity_mps': [1, 0, 0],
                'period_s': 2.0}},
]


def test_obstacles_from_config_parses_every_kind():
    """A valid list parses into obstacles with ids, names, fields and shapes."""
    obs = obstacles_from_config(GOOD)
    assert [o.id for o in obs] == [1, 2, 7, 8, 9]
    assert obs[1].field == 'ttc' and obs[0].field == 'distance'
    assert isinstance(obs[0].shape, HalfSpace) and obs[2].name == 'obstacle_7'
    assert isinstance(obs[3].shape, Composite) and obs[3].shape.op == 'union'
    assert isinstance(obs[2].motion, CableSwing)


def _bad(index, **changes):
    items = json.loads(json.dumps(GOOD))
    for path, value in changes.items():
        target = items[index]
        keys = path.split('__')
        for k in keys[:-1]:
            target = target[int(k)] if k.isdigit() else target[k]
        target[keys[-1]] = value
    return items


@pytest.mark.parametrize('items, message', [
    (_bad(1, shape__radius_m=-0.1), 'obstacles[1].shape.radius_m must be > 0, got -0.1'),
    (_bad(1, shape__radius_m=float('nan')), 'obstacles[1].shape.radius_m must be finite'),
    (_bad(2, shape__size_m=[0.3, float('inf'), 0.5]),
     'obstacles[2].shape.size_m[1] must be finite'),
    (_bad(2, shape__size_m=[0.3, 0.0, 0.5]), 'obstacles[2].shape.size_m[1] must be > 0'),
    (_bad(0, shape={'type': 'torus'}), 'obstacles[0].shape.type must be one of'),
    (_bad(0, motion={'type': 'teleport'}), 'obstacles[0].motion.type must be one of'),
    (_bad(1, field='magnetic'), "obstacles[1].field must be one of ('distance', 'ttc')"),
    (_bad(1, shape__radius=0.2), 'obstacles[1].shape.radius is not a known key'),
    (_bad(2, motion__cable_length_m=0.0),
     'obstacles[2].motion.cable_length_m must be > 0, got 0.0'),
    (_bad(3, shape__children__1__shape__e1=3.0),
     'obstacles[3].shape.children[1].shape.e1 must be in [0.1, 1.5], got 3.0'),
    (_bad(4, motion__period_s=-1.0), 'obstacles[4].motion.period_s must be > 0'),
    (_bad(4, id=2), 'obstacles[4].id duplicates obstacles[1].id'),
    (_bad(4, motion__start_m=[0, 1]), 'obstacles[4].motion.start_m must have 3 elements'),
])
def test_bad_config_names_the_field(items, message):
    """Bad sizes, NaN/inf, unknown types/motions/keys raise one error class naming the field."""
    with pytest.raises(ObstacleSpecError) as err:
        obstacles_from_config(items)
    assert message in str(err.value)


ALL_SHAPES = [
    HalfSpace(), Sphere(0.2), Ellipsoid((0.1, 0.2, 0.3)), Ellipsoid((0.2, 0.2, 0.2)),
    Superellipsoid((0.1, 0.2, 0.3), 0.4, 1.2), Box((0.1, 0.2, 0.3)), Cylinder(0.15, 0.4),
    Composite('union', ((Box((0.4, 0.1, 0.1)), np.eye(4)),
                        (Composite('intersection', (
                            (Sphere(0.2), pose_matrix([0.3, 0.0, 0.0])),
                            (HalfSpace(), pose_matrix([0.3, 0.0, 0.05],
                                                      rpy_to_matrix([0.2, 0.1, 0.0]))))),
                         pose_matrix([0.0, 0.1, 0.0], rpy_to_matrix([0.0, 0.0, 0.4]))))),
]


@pytest.mark.parametrize('shape', ALL_SHAPES, ids=lambda s: type(s).__name__)
@settings(max_examples=25, deadline=None)
@given(xyz=st.tuples(*[st.floats(-3, 3)] * 3),
       rpy=st.tuples(*[st.floats(-math.pi, math.pi)] * 3))
def test_marker_round_trip(shape, xyz, rpy):
    """encode -> Marker -> decode gives back the shape and the pose, for every shape."""
    obstacle = Obstacle(5, 'thing', shape, Static(xyz, rpy))
    state = obstacle.state(0.0)
    fields = encode_marker_fields(obstacle, state)
    got_shape, got_pose = decode_marker_fields(fields)
    assert got_shape == _rounded(shape, got_shape)
    np.testing.assert_allclose(got_pose, state.pose(), atol=1e-12)
    msg = MarkerArray()
    msg.markers = [obstacle_to_marker(obstacle, state, 12.25)]
    (dec,) = markers_to_obstacles(msg)
    assert dec.id == 5 and dec.stamp_s == pytest.approx(12.25)
    assert dec.shape == _rounded(shape, dec.shape)
    np.testing.assert_allclose(dec.pose, state.pose(), atol=1e-12)


def _rounded(expected, got):
    """Composite child poses travel as xyz + quaternion: compare with a tolerance."""
    if isinstance(expected, Composite):
        assert isinstance(got, Composite) and got.op == expected.op
        assert len(got.children) == len(expected.children)
        for (es, ep), (gs, gp) in zip(expected.children, got.children):
            assert _rounded(es, gs) == gs
            np.testing.assert_allclose(np.array(gp), np.array(ep), atol=1e-12)
        return got
    return expected


def test_marker_types_follow_design():
    """SPHERE = diameters, CUBE = sides, CYLINDER = (2r, 2r, h), plane = ns 'plane...'."""
    st0 = Static((0, 0, 0)).state(0.0)
    cases = [(Sphere(0.2), MARKER_SPHERE, (0.4, 0.4, 0.4), 'sphere/x'),
             (Ellipsoid((0.1, 0.2, 0.3)), MARKER_SPHERE, (0.2, 0.4, 0.6), 'ellipsoid/x'),
             (Box((0.1, 0.2, 0.3)), MARKER_CUBE, (0.1, 0.2, 0.3), 'box/x'),
             (Cylinder(0.1, 0.5), MARKER_CYLINDER, (0.2, 0.2, 0.5), 'cylinder/x')]
    for shape, mtype, scale, ns in cases:
        f = encode_marker_fields(Obstacle(1, 'x', shape), st0)
        assert (f['type'], f['ns'], f['text']) == (mtype, ns, '')
        np.testing.assert_allclose(f['scale'], scale)
    assert encode_marker_fields(Obstacle(1, 'floor', HalfSpace()), st0)['ns'] == 'plane/floor'
    assert (Marker.CUBE, Marker.SPHERE, Marker.CYLINDER) == (MARKER_CUBE, MARKER_SPHERE,
                                                             MARKER_CYLINDER)
    # a camera that only knows the design's rule: ns 'plane' on any cube
    shape, pose = decode_marker_fields({'type': 1, 'ns': 'plane_left', 'position': (0, 1, 0),
                                        'orientation': (0, 0, 0, 1), 'scale': (1, 1, 1)})
    assert isinstance(shape, HalfSpace)


def _marker(**kw):
    m = obstacle_to_marker(Obstacle(3, 'ball', Sphere(0.1)), Static((1, 0, 0)).state(0), 1.0)
    for k, v in kw.items():
        obj = m
        parts = k.split('__')
        for p in parts[:-1]:
            obj = getattr(obj, p)
        setattr(obj, parts[-1], v)
    return m


@pytest.mark.parametrize('marker, message', [
    (_marker(scale__x=-0.2), 'scale[0] must be > 0, got -0.2'),
    (_marker(scale__y=0.0), 'scale[1] must be > 0, got 0.0'),
    (_marker(pose__position__x=float('nan')), 'pose.position[0] must be finite'),
    (_marker(pose__orientation__w=0.5), 'pose.orientation must be a unit quaternion'),
    (_marker(pose__orientation__w=float('nan')), 'pose.orientation[3] must be finite'),
    (_marker(type=Marker.ARROW), 'type must be SPHERE (2), CUBE (1) or CYLINDER (3)'),
    (_marker(type=Marker.CYLINDER, scale__y=0.3), 'scale of a CYLINDER must have x == y'),
    (_marker(ns='superellipsoid/x', text='{"e1": 0.5'), 'text is not valid JSON'),
    (_marker(ns='superellipsoid/x', text='{"e1": 0.5}'), 'text.e2 is required'),
    (_marker(ns='superellipsoid/x', text='{"e1": 0.5, "e2": 2.5}'),
     'text.e2 must be in [0.1, 1.5], got 2.5'),
    (_marker(ns='composite/x', text='{"op": "xor", "children": []}'),
     "text.op must be one of ('intersection', 'union'), got 'xor'"),
    (_marker(header__frame_id='camera'), "header.frame_id must be 'world'"),
    (_marker(id=-4), 'id must be >= 0'),
])
def test_bad_markers_are_rejected(marker, message):
    """Bad scale/type/NaN/unnormalised quaternion/JSON raise ObstacleSpecError naming it."""
    msg = MarkerArray()
    msg.markers = [marker]
    with pytest.raises(ObstacleSpecError) as err:
        markers_to_obstacles(msg)
    assert message in str(err.value)
    assert 'markers[0]' in str(err.value)


def test_marker_array_duplicates_and_deletes():
    """Duplicate ids are rejected; DELETE/DELETEALL markers are skipped."""
    obs = obstacles_from_config(GOOD)
    states = [o.state(0.5) for o in obs]
    msg = obstacles_to_marker_array(obs, states, 0.5)
    dec = markers_to_obstacles(msg)
    assert [d.id for d in dec] == [1, 2, 7, 8, 9]
    delete = Marker()
    delete.action = Marker.DELETEALL
    msg.markers.append(delete)
    assert len(markers_to_obstacles(msg)) == 5
    msg.markers.append(obstacle_to_marker(obs[0], states[0], 0.5))
    with pytest.raises(ObstacleSpecError, match='duplicates markers'):
        markers_to_obstacles(msg)


def test_quaternion_round_trip():
    """rotation -> quaternion (w >= 0) -> rotation."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        r = rpy_to_matrix(rng.uniform(-math.pi, math.pi, 3))
        q = matrix_to_quat(r)
        assert np.linalg.norm(q) == pytest.approx(1.0) and q[3] >= 0.0
        np.testing.assert_allclose(quat_to_matrix(q), r, atol=1e-12)


def test_shape_config_round_trip():
    """shape_to_config is the inverse of shape_from_config (JSON-able)."""
    for shape in ALL_SHAPES:
        back = shape_from_config(json.loads(json.dumps(shape_to_config(shape))))
        assert back == _rounded(shape, back)


def test_convex_parts_is_the_same_set():
    """The disjunctive normal form has the same members as the composite."""
    shape = Composite('intersection', (
        (Composite('union', ((Sphere(0.3), pose_matrix([0.2, 0, 0])),
                             (Box((0.3, 0.3, 0.3)), pose_matrix([-0.2, 0, 0])))), np.eye(4)),
        (Cylinder(0.25, 0.4), pose_matrix([0, 0, 0.1], rpy_to_matrix([0.3, 0, 0])))))
    parts = convex_parts(shape)
    assert len(parts) == 2
    x = np.random.default_rng(1).uniform(-0.6, 0.6, size=(5000, 3))
    member = np.zeros(len(x), dtype=bool)
    for part, pose in parts:
        member |= contains(part, transform_points(np.linalg.inv(pose), x))
    assert np.array_equal(member, contains(shape, x))


def _coal_distance(geom, pose, point):
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    res = coal.DistanceResult()
    tf = coal.Transform3s()
    tf.setTranslation(np.asarray(point, dtype=float))
    return coal.distance(geom, cg.to_transform(pose), coal.Sphere(1e-9), tf, req, res)


def test_coal_geometry_of_primitives_is_exact():
    """to_coal of the primitives gives exact distances (frames and sizes as specified)."""
    pose = pose_matrix([0.1, 0.2, 0.3], rpy_to_matrix([0.4, -0.2, 0.9]))
    ez = pose[:3, 2]
    cases = [(HalfSpace(), pose[:3, 3] + 0.7 * ez, 0.7),
             (Sphere(0.2), pose[:3, 3] + 0.5 * ez, 0.3),
             (Box((0.2, 0.4, 0.6)), pose[:3, 3] + 0.5 * ez, 0.2),
             (Cylinder(0.1, 0.6), pose[:3, 3] + 0.5 * ez, 0.2),
             (Cylinder(0.1, 0.6), pose[:3, 3] + 0.5 * pose[:3, 0], 0.4),
             (Ellipsoid((0.1, 0.2, 0.3)), pose[:3, 3] + 0.5 * ez, 0.2)]
    for shape, point, expect in cases:
        assert _coal_distance(cg.to_coal(shape), pose, point) == pytest.approx(expect,
                                                                               abs=1e-6)


def test_convex_approximations_are_inscribed_and_close():
    """Superellipsoid and intersection meshes: vertices on the boundary, small support gap."""
    dirs = cg.fibonacci_directions(2000)
    for shape, bound in ((Superellipsoid((0.2, 0.3, 0.4), 0.3, 0.5), 5e-4),
                         (Superellipsoid((0.25, 0.2, 0.3), 1.5, 1.2), 5e-4),
                         (Composite('intersection', ((Box((0.4, 0.4, 0.4)), np.eye(4)),
                                                     (Sphere(0.25), np.eye(4)))), 2e-3)):
        verts, tris = cg.convex_mesh(shape)
        z = contains(shape, verts, 1e-7) & ~contains(shape, verts, -1e-7)
        assert z.mean() > 0.99  # on the boundary
        gap = cg.support_gap(shape, verts, dirs)
        assert -1e-9 <= gap < bound
        assert isinstance(cg.to_coal(shape), coal.Convex)


def test_coal_refuses_unions_and_unbounded_intersections():
    """Unions go through to_coal_parts; unbounded or empty intersections are refused."""
    union = ALL_SHAPES[-1]
    with pytest.raises(cg.UnsupportedShapeError, match='union'):
        cg.to_coal(union)
    parts = cg.to_coal_parts(union, pose_matrix([1, 0, 0]))
    assert len(parts) == 2 and isinstance(parts[0].geometry, coal.Box)
    with pytest.raises(cg.UnsupportedShapeError, match='unbounded'):
        cg.to_coal(Composite('intersection', ((HalfSpace(), np.eye(4)),
                                              (HalfSpace(), pose_matrix([0, 0, 1])))))
    with pytest.raises(cg.UnsupportedShapeError, match='empty'):
        cg.to_coal(Composite('intersection', ((Sphere(0.1), np.eye(4)),
                                              (Sphere(0.1), pose_matrix([1, 0, 0])))))


def test_capsule_helper():
    """capsule(a, b, r) spans a-b with radius r; a zero-length segment gives a sphere."""
    geom, tf = cg.capsule(np.array([0, 0, 0.0]), np.array([0, 0.6, 0.8]), 0.1)
    assert isinstance(geom, coal.Capsule) and geom.halfLength == pytest.approx(0.5)
    np.testing.assert_allclose(tf.getRotation()[:, 2], [0, 0.6, 0.8], atol=1e-12)
    geom, _ = cg.capsule(np.ones(3), np.ones(3), 0.1)
    assert isinstance(geom, coal.Sphere)

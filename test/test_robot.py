"""KR16 model checks, each against an independent method (kr16.md, thesis ch. 3)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
import yaml

from cell.core.cell_config import config_dir, load_cell_config
from cell.core.robot import load_robot, RobotModel
from cell.core.transforms import rot_z

URDF = config_dir() / 'robots' / 'kr16.urdf'
# Thesis DH lengths typed from table 3.1 / kr16.md, independently of the model module.
d1, a1, a2, a3, d4, d6 = 0.675, 0.260, 0.680, 0.035, 0.670, 0.158


def dh(theta, d, a, alpha):
    """Standard DH transform (3.1): Rot_z,q Trans_z,d Trans_x,a Rot_x,alpha."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                     [0, sa, ca, d], [0, 0, 0, 1.0]])


def thesis_fk(q):
    """Forward kinematics from table 3.1 (rows 0..6), thesis base frame."""
    rows = [(math.pi / 2, 0, 0, math.pi), (q[0], -d1, a1, math.pi / 2), (q[1], 0, a2, 0),
            (q[2] + math.pi / 2, 0, a3, -math.pi / 2), (q[3], -d4, 0, math.pi / 2),
            (q[4], 0, 0, -math.pi / 2), (q[5] + math.pi, -d6, 0, math.pi)]
    T = np.eye(4)
    for r in rows:
        T = T @ dh(*r)
    return T


def wrist_centre_3_9(q):
    """Wrist centre (3.9), thesis base frame."""
    s1, c1, s2, c2 = math.sin(q[0]), math.cos(q[0]), math.sin(q[1]), math.cos(q[1])
    s23, c23 = math.sin(q[1] + q[2]), math.cos(q[1] + q[2])
    r = a1 + a2 * c2 + c23 * d4 - a3 * s23
    return np.array([s1 * r, c1 * r, d1 - a3 * c23 - a2 * s2 - d4 * s23])


def det_j_3_37(q):
    """det J (3.37)."""
    s = math.sin
    c = math.cos
    return (a2 * s(q[4]) * (a3 * c(q[2]) + d4 * s(q[2]))
            * (a1 + d4 * c(q[1] + q[2]) - a3 * s(q[1] + q[2]) + a2 * c(q[1])))


def rot_err(Ra, Rb):
    """Geodesic angle between two rotations [rad]."""
    return float(np.linalg.norm(pin.log3(Ra.T @ Rb)))


@pytest.fixture(scope='module')
def robot():
    return RobotModel(URDF)


def random_q(robot, rng, n):
    return rng.uniform(robot.limits.lower, robot.limits.upper, size=(n, 6))


def test_dh_fk_equals_urdf(robot):
    rng = np.random.default_rng(1)
    Rz90 = rot_z(math.pi / 2)
    worst_p = worst_r = 0.0
    for q in random_q(robot, rng, 200):
        Tu = robot.frame_pose(q, 'tool0')
        Tt = thesis_fk(q)
        worst_p = max(worst_p, np.abs(Tt[:3, 3] - Rz90 @ Tu[:3, 3]).max())
        worst_r = max(worst_r, rot_err(Tt[:3, :3], Rz90 @ Tu[:3, :3] @ rot_z(math.pi)))
    assert worst_p < 1e-9
    assert worst_r < 1e-9


def test_wrist_centre_and_det_j(robot):
    rng = np.random.default_rng(2)
    Rz90 = rot_z(math.pi / 2)
    for q in random_q(robot, rng, 100):
        wc = robot.frame_pose(q, 'link_5')[:3, 3]
        assert np.allclose(Rz90 @ wc, wrist_centre_3_9(q), atol=1e-12)
        J = robot.frame_jacobian(q, 'flange')
        assert math.isclose(np.linalg.det(J), det_j_3_37(q), rel_tol=1e-9, abs_tol=1e-12)


def test_det_j_vanishes_at_singularities(robot):
    rng = np.random.default_rng(3)
    q3_stretched = -math.atan2(a3, d4)  # a3 c3 + d4 s3 = 0, about -2.99 deg
    assert math.isclose(math.degrees(q3_stretched), -2.99, abs_tol=0.01)
    for q in random_q(robot, rng, 20):
        qa = q.copy()
        qa[4] = 0.0
        qb = q.copy()
        qb[2] = q3_stretched
        for qs in (qa, qb):
            J = robot.frame_jacobian(qs, 'flange')
            assert abs(np.linalg.det(J)) < 1e-12
            assert np.linalg.matrix_rank(J, tol=1e-9) == 5


def test_base_placement_moves_everything():
    cell = load_cell_config()
    rf = load_robot(cell.follower)
    r0 = RobotModel(URDF, ee_frame=cell.follower.ee_frame)
    q = np.array([0.3, -1.2, 1.1, 0.4, 0.7, -0.2])
    assert np.allclose(rf.frame_pose(q), cell.follower.base_pose @ r0.frame_pose(q), atol=1e-12)
    # Gravity stays world -z: a base yawed about z leaves g unchanged.
    assert np.allclose(rf.gravity(q), r0.gravity(q), atol=1e-9)


def fk_position(robot, q, frame):
    return robot.frame_pose(q, frame)[:3, 3]


@pytest.mark.parametrize('frame', ['tool0', 'camera', 'link_3'])
def test_jacobian_equals_finite_differences(robot, frame):
    rng = np.random.default_rng(4)
    eps = 1e-6
    for q in random_q(robot, rng, 20):
        J = robot.frame_jacobian(q, frame)
        R0 = robot.frame_pose(q, frame)[:3, :3]
        Jfd = np.zeros((6, 6))
        for k in range(6):
            dq = np.zeros(6)
            dq[k] = eps
            Tp, Tm = robot.frame_pose(q + dq, frame), robot.frame_pose(q - dq, frame)
            Jfd[:3, k] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * eps)
            Jfd[3:, k] = (pin.log3(Tp[:3, :3] @ R0.T) - pin.log3(Tm[:3, :3] @ R0.T)) / (2 * eps)
        assert np.abs(J - Jfd).max() < 1e-7


def test_dJdq_equals_derivative_of_J_qdot_along_path(robot):
    """J̇q̇ = d/dt [J(q(t)) q̇(t)] along q(t) = q0 + v t (q̈ = 0): classical acceleration."""
    rng = np.random.default_rng(5)
    h = 1e-5
    for q in random_q(robot, rng, 20):
        v = rng.uniform(-2, 2, 6)
        k = robot.kinematics(q, v)
        Jp = robot.frame_jacobian(q + v * h)
        Jm = robot.frame_jacobian(q - v * h)
        fd = (Jp @ v - Jm @ v) / (2 * h)
        assert np.abs(k.dJdq - fd).max() < 1e-5 * max(1.0, np.abs(fd).max())
        # The linear part is the classical acceleration: second derivative of position.
        pp, p0, pm = (fk_position(robot, q + v * s, robot.ee_frame) for s in (h, 0, -h))
        acc_fd = (pp - 2 * p0 + pm) / h ** 2
        assert np.abs(k.dJdq[:3] - acc_fd).max() < 1e-3


def test_mass_matrix_spd_and_minverse(robot):
    rng = np.random.default_rng(6)
    for q in [np.zeros(6), *random_q(robot, rng, 30)]:
        M = robot.mass_matrix(q)
        assert np.allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 0.0
        Minv = pin.computeMinverse(robot.model, robot.data, q)
        assert np.allclose(Minv, np.linalg.inv(M), rtol=1e-9, atol=1e-9)


def test_kinematics_state_consistent(robot):
    rng = np.random.default_rng(7)
    q, v = random_q(robot, rng, 1)[0], rng.uniform(-1, 1, 6)
    k = robot.kinematics(q, v)
    assert np.allclose(k.h, robot.nonlinear_effects(q, v))
    assert np.allclose(k.g, robot.gravity(q))
    assert np.allclose(k.M, robot.mass_matrix(q))
    assert np.allclose(k.twist, k.J @ v)
    # ABA inverts M qdd + h = tau.
    tau = rng.uniform(-50, 50, 6)
    qdd = robot.forward_dynamics(q, v, tau)
    assert np.allclose(k.M @ qdd + k.h, tau, atol=1e-8)


def expected_solution_count(deltas):
    n_pos = sum(1 for d in deltas if d > 0)
    return 4 * n_pos  # two elbows x two wrists per valid q1 branch (3.17)-(3.20), (3.26)


def test_ik_round_trip_1000_poses(robot):
    rng = np.random.default_rng(8)
    n_checked = 0
    for q in random_q(robot, rng, 1000):
        T = robot.frame_pose(q, 'tool0')
        res = robot.inverse_kinematics(T)
        assert res.reason == ''
        assert np.all(np.isfinite(res.solutions))
        assert len(res.solutions) == expected_solution_count(res.deltas)
        # The generating configuration is among the solutions (mod 2 pi).
        diff = (res.solutions - q + math.pi) % (2 * math.pi) - math.pi
        assert np.abs(diff).max(axis=1).min() < 1e-7
        for s in res.solutions:
            Ts = robot.frame_pose(s, 'tool0')
            assert np.abs(Ts[:3, 3] - T[:3, 3]).max() < 1e-9
            assert rot_err(Ts[:3, :3], T[:3, :3]) < 1e-9
            n_checked += 1
    assert n_checked >= 4000


def test_ik_out_of_reach_and_bad_input(robot):
    T = np.eye(4)
    T[:3, 3] = [2.5, 0.0, 0.7]  # beyond the 1.611 m reach
    res = robot.inverse_kinematics(T)
    assert len(res.solutions) == 0 and 'out of reach' in res.reason
    assert all(d < 0 for d in res.deltas)
    bad = np.full((4, 4), np.nan)
    res = robot.inverse_kinematics(bad)
    assert len(res.solutions) == 0 and res.reason


def test_ik_singular_cases_keep_last_values(robot):
    # q5 = 0: q4 is kept at its last value, q6 absorbs the rest (3.27-3.28).
    q = np.array([0.4, -1.3, 1.2, 0.9, 0.0, 0.5])
    T = robot.frame_pose(q, 'tool0')
    res = robot.inverse_kinematics(T, q4_last=0.9)
    assert len(res.solutions) >= 1
    best = np.abs(res.solutions - q).max(axis=1).min()
    assert best < 1e-7
    # Wrist centre on the A1 axis (r = 0 in (3.9)): q1 is free; the last q1 is kept.
    delta, phi = math.hypot(a3, d4), math.atan2(a3, d4)
    q23 = -math.acos(-a1 / delta) - phi  # a1 + d4 c23 - a3 s23 = 0 with q2 = -pi/2
    q = np.array([0.6, -math.pi / 2, q23 + math.pi / 2, 0.3, 0.8, 0.1])
    assert np.linalg.norm((rot_z(math.pi / 2) @ robot.frame_pose(q, 'link_5')[:3, 3])[:2]) < 1e-12
    T = robot.frame_pose(q, 'tool0')
    sols = robot.inverse_kinematics(T, q1_last=0.25).solutions
    assert len(sols) > 0
    q1s = np.sort(np.mod(sols[:, 0], 2 * math.pi))
    assert np.allclose(np.unique(np.round(q1s, 9)), [0.25, 0.25 + math.pi])
    for s in sols:
        assert np.abs(robot.frame_pose(s, 'tool0') - T).max() < 1e-9


def test_elbow_classification(robot):
    q_up = np.array([0.0, -1.6, 1.2, 0.0, 0.5, 0.0])
    T = robot.frame_pose(q_up, 'tool0')
    sols = robot.inverse_kinematics(T).solutions
    flags = {bool(RobotModel.elbow_up(s)) for s in sols}
    assert flags == {True, False}
    assert RobotModel.elbow_up(q_up)


def test_gravity_stretched_with_payload_within_limits():
    robot = RobotModel(URDF)
    robot.add_payload(16.0, np.array([0.158 + 0.1, 0.0, 0.0]))
    g = robot.gravity(np.zeros(6))
    assert np.all(np.abs(g) <= robot.limits.effort)
    # kr16.md (no camera): A2 810, A3 231, A5 42 N m. Our URDF also carries the 3 kg camera
    # tool with its COM 0.075 m past the flange: add its lever moments, computed by hand.
    m_cam, grav = 3.0, 9.81
    cam_x = 0.158 + 0.075
    expected = {1: 810 + m_cam * grav * (0.68 + 0.67 + cam_x),
                2: 231 + m_cam * grav * (0.67 + cam_x), 4: 42 + m_cam * grav * cam_x}
    for j, e in expected.items():
        assert abs(abs(g[j]) - e) / e < 0.03, (j, g[j], e)


def test_capsule_segments_rigid_and_point_jacobian():
    cell = load_cell_config()
    robot = load_robot(cell.follower)
    rng = np.random.default_rng(9)
    lengths = None
    for q in random_q(robot, rng, 20):
        v = rng.uniform(-1, 1, 6)
        robot.kinematics(q, v)
        seg = robot.segments()
        L = np.linalg.norm(seg.b - seg.a, axis=1)
        lengths = L if lengths is None else lengths
        assert np.allclose(L, lengths, atol=1e-12)
        for i in range(len(seg.radius)):
            p = 0.3 * seg.a[i] + 0.7 * seg.b[i]
            Jp = robot.point_jacobian(i, p)
            # finite difference of the same material point
            h = 1e-6
            seg_p = robot.segments(q + v * h)
            seg_m = robot.segments(q - v * h)
            pp = 0.3 * seg_p.a[i] + 0.7 * seg_p.b[i]
            pm = 0.3 * seg_m.a[i] + 0.7 * seg_m.b[i]
            assert np.abs(Jp @ v - (pp - pm) / (2 * h)).max() < 1e-6
            robot.kinematics(q, v)
    # the pairs are the capsule file's (its names resolved to indices)
    names = [c.name for c in robot.capsules]
    listed = yaml.safe_load(cell.follower.capsules.read_text())['self_pairs']
    assert [(names[i], names[j]) for i, j in robot.self_pairs] == [tuple(p) for p in listed]


def test_base_capsule_is_fixed_in_the_world_with_a_zero_jacobian():
    """A capsule on base_link (parent joint 0): its segment is the base pose applied to its
    YAML points at every q, its point Jacobian is zero (finite differences agree), and a
    moving capsule's point Jacobian beside it is not."""
    from cell.core.robot import CapsuleSpec
    cell = load_cell_config()
    T = cell.follower.base_pose
    base = CapsuleSpec('base', 'base_link', np.array([0.1, -0.05, 0.2]), 'base_link',
                       np.array([-0.2, 0.03, 0.15]), 0.3, True)
    arm = CapsuleSpec('upper', 'link_2', np.array([0.0, -0.1, 0.0]), 'link_2',
                      np.array([0.6, -0.1, 0.0]), 0.1)
    robot = RobotModel(URDF, base_pose=T, capsules=[arm, base],
                       self_pairs=[('upper', 'base')])
    assert [c.self_only for c in robot.capsules] == [False, True]
    want_a = T[:3, :3] @ base.point_a + T[:3, 3]
    want_b = T[:3, :3] @ base.point_b + T[:3, 3]
    rng = np.random.default_rng(21)
    for q in random_q(robot, rng, 10):
        v = rng.uniform(-1, 1, 6)
        robot.kinematics(q, v)
        seg = robot.segments()
        assert np.allclose(seg.a[1], want_a, atol=1e-12)
        assert np.allclose(seg.b[1], want_b, atol=1e-12)
        p = 0.5 * (seg.a[1] + seg.b[1])
        assert np.array_equal(robot.point_jacobian(1, p), np.zeros((3, 6)))
        h = 1e-6
        sp, sm = robot.segments(q + h * v), robot.segments(q - h * v)
        assert np.abs((sp.a[1] - sm.a[1]) / (2 * h)).max() < 1e-9
        robot.kinematics(q, v)
        assert np.abs(robot.point_jacobian(0, 0.5 * (seg.a[0] + seg.b[0])) @ v).max() > 1e-3
    assert robot.self_pairs.tolist() == [[0, 1]]


def test_capsule_file_self_only_is_parsed_and_validated(tmp_path):
    from cell.core.robot import load_capsules, RobotModelError
    entry = {'name': 'base', 'link_a': 'base_link', 'point_a': [0, 0, 0.2],
             'link_b': 'base_link', 'point_b': [0.1, 0, 0.2], 'radius_m': 0.3}
    path = tmp_path / 'caps.yaml'
    for value, want in ((None, False), (True, True), (False, False)):
        e = dict(entry) if value is None else {**entry, 'self_only': value}
        path.write_text(yaml.safe_dump({'capsules': [e]}))
        caps, _ = load_capsules(path)
        assert caps[0].self_only is want
    for bad in ('yes', 1, 'true'):
        path.write_text(yaml.safe_dump({'capsules': [{**entry, 'self_only': bad}]}))
        with pytest.raises(RobotModelError, match='self_only'):
            load_capsules(path)
    # the committed file: the base's capsules are self_only, the arm's not
    caps, _ = load_capsules(config_dir() / 'robots' / 'kr16_capsules.yaml')
    assert [c.self_only for c in caps] == [c.link_a == 'base_link' for c in caps]
    assert any(c.self_only for c in caps)


def test_rotations_are_pinocchios():
    """The one home of rotations (cell.core.transforms) against Pinocchio's rpy and the
    closed-form Rodrigues formula."""
    import pinocchio as pin

    from cell.core.transforms import axis_angle, matrix_to_quat, quat_to_matrix, rpy_to_matrix

    rng = np.random.default_rng(5)
    for _ in range(200):
        rpy = rng.uniform(-math.pi, math.pi, 3)
        R = rpy_to_matrix(rpy)
        np.testing.assert_allclose(R, pin.rpy.rpyToMatrix(*rpy), rtol=0, atol=1e-15)
        q = matrix_to_quat(R)
        assert q[3] >= 0.0 and abs(np.linalg.norm(q) - 1.0) < 1e-15
        np.testing.assert_allclose(quat_to_matrix(q), R, rtol=0, atol=1e-15)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(-math.pi, math.pi)
        K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                      [-axis[1], axis[0], 0.0]])
        rodrigues = np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K
        np.testing.assert_allclose(axis_angle(axis, angle), rodrigues, rtol=0, atol=1e-15)

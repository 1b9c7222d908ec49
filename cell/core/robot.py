"""KR16 robot model: Pinocchio wrapper of the URDF placed in the world, capsules, thesis IK.

Everything is expressed in the cell's world frame: the base placement is folded into the
first joint's placement, so Pinocchio's "universe" is the world and gravity is world -z.
Jacobians are LOCAL_WORLD_ALIGNED (origin at the frame, axes of the world), ordered
[linear; angular]. J̇q̇ is the *classical* acceleration of the frame at zero joint
acceleration (not the spatial one). Joint order is A1..A6 (joint_a1..joint_a6), and the
joint angles equal the thesis / KUKA controller values (../shared/kr16.md).

The per-tick model update (`RobotModel.kinematics`) is one call into C++
(`cell/core/_pin_dynamics.cpp`: the same Pinocchio calls on a twin of `model` rebuilt from
`model.saveToString()`): ≈ 7-10 µs instead of ≈ 24-27 µs from Python (bench_plant.py).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
import pinocchio as pin
import yaml

from cell.core import _pin_dynamics
from cell.core.transforms import rot_z, skew

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

# Thesis DH lengths (table 3.1, kr16.md) [m].
D1, A1, A2, A3, D4, D6 = 0.675, 0.260, 0.680, 0.035, 0.670, 0.158
_RZ90 = rot_z(math.pi / 2)
_RZ180 = rot_z(math.pi)


class RobotModelError(ValueError):
    """The robot description or an input to the model is invalid."""


class CapsuleSpec(NamedTuple):
    """A link capsule: segment between two points fixed in link frames, swept by a ball.

    Both points must be fixed on the body of `link_a` (the segment is rigid on one body),
    coordinates in their link frames [m], radius [m]. `self_only`: the capsule takes part
    only in the robot's self pairs, never against obstacles or the other arm (the fixed
    base's: it stands on the floor and cannot move away from anything; YAML key
    ``self_only``, a bool, default false).
    """

    name: str
    link_a: str
    point_a: np.ndarray
    link_b: str
    point_b: np.ndarray
    radius_m: float
    self_only: bool = False


class KinematicState(NamedTuple):
    """Model quantities at (q, v), world frame, for the end-effector frame.

    position [m], rotation (3x3), J (6x6, LOCAL_WORLD_ALIGNED [v; w]), dJdq (6,) classical
    acceleration at zero qdd, twist (6,) = J v, M (6x6 symmetric), h (6,) = C v + g [N m],
    g (6,) [N m].
    """

    position: np.ndarray
    rotation: np.ndarray
    J: np.ndarray
    dJdq: np.ndarray
    twist: np.ndarray
    M: np.ndarray
    h: np.ndarray
    g: np.ndarray


class Segments(NamedTuple):
    """Capsule axes in the world: endpoints a, b (n, 3) [m], radii (n,) [m]."""

    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray


class IKResult(NamedTuple):
    """Inverse kinematics: solutions (k, 6) [rad] (k in 0, 2, 4, 8), reason when k == 0.

    `within_limits` (k,) tells which solutions respect the joint position limits, and
    `deltas` holds the thesis discriminants (Delta_1, Delta_2) of (3.14)-(3.20).
    """

    solutions: np.ndarray
    within_limits: np.ndarray
    reason: str
    deltas: tuple[float, float]


def load_capsules(path: str | Path) -> tuple[list[CapsuleSpec], list[tuple[str, str]]]:
    """Read a capsule YAML (config/robots/kr16_capsules.yaml): capsules and self pairs.

    Each entry of ``capsules``: name, link_a, point_a [m], link_b, point_b [m], radius_m
    [m] and optionally self_only (true/false, default false: see `CapsuleSpec`).

    Raises:
        RobotModelError: a capsule is malformed (its index and field named) or a self pair
            names an unknown capsule.
    """
    with open(path, encoding='utf-8') as f:
        d = yaml.safe_load(f)
    caps = []
    for i, c in enumerate(d.get('capsules', [])):
        try:
            r = float(c['radius_m'])
            pa = np.asarray(c['point_a'], dtype=float)
            pb = np.asarray(c['point_b'], dtype=float)
        except (KeyError, TypeError, ValueError) as exc:
            raise RobotModelError(f'{path}: capsules[{i}] is malformed: {exc}') from exc
        if not r > 0.0 or pa.shape != (3,) or pb.shape != (3,):
            raise RobotModelError(f'{path}: capsules[{i}] needs radius_m > 0 and 3-vectors')
        self_only = c.get('self_only', False)
        if not isinstance(self_only, bool):
            raise RobotModelError(f'{path}: capsules[{i}] ({c.get("name")!r}): self_only must '
                                  f'be true or false, got {self_only!r}')
        caps.append(CapsuleSpec(str(c['name']), str(c['link_a']), pa, str(c['link_b']), pb, r,
                                self_only))
    names = {c.name for c in caps}
    pairs = []
    for i, p in enumerate(d.get('self_pairs', [])):
        if len(p) != 2 or p[0] not in names or p[1] not in names:
            raise RobotModelError(f'{path}: self_pairs[{i}] = {p!r} names unknown capsules')
        pairs.append((str(p[0]), str(p[1])))
    return caps, pairs


@dataclass(frozen=True)
class JointLimits:
    """Joint limits from the URDF: position [rad], velocity [rad/s], effort [N m]."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


class NativeTwin:
    """A C++ twin (`cell.core._pin_dynamics.Arm`) of a RobotModel's model, kept current.

    `arm()` returns it, built on first use and rebuilt when the model has changed since
    (`RobotModel.model_version`: an `add_payload`). Each holder (the robot's own
    kinematics, a RigidBodyDynamics, a FollowerController) has its own, so each has its own
    Pinocchio Data.
    """

    __slots__ = ('_robot', '_arm', '_version')

    def __init__(self, robot: RobotModel) -> None:
        self._robot = robot
        self._arm: _pin_dynamics.Arm | None = None
        self._version = -1

    def arm(self) -> _pin_dynamics.Arm:
        """The twin of the model as it is now."""
        robot = self._robot
        if self._version != robot.model_version:
            self._arm = robot.native_arm()
            self._version = robot.model_version
        return self._arm  # type: ignore[return-value]


class RobotModel:
    """A KR16 placed in the world: FK, Jacobians, J̇q̇, M, h, g, capsules, thesis IK.

    Args:
        urdf_path: URDF file.
        base_pose: 4x4 pose of base_link in the world.
        ee_frame: frame whose pose/Jacobian `kinematics()` reports (e.g. tool0, camera).
        capsules: collision capsules (see `load_capsules`), kept as `capsules` (a list of
            `CapsuleSpec`: `capsules[i].self_only` tells a self-pair-only capsule); a
            capsule may sit on the fixed base (base_link: parent joint 0, its segment fixed
            in the world, its point Jacobian zero).
        self_pairs: names of non-adjacent capsule pairs checked for self collision.
    """

    JOINT_NAMES = ('joint_a1', 'joint_a2', 'joint_a3', 'joint_a4', 'joint_a5', 'joint_a6')

    def __init__(self, urdf_path: str | Path, *, base_pose: np.ndarray | None = None,
                 ee_frame: str = 'tool0', capsules: Sequence[CapsuleSpec] = (),
                 self_pairs: Sequence[tuple[str, str]] = ()) -> None:
        model = pin.buildModelFromUrdf(str(urdf_path))
        if tuple(model.names[1:]) != self.JOINT_NAMES:
            raise RobotModelError(f'{urdf_path}: joints {list(model.names[1:])} are not A1..A6')
        self.base_pose = np.eye(4) if base_pose is None else np.asarray(base_pose, float)
        base = pin.SE3(self.base_pose[:3, :3].copy(), self.base_pose[:3, 3].copy())
        model.jointPlacements[1] = base * model.jointPlacements[1]
        for f in model.frames:
            if f.parentJoint == 0 and f.name != 'universe':
                f.placement = base * f.placement
        self.model = model
        self._data = model.createData()
        # add_payload calls so far: a native_arm() twin built at another count is out of date
        self.model_version = 0
        # The C++ twin of kinematics() and whether _data lags behind its last update.
        self._twin = NativeTwin(self)
        self._data_behind = False
        if not model.existFrame(ee_frame):
            raise RobotModelError(f'unknown ee_frame {ee_frame!r}')
        self.ee_frame = ee_frame
        self.ee_id = model.getFrameId(ee_frame)
        self.flange_id = model.getFrameId('flange')
        self.limits = JointLimits(model.lowerPositionLimit.copy(),
                                  model.upperPositionLimit.copy(),
                                  model.velocityLimit.copy(), model.effortLimit.copy())
        self.nq = model.nq
        self._zeros = np.zeros(self.nq)
        self._set_capsules(list(capsules), list(self_pairs))

    # -- set-up ---------------------------------------------------------------------------

    def _set_capsules(self, caps: list[CapsuleSpec], pairs: list[tuple[str, str]]) -> None:
        self.capsules = caps
        jids, pa, pb = [], [], []
        for c in caps:
            for link in (c.link_a, c.link_b):
                if not self.model.existFrame(link):
                    raise RobotModelError(f'capsule {c.name}: unknown link {link!r}')
            fa = self.model.frames[self.model.getFrameId(c.link_a)]
            fb = self.model.frames[self.model.getFrameId(c.link_b)]
            # Express both points in the joint frame of link_a's body.
            jid = fa.parentJoint
            pa.append(fa.placement.act(c.point_a))
            # point_b in link_b frame -> world at q=0 -> link_a joint frame at q=0.
            d0 = self.model.createData()
            q0 = pin.neutral(self.model)
            pin.framesForwardKinematics(self.model, d0, q0)
            pw = d0.oMf[self.model.getFrameId(c.link_b)].act(c.point_b)
            pb.append(d0.oMi[jid].actInv(pw))
            del fb
            jids.append(jid)
        self._cap_joint = np.array(jids, dtype=int)
        self._cap_joint_list = [int(j) for j in jids]
        self._cap_pa = np.array(pa).reshape(-1, 3)
        self._cap_pb = np.array(pb).reshape(-1, 3)
        self._cap_r = np.array([c.radius_m for c in caps], dtype=float)
        n = len(caps)
        self._cap_pab = np.ones((n, 4, 2))
        self._cap_pab[:, :3, 0] = self._cap_pa
        self._cap_pab[:, :3, 1] = self._cap_pb
        index = {c.name: i for i, c in enumerate(caps)}
        self.self_pairs = np.array([(index[a], index[b]) for a, b in pairs], dtype=int)

    def add_payload(self, mass_kg: float, com_in_link6_m: np.ndarray) -> None:
        """Add a point-mass payload rigidly to link_6 (e.g. 16 kg at 0.1 m past the flange)."""
        if not mass_kg > 0.0:
            raise RobotModelError(f'payload mass_kg must be > 0, got {mass_kg}')
        jid = self.model.getJointId('joint_a6')
        extra = pin.Inertia(float(mass_kg), np.asarray(com_in_link6_m, float), np.zeros((3, 3)))
        self.model.inertias[jid] = self.model.inertias[jid] + extra
        self._data = self.model.createData()
        self._data_behind = False
        self.model_version += 1  # every NativeTwin rebuilds from the new model

    # -- the C++ twin ----------------------------------------------------------------------

    @property
    def data(self) -> pin.Data:
        """Pinocchio Data of `model`, as the last update left it.

        `kinematics()` runs in C++ on its own Data; the first access after it brings this
        one up to date by the same sequence in Python (`_reference_kinematics`), so
        `segments()`, `point_jacobian()` and readers of `data` see that update.
        """
        if self._data_behind:
            self._reference_kinematics(*self._twin.arm().last_state())
        return self._data

    def native_arm(self) -> _pin_dynamics.Arm:
        """A new C++ twin of the model as it is now (`cell.core._pin_dynamics.Arm`).

        Rebuilt from `model.saveToString()`, so payloads included. `model_version` counts
        the `add_payload` calls: a twin built at another version is out of date
        (`NativeTwin` keeps one current).
        """
        return _pin_dynamics.Arm(self.model.saveToString(), self.ee_frame)

    # -- checks ---------------------------------------------------------------------------

    def check_state(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        """Raise RobotModelError unless q (and v) are finite 6-vectors."""
        for name, x in (('q', q), ('v', v)):
            if x is None:
                continue
            if np.shape(x) != (self.nq,) or not np.all(np.isfinite(x)):
                raise RobotModelError(f'{name} must be {self.nq} finite numbers, got {x!r}')

    # -- kinematics and dynamics ------------------------------------------------------------

    def kinematics(self, q: np.ndarray, v: np.ndarray) -> KinematicState:
        """Full model update at (q, v): FK, J, J̇q̇, M, h, g for the end-effector frame.

        One call into C++ (`_pin_dynamics.Arm.kinematics`) running the Pinocchio sequence
        of `_reference_kinematics`; every field is a fresh array.

        Raises:
            ValueError: q or v is not 6 numbers.
        """
        state = KinematicState._make(self._twin.arm().kinematics(q, v))
        self._data_behind = True
        return state

    def _reference_kinematics(self, q: np.ndarray, v: np.ndarray) -> KinematicState:
        """`kinematics` in Python, on `data` (the oracle of the tests, and the data sync).

        Pinocchio 4's Python computeAllTerms fills M symmetrically (checked by the tests),
        so it is used as is.
        """
        self._data_behind = False  # this is now the last update of data
        model, data = self.model, self._data
        pin.computeAllTerms(model, data, q, v)
        pin.updateFramePlacement(model, data, self.ee_id)
        J = pin.getFrameJacobian(model, data, self.ee_id, LWA)
        pin.forwardKinematics(model, data, q, v, self._zeros)
        dJdq = pin.getFrameClassicalAcceleration(model, data, self.ee_id, LWA).vector
        T = data.oMf[self.ee_id].homogeneous
        return KinematicState(T[:3, 3], T[:3, :3], J, dJdq, J @ v, data.M.copy(),
                              data.nle.copy(), data.g.copy())

    def frame_pose(self, q: np.ndarray, frame: str | None = None) -> np.ndarray:
        """4x4 world pose of a frame (default: the end-effector frame) at q."""
        fid = self.ee_id if frame is None else self.model.getFrameId(frame)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[fid].homogeneous.copy()

    def frame_jacobian(self, q: np.ndarray, frame: str | None = None) -> np.ndarray:
        """6x6 LOCAL_WORLD_ALIGNED Jacobian of a frame at q."""
        fid = self.ee_id if frame is None else self.model.getFrameId(frame)
        return pin.computeFrameJacobian(self.model, self.data, q, fid, LWA)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia M(q) (crba), symmetric [kg m^2]."""
        return pin.crba(self.model, self.data, q).copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Gravity torques g(q) [N m]."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def nonlinear_effects(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """h(q, v) = C(q, v) v + g(q) [N m] (rnea at zero acceleration)."""
        return pin.nonLinearEffects(self.model, self.data, q, v).copy()

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations from torques (ABA) [rad/s^2]."""
        return pin.aba(self.model, self.data, q, v, tau).copy()

    # -- capsules ---------------------------------------------------------------------------

    def segments(self, q: np.ndarray | None = None) -> Segments:
        """Capsule axes in the world. With q=None, uses the last kinematics() update."""
        if q is not None:
            pin.forwardKinematics(self.model, self.data, q)
        oMi = self.data.oMi
        H = np.array([oMi[j].homogeneous for j in self._cap_joint_list])
        ab = H @ self._cap_pab  # (n, 4, 2): both endpoints in one batched product
        return Segments(ab[:, :3, 0], ab[:, :3, 1], self._cap_r)

    def point_jacobian(self, capsule: int, point_world: np.ndarray) -> np.ndarray:
        """3x6 linear Jacobian of a point fixed on a capsule's body, after kinematics().

        J_p = J_v - [p - o]x J_w with J of the body's joint (LOCAL_WORLD_ALIGNED), the
        mapping used for full-body avoidance (5.33). Zero for a capsule on the fixed base
        (joint 0: no joint moves it).
        """
        jid = int(self._cap_joint[capsule])
        if jid == 0:
            return np.zeros((3, self.nq))
        Jj = pin.getJointJacobian(self.model, self.data, jid, LWA)
        r = point_world - self.data.oMi[jid].translation
        return Jj[:3] - skew(r) @ Jj[3:]

    # -- thesis inverse kinematics (3.2) -------------------------------------------------------

    def inverse_kinematics(self, T_flange_base: np.ndarray, *, q1_last: float = 0.0,
                           q4_last: float = 0.0, tol: float = 1e-9) -> IKResult:
        """All analytic IK solutions (thesis 3.2) for a flange/tool0 pose in the base frame.

        Args:
            T_flange_base: 4x4 pose of tool0 (= flange origin) in base_link coordinates.
            q1_last: value kept for q1 when the wrist centre is on the A1 axis (3.2.3).
            q4_last: value kept for q4 when q5 = 0 (3.27-3.28).
            tol: singular-case tolerance.

        Returns:
            IKResult with up to 8 solutions (q in (-pi, pi], A4/A6 also valid +-2pi).
        """
        T = np.asarray(T_flange_base, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            return IKResult(np.zeros((0, 6)), np.zeros(0, bool), 'pose is not a finite 4x4',
                            (math.nan, math.nan))
        o = _RZ90 @ T[:3, 3]
        R = _RZ90 @ T[:3, :3] @ _RZ180
        oc = o - D6 * R[:, 2]
        xc, yc, zc = oc
        rho = math.hypot(xc, yc)
        q11 = math.atan2(xc, yc) if rho > tol else q1_last
        sols: list[np.ndarray] = []
        deltas = []
        delta_ = math.hypot(A3, D4)
        phi = math.atan2(A3, D4)
        for q1 in (q11, q11 + math.pi):
            r = xc * math.sin(q1) + yc * math.cos(q1)
            u = r - A1
            w = D1 - zc
            D = (u * u + w * w - A2 * A2 - A3 * A3 - D4 * D4) / (2 * A2)
            disc = delta_ * delta_ - D * D
            deltas.append(disc)
            if disc < -tol:
                continue
            acos = math.acos(max(-1.0, min(1.0, D / delta_)))
            for q3 in (-phi + acos, -phi - acos):
                c3, s3 = math.cos(q3), math.sin(q3)
                Aa = A2 + D4 * c3 - A3 * s3
                Bb = D4 * s3 + A3 * c3
                q2 = math.atan2(w, u) - math.atan2(Bb, Aa)
                R03 = _dh_rotation_0_3(q1, q2, q3)
                r36 = R03.T @ R
                for q456 in _wrist_solutions(r36, q4_last, tol):
                    sols.append(np.array([q1, q2, q3, *q456]))
                if disc <= tol:
                    break  # q31 == q32: count one elbow configuration
        if not sols:
            return IKResult(np.zeros((0, 6)), np.zeros(0, bool),
                            'pose out of reach: Delta_1 < 0 and Delta_2 < 0 (3.14)',
                            (deltas[0], deltas[1]))
        Q = _wrap(np.array(sols))
        lo, hi = self.limits.lower, self.limits.upper
        within = np.all((Q >= lo - 1e-12) & (Q <= hi + 1e-12), axis=1)
        return IKResult(Q, within, '', (deltas[0], deltas[1]))

    @staticmethod
    def elbow_up(q: np.ndarray) -> bool:
        """True if the A3 axis lies above the shoulder-wrist line (elbow-up configuration)."""
        # In the arm plane: shoulder at (A1, D1), elbow at +A2 along angle -q2 (A2 axis y).
        c2, s2 = math.cos(q[1]), math.sin(q[1])
        c23, s23 = math.cos(q[1] + q[2]), math.sin(q[1] + q[2])
        ex, ez = A2 * c2, -A2 * s2
        wx, wz = ex + D4 * c23 - A3 * s23, ez - A3 * c23 - D4 * s23
        return (wx * ez - wz * ex) > 0.0


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]])


def _dh_rotation_0_3(q1: float, q2: float, q3: float) -> np.ndarray:
    """Rotation of DH frame 3 in the thesis base frame (rows 0-3 of table 3.1)."""
    T = (_dh(math.pi / 2, 0.0, 0.0, math.pi) @ _dh(q1, -D1, A1, math.pi / 2)
         @ _dh(q2, 0.0, A2, 0.0) @ _dh(q3 + math.pi / 2, 0.0, A3, -math.pi / 2))
    return T[:3, :3]


def _wrist_solutions(r: np.ndarray, q4_last: float, tol: float) -> list[tuple[float, ...]]:
    """q4, q5, q6 from R_6^3 = r (3.22-3.28); two solutions, or one when q5 = 0."""
    c5 = max(-1.0, min(1.0, -r[2, 2]))
    s5 = math.hypot(r[0, 2], r[1, 2])
    if s5 < tol:
        # q5 = 0 (or pi): keep q4, take q6 from the combined angle (3.27-3.28).
        q5 = 0.0 if c5 > 0 else math.pi
        q46 = math.atan2(-r[0, 1], -r[0, 0]) if c5 > 0 else math.atan2(r[0, 1], r[0, 0])
        q6 = q46 - q4_last if c5 > 0 else q4_last - q46
        return [(q4_last, q5, q6)]
    q4 = math.atan2(r[1, 2], r[0, 2])
    q5 = math.atan2(s5, c5)
    q6 = math.atan2(-r[2, 1], -r[2, 0])
    return [(q4, q5, q6), (q4 + math.pi, -q5, q6 + math.pi)]


def _wrap(q: np.ndarray) -> np.ndarray:
    return (q + math.pi) % (2 * math.pi) - math.pi


def load_robot(placement: 'RobotPlacement') -> RobotModel:  # noqa: F821
    """Build the RobotModel of a cell placement (leader or follower of config/cell.yaml)."""
    caps, pairs = load_capsules(placement.capsules)
    return RobotModel(placement.urdf, base_pose=placement.base_pose,
                      ee_frame=placement.ee_frame, capsules=caps, self_pairs=pairs)

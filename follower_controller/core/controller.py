"""The follower controller: synchronization with full-body obstacle avoidance (thesis ch. 6).

One `FollowerController.step` per control tick (1 kHz):

1. model update at (q, q̇): M, h, J (LOCAL_WORLD_ALIGNED), J̇q̇, the spatial joint Jacobian
   and the capsule axes (one `computeAllTerms`);
2. desired tool state = leader tool state composed with the sync offset
   (`cell.core.sync_reference.compose_offset`), ramped in at start and after a stale
   reference resumes; a stale reference (None) holds the last desired pose;
3. repulsion: obstacles (tracked from the camera stream, `tracker`; one `near` call of the
   distance backend, each obstacle with its field's range), the leader arm's capsules and
   the non-adjacent self pairs (one `pin.computeDistances` over capsule pairs, `_ArmScene`);
   distance field (5.1) or time to collision (5.3-5.4);
   full body: W = J⁺ᵀ Σ J_pᵀ F_p (5.33, damped); end effector: W_p = Σ F (5.19);
4. contacts: one normal per obstacle group (its part of W_p), projector on the free
   directions (6.10), γ and β (6.47/6.54/6.93, `projection`);
5. U (6.91) with saturated feedback, τ = M (J⁺ (U - J̇q̇) + u_c) + h (6.80, 6.97),
   clipped at the effort limits.
"""

from __future__ import annotations

import math
import operator
import time
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import coal
import numpy as np
import pinocchio as pin

from cell.core.obstacles import bounding_sphere
from cell.core.observation import ObstacleObservation
from cell.core.robot import RobotModel
from cell.core.sync_reference import compose_offset, ToolState
from follower_controller.core.config import ControllerConfig
from follower_controller.core.distance import (
    capsule_placement, DistanceConfig, make_distance_backend)
from follower_controller.core.errors import ControllerConfigError, ControllerInputError
from follower_controller.core.projection import (
    constrained_basis_rows, free_projector_rows, gamma_rows, ProjectorFilter)
from follower_controller.core.repulsion import (
    distance_field_scalar, joint_limit_repulsion, ttc_field_scalar)
from follower_controller.core.sync_law import (
    apply_ramp, make_ramp, matvec3, matvec3_t, orientation_command, orientation_terms,
    RampOffset, rate_inverse_rows, rotation_angle, sat3)
from follower_controller.core.tracker import ObstacleTracker, TrackerConfig

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
try:  # the gufuncs behind np.linalg.inv/det, without their Python wrappers (~4x faster)
    from numpy.linalg import _umath_linalg as _ul

    def _inv(a: np.ndarray) -> np.ndarray:
        return _ul.inv(a, signature='d->d')

    def _det(a: np.ndarray) -> float:
        return float(_ul.det(a, signature='d->d'))
except (ImportError, AttributeError, TypeError):  # pragma: no cover
    _inv = np.linalg.inv

    def _det(a: np.ndarray) -> float:
        return float(np.linalg.det(a))
_Z3 = np.zeros(3)
_NO_NORMALS = np.zeros((0, 3))
_GET_D = operator.attrgetter('min_distance')
# Contact group keys besides obstacle ids (ids are >= 0).
_LEADER = -1
_SELF = -2

# A distance backend: (seg_a (S,3), seg_b (S,3), radius (S,), obstacles) -> an object with
# distance, point_robot, point_obstacle, normal, seg_index, obs_index arrays and optionally
# point_obstacle_velocity (follower_controller.core.distance.PairDistances). The obstacles are
# the tracker's `TrackedObstacle`s (id, shape, pose, linear_velocity, angular_velocity, like
# `PosedObstacle`). The built-in backends are called through their sparse `near` method.
DistanceFn = Callable[[np.ndarray, np.ndarray, np.ndarray, Sequence[Any]], Any]


class ControllerInput(NamedTuple):
    """Everything one control tick needs.

    Attributes:
        t_s: time of the state [s] (sim or wall clock of the graph).
        q: follower joint positions (6,) [rad].
        v: follower joint velocities (6,) [rad/s].
        leader_tool: the leader's tool state in the world; None when stale.
        leader_q: leader joint positions (6,) [rad] (its capsules are obstacles); None: unknown.
        leader_v: leader joint velocities (6,) [rad/s] (for TTC); None: zero.
        obstacles: a new camera frame; None when no frame arrived this tick.
        obstacle_fields: per obstacle id 'distance' or 'ttc' (else config.field_default).
    """

    t_s: float
    q: np.ndarray
    v: np.ndarray
    leader_tool: ToolState | None = None
    leader_q: np.ndarray | None = None
    leader_v: np.ndarray | None = None
    obstacles: list[ObstacleObservation] | None = None
    obstacle_fields: Mapping[int, str] | None = None


class ControllerStatus(NamedTuple):
    """What the controller did this tick (published on follower/controller/state).

    Attributes:
        desired_position: desired tool position actually tracked (ramped/held) [m].
        desired_rotation: desired tool rotation (3x3).
        position_error: x - x_sync, against the synchronization reference (or the hold
            pose while holding) [m].
        position_error_norm_m: its norm [m].
        orientation_error_rad: angle of R_syncᵀ R [rad].
        projected_error_norm_m: |P e| with P the projector on the free directions of the
            active contacts (6.10); equals the error norm without contact [m].
        min_clearance_m: smallest signed clearance the controller saw (obstacle pairs of the
            distance backend, which reports a lower bound for pairs its broad phase skipped;
            every leader and self pair); inf if none [m].
        active_contacts: number of independent constrained directions (rows of normals).
        active_normals: (m, 3) orthonormal constrained directions (position).
        saturated: a torque, a feedback term or a repulsion hit its limit.
        solve_time_s: wall time of this step [s].
        det_j: det J of the end-effector Jacobian.
        holding: the leader reference is stale and the last desired pose is held.
        ramping: the desired pose is ramping in toward the reference.
        fallback: a non-finite torque was replaced by the safe fallback (h, clipped).
    """

    desired_position: np.ndarray
    desired_rotation: np.ndarray
    position_error: np.ndarray
    position_error_norm_m: float
    orientation_error_rad: float
    projected_error_norm_m: float
    min_clearance_m: float
    active_contacts: int
    active_normals: np.ndarray
    saturated: bool
    solve_time_s: float
    det_j: float
    holding: bool
    ramping: bool
    fallback: bool


class ControllerOutput(NamedTuple):
    """Joint torques (6,) [N m] and the status of the tick."""

    tau: np.ndarray
    status: ControllerStatus


class _Pairs(NamedTuple):
    """Repulsion pairs of one tick (only pairs with a nonzero force)."""

    body: np.ndarray       # (K,) follower capsule index
    wrench: np.ndarray     # (K, 6) world-origin wrench [F; p × F] of the force F at p
    group: list            # (K,) contact group: obstacle id, _LEADER or _SELF


def _finite_vec(name: str, x: Any, n: int) -> np.ndarray:
    if type(x) is not np.ndarray or x.dtype != np.float64:
        x = np.asarray(x, dtype=float) if x is not None else np.zeros(0)
    if x.shape != (n,) or not math.isfinite(float(x @ x)):
        raise ControllerInputError(name, x, f'must be {n} finite numbers')
    return x


def _valid_tool(ts: ToolState | None) -> bool:
    """A usable reference: 3-vectors and a 3x3 rotation (|RᵀR - I| < 1e-6), all finite."""
    if ts is None:
        return False
    try:
        R = ts.rotation
        parts = (ts.position, ts.linear_velocity, ts.angular_velocity,
                 ts.linear_acceleration, ts.angular_acceleration)
        if R.shape != (3, 3) or any(p.shape != (3,) for p in parts):
            return False
        r0, r1, r2 = R.tolist()
        total = sum(r0) + sum(r1) + sum(r2)
        for p in parts:
            total += sum(p.tolist())
        if not math.isfinite(total):
            return False
        err = 0.0
        for i in range(3):
            for j in range(i, 3):
                c = r0[i] * r0[j] + r1[i] * r1[j] + r2[i] * r2[j]
                err += abs(c - 1.0) if i == j else abs(c)
        return err < 1e-6
    except (TypeError, ValueError, AttributeError):
        return False


class _Capsules:
    """Fast capsule axes of a RobotModel from its Pinocchio data (after FK)."""

    def __init__(self, robot: RobotModel) -> None:
        model = robot.model
        data = model.createData()
        q0 = pin.neutral(model)
        pin.forwardKinematics(model, data, q0)
        seg = robot.segments(q0)
        self.names = [c.name for c in robot.capsules]
        jids = []
        pab = np.ones((len(robot.capsules), 4, 2))
        for i, c in enumerate(robot.capsules):
            jid = model.frames[model.getFrameId(c.link_a)].parentJoint
            jids.append(int(jid))
            pab[i, :3, 0] = data.oMi[jid].actInv(seg.a[i])
            pab[i, :3, 1] = data.oMi[jid].actInv(seg.b[i])
        self.joint = jids
        self.pab = pab
        self.radius = np.asarray(seg.radius, float).copy()
        nv = model.nv
        support = np.zeros((len(jids), nv))
        for i, jid in enumerate(jids):
            for j in model.supports[jid]:
                if j > 0:
                    support[i, model.joints[j].idx_v] = 1.0
        self.support = support
        self.count = len(jids)

    def axes(self, data: pin.Data) -> tuple[np.ndarray, np.ndarray]:
        """Capsule endpoints a, b (n, 3) in the world from data.oMi."""
        L = data.oMi.tolist()
        H = np.array([L[j].homogeneous for j in self.joint])
        ab = H @ self.pab
        return ab[:, :3, 0], ab[:, :3, 1]


def _renamed(model: pin.Model, prefix: str) -> pin.Model:
    m = pin.Model(model)
    for i in range(1, m.njoints):
        m.names[i] = prefix + m.names[i]
    for f in m.frames:
        f.name = prefix + f.name
    return m


class _ArmHit(NamedTuple):
    """A leader or self pair within its range (world, Python floats)."""

    kind: int           # _LEADER or _SELF
    i: int              # follower capsule
    j: int              # leader capsule (_LEADER) or second follower capsule (_SELF)
    distance: float     # surface clearance [m]
    point_i: list       # point on capsule i's axis [m]
    point_j: list       # point on capsule j's axis [m]
    normal: list        # unit normal from j to i


class _ArmScene:
    """The follower's capsules against the leader's and against themselves, in C++.

    One Pinocchio model of both arms (the leader appended; used for nothing but the
    placements) and one ``pin.GeometryModel`` of their capsules (``coal.Capsule`` fixed on
    their joints), with every follower-leader pair and the follower's self pairs. Per tick:
    forward kinematics of both arms, one ``pin.computeDistances`` over the active pairs
    (closed-form capsule-capsule distances; each result cleared), the distances read
    through cached proxies, witness points only for the pairs within range. Cheaper than a
    numpy bounding-sphere broad phase over these ~35 pairs.
    """

    def __init__(self, follower: RobotModel, caps: _Capsules, leader: RobotModel | None,
                 lcaps: _Capsules | None, self_pairs: np.ndarray, leader_range_m: float,
                 self_range_m: float) -> None:
        if leader is not None:
            model = pin.appendModel(follower.model, _renamed(leader.model, 'leader/'), 0,
                                    pin.SE3.Identity())
        else:
            model = pin.Model(follower.model)
        self.model, self.data = model, model.createData()
        self.nq_f = follower.nq
        self.q = pin.neutral(model)
        gm = pin.GeometryModel()
        f_ids = []
        for k in range(caps.count):
            pl, length = capsule_placement(caps.pab[k, :3, 0], caps.pab[k, :3, 1])
            f_ids.append(gm.addGeometryObject(pin.GeometryObject(
                f'follower_{k}', caps.joint[k], pl, coal.Capsule(float(caps.radius[k]), length))))
        l_ids = []
        if lcaps is not None:
            off = follower.model.njoints - 1
            for k in range(lcaps.count):
                pl, length = capsule_placement(lcaps.pab[k, :3, 0], lcaps.pab[k, :3, 1])
                l_ids.append(gm.addGeometryObject(pin.GeometryObject(
                    f'leader_{k}', lcaps.joint[k] + off, pl,
                    coal.Capsule(float(lcaps.radius[k]), length))))
        pairs = []  # (kind, i, j, range, r_i, r_j)
        for i, fi in enumerate(f_ids):
            for j, lj in enumerate(l_ids):
                gm.addCollisionPair(pin.CollisionPair(fi, lj))
                pairs.append((_LEADER, i, j, leader_range_m, float(caps.radius[i]),
                              float(lcaps.radius[j])))  # type: ignore[union-attr]
        for i, j in np.asarray(self_pairs, dtype=int).reshape(-1, 2).tolist():
            gm.addCollisionPair(pin.CollisionPair(f_ids[i], f_ids[j]))
            pairs.append((_SELF, i, j, self_range_m, float(caps.radius[i]),
                          float(caps.radius[j])))
        self.gm, self.gd = gm, pin.GeometryData(gm)
        for req in self.gd.distanceRequests:
            req.enable_signed_distance = True
        self.pairs = pairs
        self.results = list(self.gd.distanceResults)
        kinds = np.array([p[0] for p in pairs], dtype=int)
        self._kinds = kinds
        self._mode: tuple[bool, bool] | None = None
        self._active: list = []
        self._active_idx: list[int] = []
        self._rho = np.zeros(0)

    def _activate(self, leader_on: bool, self_on: bool) -> None:
        mode = (leader_on, self_on)
        if mode == self._mode:
            return
        on = ((self._kinds == _LEADER) & leader_on) | ((self._kinds == _SELF) & self_on)
        n = self.gm.ngeoms
        cmap = np.zeros((n, n), dtype=bool)
        for k, cp in enumerate(self.gm.collisionPairs):
            cmap[cp.first, cp.second] = bool(on[k])
        self.gd.setActiveCollisionPairs(self.gm, cmap, True)
        idx = np.flatnonzero(on).tolist()
        self._active_idx = idx
        self._active = [self.results[k] for k in idx]
        self._rho = np.array([self.pairs[k][3] for k in idx])
        self._mode = mode

    def update(self, q: np.ndarray, leader_q: np.ndarray | None,
               self_on: bool) -> tuple[list[_ArmHit], float]:
        """Pairs within range and the smallest clearance of the active pairs [m]."""
        leader_on = leader_q is not None
        self._activate(leader_on, self_on)
        if not self._active:
            return [], math.inf
        qc = self.q
        qc[:self.nq_f] = q
        if leader_on:
            qc[self.nq_f:] = leader_q
        pin.forwardKinematics(self.model, self.data, qc)
        pin.updateGeometryPlacements(self.model, self.data, self.gm, self.gd)
        pin.computeDistances(self.gm, self.gd)
        act = self._active
        d = np.fromiter(map(_GET_D, act), float, len(act))
        hits = []
        for k in np.flatnonzero(d <= self._rho).tolist():
            res = act[k]
            kind, i, j, _, ri, rj = self.pairs[self._active_idx[k]]
            p1 = res.getNearestPoint1().tolist()  # on capsule i's surface
            p2 = res.getNearestPoint2().tolist()  # on capsule j's surface
            w = [p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2]]
            dk = float(d[k])
            wn = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
            if dk > 1e-9 and wn > 1e-12:
                n = [w[0] / wn, w[1] / wn, w[2] / wn]
            else:  # touching or overlapping: coal's normal points from i to j
                nc = res.normal.tolist()
                n = [-nc[0], -nc[1], -nc[2]]
            hits.append(_ArmHit(kind, i, j, dk,
                                [p1[0] + ri * n[0], p1[1] + ri * n[1], p1[2] + ri * n[2]],
                                [p2[0] - rj * n[0], p2[1] - rj * n[1], p2[2] - rj * n[2]], n))
        return hits, float(d.min())


class FollowerController:
    """Synchronization-with-avoidance controller (thesis ch. 6, DESIGN.md section 3).

    Args:
        config: the settings.
        follower: the follower's RobotModel (its `data` is used for the model update).
        leader: the leader's RobotModel (for its capsules); None: the leader is no obstacle.
        sync_offset: 4x4 transform of the desired follower tool in the leader tool frame.
        distance_fn: obstacle distance function (see `DistanceFn`); default: the
            `distance_backend` of the config (`follower_controller.core.distance`), one
            instance whose `near` gives each obstacle its field's range (ρ₀, or
            ttc_influence_m for a TTC obstacle).
    """

    def __init__(self, config: ControllerConfig, follower: RobotModel,
                 leader: RobotModel | None, sync_offset: np.ndarray, *,
                 distance_fn: DistanceFn | None = None) -> None:
        self.config = config
        self.follower = follower
        self.leader = leader
        self.sync_offset = np.asarray(sync_offset, dtype=float)
        if self.sync_offset.shape != (4, 4):
            raise ControllerConfigError('sync_offset', sync_offset, 'must be a 4x4 transform')
        self._model = follower.model
        self._data = follower.data
        self._ee = follower.ee_id
        self._caps = _Capsules(follower)
        self._lcaps = _Capsules(leader) if leader is not None else None
        self._self_pairs = np.asarray(follower.self_pairs, dtype=int).reshape(-1, 2)
        self._tau_max = follower.limits.effort * config.torque_limit_scale
        self._friction = np.asarray(config.friction_viscous_nm_s_per_rad, dtype=float)
        self._tau_max_l = self._tau_max.tolist()
        self._q_lo = follower.limits.lower
        self._q_hi = follower.limits.upper
        self._q_lo_l = self._q_lo.tolist()
        self._q_hi_l = self._q_hi.tolist()
        self._lam2I = (config.jacobian_damping ** 2) * np.eye(6)
        self._distance_fn = distance_fn
        self._backend: Any = None
        self._range_cache: tuple[int, np.ndarray] | None = None
        self._reach_cache: dict[int, tuple[Any, float]] = {}
        lead = leader if (leader is not None and config.leader_avoidance) else None
        self_pairs = self._self_pairs if config.self_collision else np.zeros((0, 2), int)
        if lead is not None or len(self_pairs):
            self._arm: _ArmScene | None = _ArmScene(
                follower, self._caps, lead, self._lcaps if lead is not None else None,
                self_pairs, config.ttc_influence_m if config.leader_field == 'ttc'
                else config.rho0_m, config.self_rho0_m)
        else:
            self._arm = None
        self.tracker = ObstacleTracker(TrackerConfig(
            velocity_tau_s=config.tracker_velocity_tau_s, timeout_s=config.tracker_timeout_s,
            max_extrapolation_s=config.tracker_max_extrapolation_s,
            max_speed_mps=config.tracker_max_speed_mps))
        self._pos_filter = ProjectorFilter(config.normal_filter_tau_s)
        self._ori_filter = ProjectorFilter(config.normal_filter_tau_s)
        self.reset()

    # -- state ----------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the reference history, ramps, holds, obstacle tracks and filters."""
        self._started = False
        self._holding = False
        self._hold: ToolState | None = None
        self._last_desired: ToolState | None = None
        self._ramp: RampOffset | None = None
        self.tracker.reset()
        self._backend = None
        self._pos_filter.reset()
        self._ori_filter.reset()

    def _obstacle_backend(self) -> Any:
        """The obstacle distance function, or the config's backend (created on first use).

        The coal backend gets the follower's capsules bound to their joints, so Pinocchio
        places them from the model update of the tick.
        """
        if self._backend is None:
            if self._distance_fn is not None:
                self._backend = self._distance_fn
            else:
                cfg = self.config
                backend = make_distance_backend(DistanceConfig(
                    distance_backend=cfg.distance_backend,
                    rho_max_m=max(cfg.rho0_m, cfg.ttc_influence_m)))
                if hasattr(backend, 'bind_robot'):
                    caps = self._caps
                    placed = [capsule_placement(caps.pab[k, :3, 0], caps.pab[k, :3, 1])
                              for k in range(caps.count)]
                    backend.bind_robot(self._model, self._data, caps.joint,
                                       [p for p, _ in placed], caps.radius,
                                       np.array([length for _, length in placed]))
                self._backend = backend
        return self._backend

    def _ranges(self, ttc_obs: list[bool], tracked: Sequence[Any], seg_a: np.ndarray,
                seg_b: np.ndarray, body_twists: Callable[[], list] | None) -> np.ndarray:
        """Influence distance per tracked obstacle [m]: ρ₀, or the TTC field's reach.

        The TTC field (5.3-5.4) is zero unless d ≤ T₀ (-ḋ) or d ≤ ttc_guard_rho0_m, and
        -ḋ ≤ (fastest robot axis point) + (fastest obstacle surface point), so a TTC
        obstacle's range is min(ttc_influence_m, max(guard, T₀ (v_robot + v_obstacle))):
        the pairs beyond it would get no force. The robot bound is the largest speed of the
        capsule end points (speed is convex along a segment); the obstacle's is
        |v| + |ω| R with R its bounding radius about its origin.
        """
        cfg = self.config
        if body_twists is None:
            key = len(ttc_obs)
            cache = self._range_cache
            if cache is None or cache[0] != key:
                cache = (key, np.full(key, cfg.rho0_m))
                self._range_cache = cache
            return cache[1]
        v_rob = 0.0
        al, bl = seg_a.tolist(), seg_b.tolist()
        for w, pa, pb in zip(body_twists(), al, bl):
            for p in (pa, pb):
                vx = w[0] + w[4] * p[2] - w[5] * p[1]
                vy = w[1] + w[5] * p[0] - w[3] * p[2]
                vz = w[2] + w[3] * p[1] - w[4] * p[0]
                v_rob = max(v_rob, vx * vx + vy * vy + vz * vz)
        v_rob = math.sqrt(v_rob)
        out = []
        for o, ttc in zip(tracked, ttc_obs):
            if not ttc:
                out.append(cfg.rho0_m)
                continue
            lin, ang = o.linear_velocity, o.angular_velocity
            v_o = 0.0 if lin is None else math.sqrt(float(lin @ lin))
            w_o = 0.0 if ang is None else math.sqrt(float(ang @ ang))
            if w_o > 0.0:
                v_o += w_o * self._reach(o.shape)
            out.append(min(cfg.ttc_influence_m,
                           max(cfg.ttc_guard_rho0_m, cfg.ttc0_s * (v_rob + v_o))))
        return np.array(out)

    def _reach(self, shape: Any) -> float:
        """Largest distance of a shape's points from its frame origin (inf if unbounded)."""
        r = self._reach_cache.get(id(shape))
        if r is None or r[0] is not shape:
            c, rad = bounding_sphere(shape)
            r = (shape, float(np.sqrt(c @ c)) + rad)
            if len(self._reach_cache) > 256:  # shapes come and go with the camera stream
                self._reach_cache.clear()
            self._reach_cache[id(shape)] = r
        return r[1]

    # -- reference ------------------------------------------------------------------------------

    def _desired(self, inp: ControllerInput, x: np.ndarray, xdot: np.ndarray,
                 R: np.ndarray) -> tuple[ToolState, ToolState, bool]:
        """(desired tracked, sync reference for the status, ramping)."""
        cfg = self.config
        if _valid_tool(inp.leader_tool):
            ref = compose_offset(inp.leader_tool, self.sync_offset)
            if not self._started or self._holding:
                last = self._last_desired
                if last is None:
                    start = (x, xdot, R)
                else:
                    start = (last.position, last.linear_velocity, last.rotation)
                self._ramp = make_ramp(inp.t_s, start[0], start[1], start[2], ref,
                                       min_duration_s=cfg.ramp_time_s,
                                       accel_max_mps2=cfg.ramp_accel_max_mps2,
                                       angular_accel_max_radps2=cfg.ramp_angular_accel_max_radps2)
                self._started = True
                self._holding = False
                self._hold = None
            ramping = False
            des = ref
            if self._ramp is not None:
                des, ramping = apply_ramp(ref, self._ramp, inp.t_s)
                if not ramping:
                    self._ramp = None
            self._last_desired = des
            return des, ref, ramping
        if not self._holding:
            last = self._last_desired
            pos, rot = (x.copy(), R.copy()) if last is None else (last.position, last.rotation)
            self._hold = ToolState(pos, rot, _Z3, _Z3, _Z3, _Z3)
            self._holding = True
            self._ramp = None
            self._last_desired = self._hold
        return self._hold, self._hold, False

    # -- repulsion ------------------------------------------------------------------------------

    def _pairs(self, inp: ControllerInput, seg_a: np.ndarray, seg_b: np.ndarray,
               q: np.ndarray, v: np.ndarray) -> tuple[_Pairs | None, float]:
        """All pairs with a nonzero repulsion, and the smallest clearance evaluated."""
        cfg = self.config
        caps = self._caps
        bodies, points, forces, groups = [], [], [], []
        min_clear = math.inf
        t = inp.t_s
        twists: list = []

        def body_twists() -> list:
            """Spatial twists [v_O; ω] of the capsule bodies, computed once if needed."""
            if not twists:
                twists.extend(((caps.support * v) @ self._data.J.T).tolist())
            return twists

        def point_vel(body: int, p: list[float]) -> list[float]:
            """Velocity of a point of a follower capsule body: v_O + ω × p (world)."""
            w = body_twists()[body]
            return [w[0] + w[4] * p[2] - w[5] * p[1], w[1] + w[5] * p[0] - w[3] * p[2],
                    w[2] + w[3] * p[1] - w[4] * p[0]]

        # Obstacles from the camera stream (tracked, extrapolated to t): one backend call,
        # each obstacle with its field's range (ρ₀, or ttc_influence_m for TTC obstacles).
        tracked = self.tracker.predict(t)
        if tracked:
            fields = inp.obstacle_fields or {}
            default_ttc = cfg.field_default == 'ttc'
            ttc_obs = [fields.get(o.id) == 'ttc' or (default_ttc and o.id not in fields)
                       for o in tracked]
            wide = any(ttc_obs)
            rng = self._ranges(ttc_obs, tracked, seg_a, seg_b, body_twists if wide else None)
            backend = self._obstacle_backend()
            near_fn = getattr(backend, 'near', None)
            pol = vol = None
            if near_fn is not None:
                res = near_fn(seg_a, seg_b, caps.radius, tracked, rng, velocities=wide)
                min_clear = min(min_clear, res.min_distance_m)
                n_near = len(res.distance)
                if n_near:
                    dl = res.distance.tolist()
                    obl = res.obs_index.tolist()
                    segl = res.seg_index.tolist()
                    nl = res.normal.tolist()
                    pl = res.point_robot.tolist()
                    if wide:
                        vol = res.point_obstacle_velocity.tolist()
            else:
                res = backend(seg_a, seg_b, caps.radius, tracked)
                d = np.asarray(res.distance, float)
                n_near = 0
                if d.size:
                    min_clear = min(min_clear, float(d.min()))
                    obs = np.asarray(res.obs_index)
                    near = np.flatnonzero(d <= rng[obs])
                    n_near = near.size
                if n_near:
                    # Few pairs survive the broad phase: the fields on Python floats.
                    dl = d[near].tolist()
                    obl = obs[near].tolist()
                    segl = np.asarray(res.seg_index)[near].tolist()
                    nl = np.asarray(res.normal, float)[near].tolist()
                    pl = np.asarray(res.point_robot, float)[near].tolist()
                    v_obs = getattr(res, 'point_obstacle_velocity', None) if wide else None
                    if v_obs is not None:
                        vol = np.asarray(v_obs, float)[near].tolist()
                    elif wide:
                        pol = np.asarray(res.point_obstacle, float)[near]
            if n_near:
                rho0, eta, fmax = cfg.rho0_m, cfg.eta_distance_m4ps2, cfg.repulsion_max_mps2
                for k in range(n_near):
                    j = obl[k]
                    n = nl[k]
                    if wide and ttc_obs[j]:
                        p = pl[k]
                        vr = point_vel(segl[k], p)
                        if vol is not None:
                            vo = vol[k]
                        else:
                            vo = tracked[j].point_velocity(pol[k]).tolist()
                        d_dot = (n[0] * (vr[0] - vo[0]) + n[1] * (vr[1] - vo[1])
                                 + n[2] * (vr[2] - vo[2]))
                        mag = ttc_field_scalar(dl[k], d_dot, cfg.ttc0_s, cfg.eta_ttc_m_s,
                                               fmax, cfg.ttc_guard_rho0_m, eta)
                    else:
                        mag = distance_field_scalar(dl[k], rho0, eta, fmax)
                    if mag > 0.0:
                        bodies.append(segl[k])
                        points.append(pl[k])
                        forces.append([mag * n[0], mag * n[1], mag * n[2]])
                        groups.append(tracked[j].id)

        # The leader arm and the self pairs: capsule-capsule in C++ (`_ArmScene`).
        if self._arm is not None:
            lq = None
            if (cfg.leader_avoidance and self._lcaps is not None
                    and inp.leader_q is not None):
                lq_in = np.asarray(inp.leader_q, dtype=float)
                if lq_in.shape == (self.leader.nq,) and math.isfinite(float(lq_in @ lq_in)):
                    lq = lq_in
            hits, clear = self._arm.update(q, lq, cfg.self_collision)
            min_clear = min(min_clear, clear)
            ltw = None
            for h in hits:
                n = h.normal
                if h.kind == _SELF:
                    mag = distance_field_scalar(h.distance, cfg.self_rho0_m, cfg.self_eta_m4ps2,
                                                cfg.repulsion_max_mps2)
                    if mag > 0.0:
                        f = [mag * n[0], mag * n[1], mag * n[2]]
                        bodies += [h.i, h.j]
                        points += [h.point_i, h.point_j]
                        forces += [f, [-f[0], -f[1], -f[2]]]
                        groups += [_SELF, _SELF]
                    continue
                if cfg.leader_field == 'ttc':
                    if ltw is None:
                        ltw = self._leader_twists(inp, lq)
                    vr = point_vel(h.i, h.point_i)
                    if ltw:
                        w, pb = ltw[h.j], h.point_j
                        vo = [w[0] + w[4] * pb[2] - w[5] * pb[1],
                              w[1] + w[5] * pb[0] - w[3] * pb[2],
                              w[2] + w[3] * pb[1] - w[4] * pb[0]]
                    else:
                        vo = [0.0, 0.0, 0.0]
                    d_dot = sum(n[k] * (vr[k] - vo[k]) for k in range(3))
                    mag = ttc_field_scalar(h.distance, d_dot, cfg.ttc0_s, cfg.eta_ttc_m_s,
                                           cfg.repulsion_max_mps2, cfg.ttc_guard_rho0_m,
                                           cfg.eta_distance_m4ps2)
                else:
                    mag = distance_field_scalar(h.distance, cfg.rho0_m, cfg.eta_distance_m4ps2,
                                                cfg.repulsion_max_mps2)
                if mag > 0.0:
                    bodies.append(h.i)
                    points.append(h.point_i)
                    forces.append([mag * n[0], mag * n[1], mag * n[2]])
                    groups.append(_LEADER)
        if not bodies:
            return None, min_clear
        wrench = [[f[0], f[1], f[2], p[1] * f[2] - p[2] * f[1], p[2] * f[0] - p[0] * f[2],
                   p[0] * f[1] - p[1] * f[0]] for p, f in zip(points, forces)]
        return _Pairs(np.array(bodies), np.array(wrench), groups), min_clear

    def _leader_twists(self, inp: ControllerInput, lq: np.ndarray) -> list:
        """Spatial twists of the leader's capsule bodies from leader_v ([] when unknown)."""
        lv = None if inp.leader_v is None else np.asarray(inp.leader_v, dtype=float)
        if lv is None or lv.shape != (self.leader.nq,) or not math.isfinite(float(lv @ lv)):
            return []
        lm, ld = self.leader.model, self.leader.data
        pin.computeJointJacobians(lm, ld, lq)
        return ((self._lcaps.support * lv) @ ld.J.T).tolist()

    # -- the step -------------------------------------------------------------------------------

    def step(self, inp: ControllerInput) -> ControllerOutput:
        """One control tick: torques and status (see module docstring)."""
        t_start = time.perf_counter()
        cfg = self.config
        t = float(inp.t_s)
        if not math.isfinite(t):
            raise ControllerInputError('t_s', inp.t_s, 'must be finite')
        nv = self._model.nv
        q = _finite_vec('q', inp.q, nv)
        v = _finite_vec('v', inp.v, nv)
        model, data = self._model, self._data

        # 1. model: M, h, J, J̇q̇ and the joint Jacobians from one computeAllTerms
        pin.computeAllTerms(model, data, q, v)
        T_ee = pin.updateFramePlacement(model, data, self._ee).homogeneous
        J = pin.getFrameJacobian(model, data, self._ee, LWA)
        dJdq = pin.getFrameJacobianTimeVariation(model, data, self._ee, LWA) @ v
        x = T_ee[:3, 3]
        R = T_ee[:3, :3]
        tw = J @ v
        twl = tw.tolist()
        xdot, omega = twl[:3], twl[3:]
        A_inv = _inv(J @ J.T + self._lam2I)
        det_j = _det(J)

        # 2. reference (ramped in, or held), errors
        des, sync, ramping = self._desired(inp, x, tw[:3], R)
        xl = x.tolist()
        dp, dv = des.position.tolist(), des.linear_velocity.tolist()
        e = [xl[0] - dp[0], xl[1] - dp[1], xl[2] - dp[2]]
        de = [xdot[0] - dv[0], xdot[1] - dv[1], xdot[2] - dv[2]]
        phi, dphi = orientation_terms(R, des.rotation, omega, des.angular_velocity.tolist(),
                                      cfg.rpy_singularity_damping)
        saturated = False

        # 3. repulsion pairs
        pairs = None
        min_clear = math.inf
        if cfg.avoidance != 'off':
            if inp.obstacles is not None:
                self.tracker.update(inp.obstacles)
            seg_a, seg_b = self._caps.axes(data)
            pairs, min_clear = self._pairs(inp, seg_a, seg_b, q, v)

        # 4. contacts: W (5.33), normals, γ, β (6.47, 6.93)
        normals = _NO_NORMALS
        P = None
        gamma = beta = W = None
        if pairs is not None:
            W, normals, P, gamma, beta, sat_c = self._contacts(pairs, t, J, A_inv, R, e, de,
                                                               phi, dphi)
            saturated |= sat_c
        else:
            self._pos_filter.reset()
            self._ori_filter.reset()

        # 5. U (6.91) with saturated feedback and τ (6.80, 6.97)
        e_fb, s1 = sat3(e, cfg.position_error_max_m)
        de_fb, s2 = sat3(de, cfg.velocity_error_max_mps)
        phi_fb, s3 = sat3(phi, cfg.orientation_error_max_rad)
        dphi_fb, s4 = sat3(dphi, cfg.angular_velocity_error_max_radps)
        kp, kd, kpo, kdo = cfg.kp_per_s2, cfg.kd_per_s, cfg.kpo_per_s2, cfg.kdo_per_s
        a_d = des.linear_acceleration.tolist()
        u_p = [a_d[i] - kp * e_fb[i] - kd * de_fb[i] for i in range(3)]
        pd = [kpo * phi_fb[i] + kdo * dphi_fb[i] for i in range(3)]
        if gamma is not None:
            u_p = [u_p[i] + gamma[i] for i in range(3)]
        if beta is not None:
            pd = [pd[i] + beta[i] for i in range(3)]
        u_p, s5 = sat3(u_p, cfg.linear_accel_max_mps2)
        u_o = orientation_command(R.tolist(), omega, des.angular_acceleration.tolist(), phi,
                                  dphi, pd)
        u_o, s6 = sat3(u_o, cfg.angular_accel_max_radps2)
        saturated |= s1 or s2 or s3 or s4 or s5 or s6
        U = np.array(u_p + u_o)
        if W is not None:
            U += W
        qdd = J.T @ (A_inv @ (U - dJdq))
        if cfg.joint_limit_avoidance:
            rho = cfg.joint_limit_rho0_rad
            ql = q.tolist()
            if any(qi - lo < rho or hi - qi < rho
                   for qi, lo, hi in zip(ql, self._q_lo_l, self._q_hi_l)):
                qdd = qdd + joint_limit_repulsion(
                    q, self._q_lo, self._q_hi, rho0_rad=rho, eta=cfg.joint_limit_eta_rad3ps2,
                    max_radps2=cfg.joint_limit_accel_max_radps2)
        tau = data.M @ qdd + data.nle + self._friction * v
        fallback = False
        if not math.isfinite(float(tau @ tau)):
            tau = np.where(np.isfinite(data.nle), data.nle, 0.0)
            fallback = True
        tl = tau.tolist()
        if any(abs(ti) > mi for ti, mi in zip(tl, self._tau_max_l)):
            tau = np.minimum(np.maximum(tau, -self._tau_max), self._tau_max)
            saturated = True

        # status
        sp = sync.position.tolist()
        es = [xl[0] - sp[0], xl[1] - sp[1], xl[2] - sp[2]]
        e_norm = math.sqrt(es[0] * es[0] + es[1] * es[1] + es[2] * es[2])
        e_sync = np.array(es)
        if P is None:
            ep_norm = e_norm
        else:
            ep = P @ e_sync
            ep_norm = math.sqrt(float(ep @ ep))
        status = ControllerStatus(
            desired_position=des.position, desired_rotation=des.rotation,
            position_error=e_sync, position_error_norm_m=e_norm,
            orientation_error_rad=rotation_angle(sync.rotation, R),
            projected_error_norm_m=ep_norm, min_clearance_m=min_clear,
            active_contacts=int(len(normals)), active_normals=normals, saturated=saturated,
            solve_time_s=time.perf_counter() - t_start, det_j=det_j, holding=self._holding,
            ramping=ramping, fallback=fallback)
        return ControllerOutput(tau, status)

    def _contacts(self, pairs: _Pairs, t: float, J: np.ndarray, A_inv: np.ndarray,
                  R: np.ndarray, e: list[float], de: list[float], phi: tuple, dphi: tuple
                  ) -> tuple:
        """Mapped force W, contact normals, projector P, γ and β of this tick.

        Each contact group (an obstacle id, the leader, self) gets its own mapped force
        W_g = J⁺ᵀ Σ_{k in g} J_pkᵀ F_k (5.33); its position part is the group's normal
        (n = W_p/|W_p| of 6.92 per group, so a corner gives two normals, 6.10).
        """
        cfg = self.config
        saturated = False
        keys = sorted(set(pairs.group))
        index = {g: i for i, g in enumerate(keys)}
        K = len(pairs.group)
        full = cfg.avoidance == 'full_body'
        G = (pairs.wrench @ self._data.J) * self._caps.support[pairs.body]  # (K, nv): J_pᵀ F
        if len(keys) > 1:
            onehot = np.zeros((len(keys), K))
            onehot[[index[g] for g in pairs.group], range(K)] = 1.0
            G = onehot @ G
        else:
            G = G.sum(axis=0, keepdims=True)
        Wg = G @ (A_inv @ J).T                                     # (groups, 6): J⁺ᵀ τ_g
        if not full:
            # End-effector mode: obstacles act on the position only (6.2). Dropping W_o
            # keeps the repulsion's work non-negative: F·(J_p J⁻¹ [W_p; 0]) = |W_p|^2.
            # For points rigid with the tool (wrist, camera) this is exactly W = [F; 0].
            Wg[:, 3:] = 0.0
        Wgl = Wg.tolist()
        W = [sum(col) for col in zip(*Wgl)]
        wp, s1 = sat3(W[:3], cfg.repulsion_max_mps2)
        wo, s2 = sat3(W[3:], cfg.repulsion_angular_max_radps2)
        saturated |= s1 or s2
        strength = [w[0] * w[0] + w[1] * w[1] + w[2] * w[2] for w in Wgl]
        fmin2 = cfg.contact_force_min_mps2 ** 2
        act = sorted((k for k in range(len(keys)) if strength[k] > fmin2),
                     key=lambda k: -strength[k])
        normals, P, gamma, beta = _NO_NORMALS, None, None, None
        if act:
            basis = constrained_basis_rows([Wgl[k][:3] for k in act],
                                           cfg.contact_merge_angle_rad)
            normals = np.array(basis)
            Pl = free_projector_rows(basis)
            P = np.array(Pl)
            dP, ddP = self._pos_filter.update_rows(t, Pl, (tuple(keys[k] for k in act),
                                                           len(basis)))
            if cfg.gamma_mode != 'off':
                g = gamma_rows(Pl, dP, ddP, e, de, cfg.kd_per_s, cfg.gamma_mode)
                gamma, s3 = sat3(g, cfg.gamma_max_mps2)
                saturated |= s3
        else:
            self._pos_filter.reset()
        if full and cfg.gamma_mode != 'off':
            # β (6.93): normals n_o = B⁻¹ Rᵀ W_o per group, in Φ-space; β = -γ(Φ_e, Φ̇_e)
            # because Φ_e = f(Rᵀ R_d) has the sign of x_d - x.
            Rl = R.tolist()
            Binv = rate_inverse_rows(phi[0], phi[1], cfg.rpy_singularity_damping)
            Fo = [matvec3(Binv, matvec3_t(Rl, w[3:])) for w in Wgl]
            o_strength = [f[0] * f[0] + f[1] * f[1] + f[2] * f[2] for f in Fo]
            o_act = sorted((k for k in range(len(keys)) if o_strength[k] > fmin2),
                           key=lambda k: -o_strength[k])
            if o_act:
                o_basis = constrained_basis_rows([Fo[k] for k in o_act],
                                                 cfg.contact_merge_angle_rad)
                Po = free_projector_rows(o_basis)
                dPo, ddPo = self._ori_filter.update_rows(
                    t, Po, (tuple(keys[k] for k in o_act), len(o_basis)))
                b = gamma_rows(Po, dPo, ddPo, list(phi), list(dphi), cfg.kdo_per_s,
                               cfg.gamma_mode)
                beta, s4 = sat3([-b[0], -b[1], -b[2]], cfg.gamma_max_mps2)
                saturated |= s4
            else:
                self._ori_filter.reset()
        return np.array(wp + wo), normals, P, gamma, beta, saturated

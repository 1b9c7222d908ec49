"""The follower controller: synchronization with full-body obstacle avoidance (thesis ch. 6).

One `FollowerController.step` per control tick (1 kHz):

1. model update at (q, q̇): M, h, J (LOCAL_WORLD_ALIGNED), J̇q̇, the spatial joint Jacobian
   and the capsule axes (one `computeAllTerms`);
2. desired tool state = leader tool state composed with the sync offset
   (`cell.core.sync_reference.compose_offset`), ramped in at start and after a stale
   reference resumes; a stale reference (None) holds the last desired pose;
3. repulsion: obstacles (tracked from the camera stream, `tracker`), the leader arm's
   capsules, non-adjacent self pairs; distance field (5.1) or time to collision (5.3-5.4);
   full body: W = J⁺ᵀ Σ J_pᵀ F_p (5.33, damped); end effector: W_p = Σ F (5.19);
4. contacts: one normal per obstacle group (its part of W_p), projector on the free
   directions (6.10), γ and β (6.47/6.54/6.93, `projection`);
5. U (6.91) with saturated feedback, τ = M (J⁺ (U - J̇q̇) + u_c) + h (6.80, 6.97),
   clipped at the effort limits.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import numpy as np
import pinocchio as pin

from cell.core.observation import ObstacleObservation
from cell.core.robot import RobotModel
from cell.core.sync_reference import compose_offset, ToolState
from follower_controller.core.config import ControllerConfig
from follower_controller.core.distance import (
    DistanceConfig, make_distance_backend, PosedObstacle)
from follower_controller.core.errors import ControllerConfigError, ControllerInputError
from follower_controller.core.projection import (
    constrained_basis_rows, free_projector_rows, gamma_rows, ProjectorFilter)
from follower_controller.core.repulsion import (
    cross_rows, distance_field_scalar, joint_limit_repulsion, segment_pair, ttc_field_scalar)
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
# Contact group keys besides obstacle ids (ids are >= 0).
_LEADER = -1
_SELF = -2

# A distance backend: (seg_a (S,3), seg_b (S,3), radius (S,), [PosedObstacle]) -> an
# object with distance, point_robot, point_obstacle, normal, seg_index, obs_index arrays and
# optionally point_obstacle_velocity (follower_controller.core.distance.PairDistances).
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
            leader and self pairs that passed the bounding-sphere test); inf if none [m].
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
    point: np.ndarray      # (K, 3) application point [m]
    force: np.ndarray      # (K, 3) [m/s^2]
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


def _bounding(a: np.ndarray, b: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return 0.5 * (a + b), 0.5 * np.sqrt(((b - a) ** 2).sum(axis=1)) + r


class FollowerController:
    """Synchronization-with-avoidance controller (thesis ch. 6, DESIGN.md section 3).

    Args:
        config: the settings.
        follower: the follower's RobotModel (its `data` is used for the model update).
        leader: the leader's RobotModel (for its capsules); None: the leader is no obstacle.
        sync_offset: 4x4 transform of the desired follower tool in the leader tool frame.
        distance_fn: obstacle distance function (see `DistanceFn`); default: the
            `distance_backend` of the config (`follower_controller.core.distance`), one
            instance per repulsion field with that field's broad-phase range.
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
        self._self_pairs_l = self._self_pairs.tolist()
        self._cap_radius_l = self._caps.radius.tolist()
        self._tau_max = follower.limits.effort * config.torque_limit_scale
        self._friction = np.asarray(config.friction_viscous_nm_s_per_rad, dtype=float)
        self._tau_max_l = self._tau_max.tolist()
        self._q_lo = follower.limits.lower
        self._q_hi = follower.limits.upper
        self._q_lo_l = self._q_lo.tolist()
        self._q_hi_l = self._q_hi.tolist()
        self._lam2I = (config.jacobian_damping ** 2) * np.eye(6)
        self._distance_fn = distance_fn
        self._distance_fns: dict[str, DistanceFn] = {}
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
        self._distance_fns = {}
        self._pos_filter.reset()
        self._ori_filter.reset()

    def _distance(self, kind: str) -> DistanceFn:
        """Distance function with the broad-phase range of a field kind (ρ₀ or TTC range)."""
        fn = self._distance_fns.get(kind)
        if fn is None:
            if self._distance_fn is not None:
                fn = self._distance_fn
            else:
                rng = self.config.ttc_influence_m if kind == 'ttc' else self.config.rho0_m
                fn = make_distance_backend(DistanceConfig(
                    distance_backend=self.config.distance_backend, rho_max_m=rng)).update
            self._distance_fns[kind] = fn
        return fn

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
               v: np.ndarray) -> tuple[_Pairs | None, float]:
        """All pairs with a nonzero repulsion, and the smallest clearance evaluated."""
        cfg = self.config
        caps = self._caps
        bodies, points, forces, groups = [], [], [], []
        min_clear = math.inf
        t = inp.t_s
        twists: list = []

        def point_vel(body: int, p: list[float]) -> list[float]:
            """Velocity of a point of a follower capsule body: v_O + ω × p (world)."""
            if not twists:   # spatial twists of the capsule bodies, computed once if needed
                twists.extend(((caps.support * v) @ self._data.J.T).tolist())
            w = twists[body]
            return [w[0] + w[4] * p[2] - w[5] * p[1], w[1] + w[5] * p[0] - w[3] * p[2],
                    w[2] + w[3] * p[1] - w[4] * p[0]]

        # Obstacles from the camera stream (tracked, extrapolated to t).
        tracked = self.tracker.predict(t)
        if tracked:
            fields = inp.obstacle_fields or {}
            default_ttc = cfg.field_default == 'ttc'
            ttc_obs = [fields.get(o.id) == 'ttc' or (default_ttc and o.id not in fields)
                       for o in tracked]
            wide = any(ttc_obs)
            sa, sb, sr = seg_a, seg_b, caps.radius
            posed = [PosedObstacle(o.id, o.shape, o.pose, o.linear_velocity,
                                   o.angular_velocity) for o in tracked]
            # One call per tick; its broad phase reaches ttc_influence_m only when a TTC
            # obstacle is present (a second backend instance keeps its own warm starts).
            res = self._distance('ttc' if wide else 'distance')(sa, sb, sr, posed)
            d = np.asarray(res.distance, float)
            if d.size:
                min_clear = min(min_clear, float(d.min()))
                obs = np.asarray(res.obs_index)
                if wide:
                    pair_ttc = np.array(ttc_obs)[obs]
                    near = np.flatnonzero(d <= np.where(pair_ttc, cfg.ttc_influence_m,
                                                        cfg.rho0_m))
                else:
                    near = np.flatnonzero(d <= cfg.rho0_m)
                if near.size:
                    # Few pairs survive the broad phase: the fields on Python floats.
                    dl = d[near].tolist()
                    obl = obs[near].tolist()
                    segl = np.asarray(res.seg_index)[near].tolist()
                    nl = np.asarray(res.normal, float)[near].tolist()
                    pl = np.asarray(res.point_robot, float)[near].tolist()
                    v_obs = getattr(res, 'point_obstacle_velocity', None) if wide else None
                    vol = np.asarray(v_obs, float)[near].tolist() if v_obs is not None else None
                    rho0, eta, fmax = cfg.rho0_m, cfg.eta_distance_m4ps2, cfg.repulsion_max_mps2
                    for k in range(near.size):
                        j = obl[k]
                        n = nl[k]
                        if wide and ttc_obs[j]:
                            p = pl[k]
                            vr = point_vel(segl[k], p)
                            if vol is not None:
                                vo = vol[k]
                            else:
                                po = np.asarray(res.point_obstacle, float)[near[k]]
                                vo = tracked[j].point_velocity(po).tolist()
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

        # The leader arm and the self pairs: capsule-capsule, closed form on floats for
        # the pairs that pass a bounding-sphere broad phase.
        fc, fr = _bounding(seg_a, seg_b, caps.radius)
        fa_l, fb_l = seg_a.tolist(), seg_b.tolist()
        rad = self._cap_radius_l
        if (cfg.leader_avoidance and self._lcaps is not None and inp.leader_q is not None
                and cfg.avoidance != 'off'):
            lq = np.asarray(inp.leader_q, dtype=float)
            if lq.shape == (self.leader.nq,) and math.isfinite(float(lq @ lq)):
                lm, ld = self.leader.model, self.leader.data
                lv = None if inp.leader_v is None else np.asarray(inp.leader_v, dtype=float)
                ttc = cfg.leader_field == 'ttc'
                lv_ok = (ttc and lv is not None and lv.shape == (self.leader.nq,)
                         and math.isfinite(float(lv @ lv)))
                if lv_ok:
                    pin.computeJointJacobians(lm, ld, lq)
                else:
                    pin.forwardKinematics(lm, ld, lq)
                la, lb = self._lcaps.axes(ld)
                lc, lr = _bounding(la, lb, self._lcaps.radius)
                fcs, frs, fidx = fc, fr, list(range(caps.count))
                diff = fcs[:, None, :] - lc[None, :, :]
                gap = np.sqrt((diff * diff).sum(axis=2)) - frs[:, None] - lr[None, :]
                influence = cfg.ttc_influence_m if ttc else cfg.rho0_m
                i_f, i_l = np.nonzero(gap <= influence)
                if i_f.size:
                    la_l, lb_l = la.tolist(), lb.tolist()
                    lrad = self._lcaps.radius.tolist()
                    ltw = ((self._lcaps.support * lv) @ ld.J.T).tolist() if lv_ok else None
                    for i, j in zip(i_f.tolist(), i_l.tolist()):
                        fi = fidx[i]
                        dist, pa, pb, n = segment_pair(fa_l[fi], fb_l[fi], la_l[j], lb_l[j])
                        d = dist - rad[fi] - lrad[j]
                        min_clear = min(min_clear, d)
                        if ttc:
                            vr = point_vel(fi, pa)
                            if ltw is not None:
                                w = ltw[j]
                                vo = [w[0] + w[4] * pb[2] - w[5] * pb[1],
                                      w[1] + w[5] * pb[0] - w[3] * pb[2],
                                      w[2] + w[3] * pb[1] - w[4] * pb[0]]
                            else:
                                vo = [0.0, 0.0, 0.0]
                            d_dot = sum(n[k] * (vr[k] - vo[k]) for k in range(3))
                            mag = ttc_field_scalar(d, d_dot, cfg.ttc0_s, cfg.eta_ttc_m_s,
                                                   cfg.repulsion_max_mps2,
                                                   cfg.ttc_guard_rho0_m,
                                                   cfg.eta_distance_m4ps2)
                        else:
                            mag = distance_field_scalar(d, cfg.rho0_m, cfg.eta_distance_m4ps2,
                                                        cfg.repulsion_max_mps2)
                        if mag > 0.0:
                            bodies.append(fi)
                            points.append(pa)
                            forces.append([mag * n[0], mag * n[1], mag * n[2]])
                            groups.append(_LEADER)
        if cfg.self_collision and len(self._self_pairs):
            sp = self._self_pairs
            diff = fc[sp[:, 0]] - fc[sp[:, 1]]
            gap = np.sqrt((diff * diff).sum(axis=1)) - fr[sp[:, 0]] - fr[sp[:, 1]]
            for k in np.flatnonzero(gap <= cfg.self_rho0_m).tolist():
                i, j = self._self_pairs_l[k]
                dist, pa, pb, n = segment_pair(fa_l[i], fb_l[i], fa_l[j], fb_l[j])
                d = dist - rad[i] - rad[j]
                min_clear = min(min_clear, d)
                mag = distance_field_scalar(d, cfg.self_rho0_m, cfg.self_eta_m4ps2,
                                            cfg.repulsion_max_mps2)
                if mag > 0.0:
                    f = [mag * n[0], mag * n[1], mag * n[2]]
                    bodies += [i, j]
                    points += [pa, pb]
                    forces += [f, [-f[0], -f[1], -f[2]]]
                    groups += [_SELF, _SELF]
        if not bodies:
            return None, min_clear
        return _Pairs(np.array(bodies), np.array(points), np.array(forces), groups), min_clear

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
            pairs, min_clear = self._pairs(inp, seg_a, seg_b, v)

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
        onehot = np.zeros((len(keys), K))
        onehot[[index[g] for g in pairs.group], range(K)] = 1.0
        full = cfg.avoidance == 'full_body'
        wr = np.concatenate((pairs.force, cross_rows(pairs.point, pairs.force)), axis=1)
        G = (wr @ self._data.J) * self._caps.support[pairs.body]   # (K, nv): J_pᵀ F
        Wg = (onehot @ G) @ (A_inv @ J).T                          # (groups, 6): J⁺ᵀ τ_g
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

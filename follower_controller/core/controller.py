"""The follower controller: synchronization with full-body obstacle avoidance (thesis ch. 6).

One `FollowerController.step` per control tick (1 kHz):

1. model update at (q, q̇): M, h, J (LOCAL_WORLD_ALIGNED), J̇q̇, the spatial joint Jacobian
   (one `computeAllTerms`, in C++: `cell.core._pin_dynamics.Arm.task_model`); the capsule
   axes (forward kinematics in one kernel);
2. desired tool state = leader tool state composed with the sync offset
   (`cell.core.sync_reference.compose_offset`), ramped in at start and after a stale
   reference resumes; a stale reference (None) holds the last desired pose;
3. repulsion: obstacles (tracked from the camera stream, `tracker`; one `near` call of the
   distance backend, each obstacle with its field's range), the leader arm's capsules and
   the non-adjacent self pairs (closed-form capsule-capsule pairs in one kernel, `_ArmScene`);
   distance field (5.1) or time to collision (5.3-5.4);
   full body: W = J⁺ᵀ Σ J_pᵀ F_p (5.33, damped); end effector: W_p = Σ F (5.19);
4. contacts: one normal per obstacle group (its part of W_p), projector on the free
   directions (6.10), γ and β (6.47/6.54/6.93, `fast_kernels.contacts`);
5. U (6.91) with saturated feedback, τ = M (J⁺ (U - J̇q̇) + u_c) + h (6.80, 6.97),
   clipped at the effort limits.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import numpy as np
import pinocchio as pin

from cell.core.obstacles import bounding_sphere
from cell.core.observation import ObstacleObservation
from cell.core.robot import NativeTwin, RobotModel
from cell.core.sync_reference import compose_offset_rows, tool_state_from_rows, ToolState
from follower_controller.core.config import ControllerConfig
from follower_controller.core.distance import (
    _near_empty, _near_packed, capsule_placement, DistanceConfig, make_distance_backend,
    NEAR_COLS, NEAR_D, NEAR_P_OBSTACLE, NEAR_P_ROBOT, NearPairs)
from follower_controller.core.errors import ControllerConfigError, ControllerInputError
from follower_controller.core.joint_limits import safety_parameters, SP_PERIOD
from follower_controller.core.fast_kernels import (
    any_leader_hit, capsule_axes, capsule_pairs, CHAIN_SIZE, chain_rows, CO_NB, CO_SAT,
    contact_parameters,
    CONTACT_OUT_SIZE, field_parameters, FILTER_SIZE, GROUP_LEADER, GROUP_SELF, law_parameters,
    leader_capsule_pairs, OUT_FLAGS, OUT_SIZE, PAIR_LEADER, PAIR_OUT_SIZE, PAIR_SELF,
    range_parameters, step_forces, step_geometry, task_terms, torque, TASK_SIZE, TS_DET,
    ttc_ranges)
from follower_controller.core.ramp_in import apply_ramp_rows, make_ramp, RampOffset
from follower_controller.core.tracker import ObstacleTracker, TrackStack, TrackerConfig

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_NO_NORMALS = np.zeros((0, 3))
_NO_NEAR_ROWS = np.zeros((0, NEAR_COLS))  # no obstacle pair near (closest_lines)
_NO_EXTRA = np.zeros(12)   # W, γ, β of a tick without contact
_EYE3 = np.eye(3)
_NO_TWISTS = np.zeros((0, 6))
_NO_GUARD_ROWS = np.zeros((0, 7))   # the clearance guard's rows of a tick without pairs
_NO_INDEX = np.zeros((0, 2), dtype=np.int64)
_NO_Q = np.zeros(0)   # leader_q of a tick without the leader (not read)
# Contact group keys besides obstacle ids (ids are >= 0).
_LEADER = GROUP_LEADER
_SELF = GROUP_SELF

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
        avoid_scale: the scale of the avoidance part of q̈ within the robot's limits
            (`joint_limits`): 1 unless even avoidance alone exceeds them (then the sync
            part is dropped and the arm brakes toward rest as far as needed) [-].
        sync_scale: the scale of the synchronization part of q̈ (1: the thesis law as is;
            below 1: the follower slows along its path; 0 when avoid_scale < 1) [-].
        limit_code: the binding limit (`joint_limits.limit_code`: kind * 8 + joint,
            `describe_limit` names it), -1 when none binds.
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
    avoid_scale: float = 1.0
    sync_scale: float = 1.0
    limit_code: int = -1


class ControllerOutput(NamedTuple):
    """Joint torques (6,) [N m] and the status of the tick."""

    tau: np.ndarray
    status: ControllerStatus


class _PairBuffer:
    """Room for the repulsion pairs of a tick (grown on demand).

    The force kernels write a row per pair with a nonzero force: body (follower capsule),
    points (application point p, world [m]), forces (F at p [m/s^2]), group (contact
    group: obstacle id, _LEADER or _SELF); `fast_kernels.guard_rows` a row per pair within
    range into guard (the clearance guard's a, b).
    """

    def __init__(self) -> None:
        self.body = np.zeros(0, dtype=np.int64)
        self.points = np.zeros((0, 3))
        self.forces = np.zeros((0, 3))
        self.group = np.zeros(0, dtype=np.int64)
        self.guard = np.zeros((0, 7))

    def fit(self, n: int) -> None:
        """At least n rows (the first rows are kept)."""
        if self.body.shape[0] < n:
            m = max(n, 2 * self.body.shape[0], 16)
            old = self.body.shape[0]
            for name, shape, dtype in (('body', (m,), np.int64), ('points', (m, 3), float),
                                       ('forces', (m, 3), float), ('group', (m,), np.int64),
                                       ('guard', (m, 7), float)):
                arr = np.zeros(shape, dtype=dtype)
                arr[:old] = getattr(self, name)
                setattr(self, name, arr)


class _ObstacleFields(NamedTuple):
    """Per tracked obstacle (track order): its field and, with TTC, the speed bounds."""

    ttc_list: list[bool]         # the obstacle has the TTC field
    ttc: np.ndarray              # the same (N,) as 0/1 for the kernels
    wide: bool                   # any TTC obstacle
    speeds: np.ndarray           # `_obstacle_speeds` (all -1 without TTC obstacles)
    group: np.ndarray            # (N,) the contact group: the obstacle id


_F64 = np.dtype(np.float64)  # the dtype object float64 arrays carry (identity test)
_new_tuple = tuple.__new__


def _all_finite(x: np.ndarray) -> bool:
    """All entries of a float vector finite (a sum of Python floats: cheaper than numpy)."""
    return math.isfinite(sum(x.tolist()))


def _finite_vec(name: str, x: Any, n: int) -> np.ndarray:
    if type(x) is not np.ndarray or x.dtype is not _F64:
        x = np.asarray(x, dtype=float) if x is not None else np.zeros(0)
    if x.shape != (n,) or not _all_finite(x):
        raise ControllerInputError(name, x, f'must be {n} finite numbers')
    return x


class _Capsules:
    """Fast capsule axes of a RobotModel: forward kinematics of its chain in one kernel.

    `fast_kernels.capsule_axes` (Pinocchio's formulas, the same placements to round-off);
    a chain that kernel does not support (not all revolute) reads Pinocchio's ``data.oMi``.
    """

    def __init__(self, robot: RobotModel) -> None:
        model = robot.model
        data = model.createData()
        q0 = pin.neutral(model)
        pin.forwardKinematics(model, data, q0)
        seg = robot.segments(q0)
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
        # capsules that meet obstacles and the other arm: all but the `self_only` ones (a
        # fixed base's, for the arm's self pairs), which come last in the capsule file
        self_only = [bool(getattr(c, 'self_only', False)) for c in robot.capsules]
        self.n_env = self_only.index(True) if True in self_only else len(self_only)
        if any(not x for x in self_only[self.n_env:]):
            raise ControllerConfigError(
                'capsules', [c.name for c in robot.capsules], 'the self_only capsules must '
                'come after all the others (the obstacle and leader pairs leave them out)')
        self.model = model
        self._data = data   # for the Pinocchio fallback of `axes_at`
        self.chain = chain_rows(model)
        # the chain for `step_geometry` (empty, and not read, if `chain_rows` is None)
        self.kernel_chain = self.chain if self.chain is not None else np.zeros((0, CHAIN_SIZE))
        self.local = np.column_stack((np.asarray(jids, dtype=float), pab[:, :3, 0],
                                      pab[:, :3, 1]))

    def axes(self, data: pin.Data,
             q: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Capsule endpoints a, b (n, 3) in the world from data.oMi (after FK at q).

        With q (the configuration of that FK), computed from q in one kernel instead.
        """
        if q is None or self.chain is None:
            return self._axes_pin(data)
        a = np.empty((self.count, 3))
        b = np.empty((self.count, 3))
        capsule_axes(q, self.chain, self.local, a, b)
        return a, b

    def axes_at(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Capsule endpoints a, b (n, 3) in the world at q (no model update needed)."""
        if self.chain is None:
            pin.forwardKinematics(self.model, self._data, q)
        return self.axes(self._data, q)

    def _axes_pin(self, data: pin.Data) -> tuple[np.ndarray, np.ndarray]:
        """Capsule endpoints from data.oMi."""
        L = data.oMi.tolist()
        H = np.array([L[j].homogeneous for j in self.joint])
        ab = H @ self.pab
        return ab[:, :3, 0], ab[:, :3, 1]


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
    """The follower's capsules against the leader's and against themselves, closed form.

    Every follower-leader pair and the follower's self pairs, evaluated in one kernel
    (`fast_kernels.capsule_pairs`): the closest points of the two capsule axes (segment-
    segment closed form), clearance |c_i - c_j| - r_i - r_j, normal from j to i, witness
    points on the axes. The leader's axes come from its forward kinematics
    (`_Capsules.axes_at`). This replaced a ``pin.computeDistances`` over ``coal.Capsule``
    pairs (kept as the oracle of `test/test_fast_kernels.py`): same clearances, points and
    normals to ~1e-9 (coal's capsule-capsule routine against this closed form; for
    parallel axes the closest points are not unique and either choice is valid; where
    two axes cross, coal's normal is arbitrary, this one is their common perpendicular).
    """

    def __init__(self, follower: RobotModel, caps: _Capsules, leader: RobotModel | None,
                 lcaps: _Capsules | None, self_pairs: np.ndarray, leader_range_m: float,
                 self_range_m: float) -> None:
        if leader is None:
            lcaps = None
        self.caps, self.lcaps = caps, lcaps
        pairs = []  # (kind, i, j, range)
        if lcaps is not None:
            for i in range(caps.n_env):   # (no self_only capsule meets the other arm)
                for j in range(lcaps.n_env):
                    pairs.append((PAIR_LEADER, i, j, leader_range_m))
        for i, j in np.asarray(self_pairs, dtype=int).reshape(-1, 2).tolist():
            pairs.append((PAIR_SELF, i, j, self_range_m))
        self.pairs = pairs
        self._kinds = np.array([p[0] for p in pairs], dtype=int)
        self._all = np.array([p[:3] for p in pairs], dtype=np.int64).reshape(-1, 3)
        self._all_rho = np.array([p[3] for p in pairs], dtype=float)
        self._out = np.empty((len(pairs), PAIR_OUT_SIZE))
        self._no_leader = np.zeros((0, 3))
        self._lr = lcaps.radius if lcaps is not None else np.zeros(0)
        n_lead = lcaps.count if lcaps is not None else 0
        self._la, self._lb = np.empty((n_lead, 3)), np.empty((n_lead, 3))  # leader axes
        self._mode: tuple[bool, bool] | None = None
        self._act = self._all[:0]
        self._rho = np.zeros(0)
        self._hit_info: list = []
        self._inputs: tuple = ()   # `pair_inputs` of the mode

    def _activate(self, leader_on: bool, self_on: bool) -> None:
        mode = (leader_on, self_on)
        if mode == self._mode:
            return
        on = ((self._kinds == PAIR_LEADER) & leader_on) | ((self._kinds == PAIR_SELF) & self_on)
        idx = np.flatnonzero(on)
        self._act = np.ascontiguousarray(self._all[idx])
        self._rho = np.ascontiguousarray(self._all_rho[idx])
        self._hit_info = [(_LEADER if k == PAIR_LEADER else _SELF, i, j)
                          for k, i, j in self._act.tolist()]
        self._mode = mode
        lcaps = self.lcaps if self.lcaps is not None else self.caps  # not read without it
        la, lb = (self._la, self._lb) if leader_on else (self._no_leader, self._no_leader)
        self._inputs = (leader_on, lcaps.kernel_chain, lcaps.local, la, lb, self.caps.radius,
                        self._lr, self._act, self._rho, self._out)

    @property
    def active(self) -> np.ndarray:
        """The active pairs (P, 3): kind (PAIR_SELF / PAIR_LEADER), i, j (`hit_rows`)."""
        return self._act

    def pair_inputs(self, leader_q: np.ndarray | None, self_on: bool) -> tuple:
        """Activate the pairs of a tick; the pairs kernels' inputs besides the axes.

        (leader axes by the kernel, leader chain, leader capsules (`_Capsules.local`),
        leader axes la, lb, follower radii, leader radii, `active`, their ranges, the hit
        row buffer), in the order of `fast_kernels.step_geometry`. With the leader's chain
        supported the kernel computes its axes at leader_q into la, lb
        (`leader_capsule_pairs`); else they are its axes (`_Capsules.axes_at`), or empty
        without the leader.
        """
        lcaps = self.lcaps
        leader_on = leader_q is not None and lcaps is not None
        self._activate(leader_on, self_on)
        if leader_on and lcaps.chain is None:  # type: ignore[union-attr]
            la, lb = lcaps.axes_at(leader_q)  # type: ignore[union-attr]
            return (False,) + self._inputs[1:3] + (la, lb) + self._inputs[5:]
        return self._inputs

    def hit_rows(self, q: np.ndarray, leader_q: np.ndarray | None, self_on: bool,
                 axes: tuple[np.ndarray, np.ndarray] | None = None
                 ) -> tuple[np.ndarray, float]:
        """Hit rows of the pairs within range and the smallest clearance of the active pairs.

        The `capsule_pairs` rows (H, PAIR_OUT_SIZE) (their first column indexes `active`);
        the clearance in [m]. axes: the follower's capsule axes at q (`_Capsules.axes`) if
        already computed. (The controller's step computes the same in `step_geometry`.)
        The rows are a view of a buffer that the next call overwrites.
        """
        inputs = self.pair_inputs(leader_q, self_on)
        leader_fk, lchain, llocal, la, lb, fr, lr, act, rho, out = inputs
        if not self._hit_info:
            return out[:0], math.inf
        seg_a, seg_b = self.caps.axes_at(q) if axes is None else axes
        if leader_fk:
            # the leader's axes at leader_q and the pairs in one kernel
            nh, min_d = leader_capsule_pairs(leader_q, lchain, llocal, la, lb, seg_a, seg_b,
                                             fr, lr, act, rho, out)
        else:
            nh, min_d = capsule_pairs(seg_a, seg_b, la, lb, fr, lr, act, rho, out)
        return out[:int(nh)], min_d

    def update(self, q: np.ndarray, leader_q: np.ndarray | None, self_on: bool,
               axes: tuple[np.ndarray, np.ndarray] | None = None
               ) -> tuple[list[_ArmHit], float]:
        """Pairs within range (`_ArmHit`s) and the smallest clearance of the active pairs [m].

        axes: the follower's capsule axes at q (`_Capsules.axes`) if already computed.
        """
        rows, min_d = self.hit_rows(q, leader_q, self_on, axes)
        info = self._hit_info
        hits = []
        for row in rows.tolist():
            kind, i, j = info[int(row[0])]
            hits.append(_ArmHit(kind, i, j, row[1], row[2:5], row[5:8], row[8:11]))
        return hits, min_d


class FollowerController:
    """Synchronization-with-avoidance controller (thesis ch. 6, DESIGN.md section 3).

    Args:
        config: the settings.
        follower: the follower's RobotModel. The model update of a step runs on a C++ twin
            of its model (`cell.core.robot.NativeTwin`, rebuilt after an `add_payload`) with its
            own Data; the follower's `data` is only written by the reference path (and
            bound to the coal backend, whose compiled path does not read it).
        leader: the leader's RobotModel (for its capsules); None: the leader is no obstacle.
        sync_offset: 4x4 transform of the desired follower tool in the leader tool frame.
        distance_fn: obstacle distance function (see `DistanceFn`); default: the
            `distance_backend` of the config (`follower_controller.core.distance`), one
            instance whose `near` gives each obstacle its field's range (ρ₀, or
            ttc_influence_m for a TTC obstacle).
        _reference: the model update by the four Pinocchio calls from Python on the
            follower's `data` (`_reference_task_model`: the oracle of the tests and
            benchmarks). Also taken when `fast_kernels.chain_rows` does not support the
            capsule chain: the capsule axes are then read from that `data` (`data.oMi`).
    """

    def __init__(self, config: ControllerConfig, follower: RobotModel,
                 leader: RobotModel | None, sync_offset: np.ndarray, *,
                 distance_fn: DistanceFn | None = None, _reference: bool = False) -> None:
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
        # The C++ model update (None: the reference path).
        native = not _reference and self._caps.chain is not None
        self._native = NativeTwin(follower) if native else None
        self._self_pairs = np.asarray(follower.self_pairs, dtype=int).reshape(-1, 2)
        self._tau_max = follower.limits.effort * config.torque_limit_scale
        self._friction = np.asarray(config.friction_viscous_nm_s_per_rad, dtype=float)
        self._q_lo = follower.limits.lower
        self._q_hi = follower.limits.upper
        self._lam2 = float(config.dls_damping)  # k of (J Jᵀ + k I), thesis ch. 7
        # kernel buffers and packed constants (`fast_kernels`)
        self._task = np.zeros(TASK_SIZE)
        self._A_inv = np.zeros((6, 6))
        self._prm = law_parameters(config)
        self._lim = np.array([self._q_lo, self._q_hi,
                              np.broadcast_to(self._friction, self._q_lo.shape),
                              self._tau_max, config.joint_accel_max_radps2,
                              follower.limits.velocity * config.joint_speed_fraction],
                             dtype=float)
        self._sp = safety_parameters(config)
        # capsules the camera's obstacles push: all, or (end_effector) the tool body's
        last = self._model.njoints - 1
        self._seen = np.array([1 if (config.avoidance != 'end_effector' or j == last) else 0
                               for j in self._caps.joint], dtype=np.int64)
        self._distance_fn = distance_fn
        self._backend: Any = None
        self._obs_cache: tuple | None = None   # per camera frame, see `_obstacle_fields`
        self._reach_cache: dict[int, tuple[Any, float]] = {}
        lead = leader if (leader is not None and config.leader_avoidance) else None
        self_pairs = self._self_pairs if config.self_collision else np.zeros((0, 2), int)
        self._arm = _ArmScene(
            follower, self._caps, lead, self._lcaps if lead is not None else None,
            self_pairs, config.ttc_influence_m if config.leader_field == 'ttc'
            else config.rho0_m, config.self_rho0_m)
        self.tracker = ObstacleTracker(TrackerConfig(
            velocity_tau_s=config.tracker_velocity_tau_s, timeout_s=config.tracker_timeout_s,
            max_extrapolation_s=config.tracker_max_extrapolation_s,
            max_speed_mps=config.tracker_max_speed_mps))
        self._cprm = contact_parameters(config)
        self._fprm = field_parameters(config)
        self._rprm = range_parameters(config)
        self._contact_out = np.empty(CONTACT_OUT_SIZE)
        # buffers of a tick: capsule axes, body twists; per track: pose, age, range
        self._seg = (np.empty((self._caps.count, 3)), np.empty((self._caps.count, 3)))
        self._lookahead = None
        self._detour_rows: np.ndarray | None = None
        if config.lookahead and config.avoidance != 'off' and self._caps.chain is not None:
            from follower_controller.core.lookahead import Lookahead, LookaheadConfig
            self._lookahead = Lookahead(LookaheadConfig(enter_m=config.lookahead_enter_m),
                                        follower, self._caps,
                                        np.asarray(config.joint_accel_max_radps2, float))
        self._twists = np.empty((self._caps.count, 6))
        self._poses = np.empty((0, 4, 4))
        self._age = np.empty(0)
        self._rng = np.empty(0)
        self._pair_buf = _PairBuffer()
        self._pair_room = 0   # pairs the buffer and the filter keys have room for
        self._pos_filter = _FilterState()   # the ProjectorFilters of P and of P_o
        self._ori_filter = _FilterState()
        self.reset()

    # -- state ----------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the reference history, ramps, holds, obstacle tracks and filters."""
        self._t_prev: float | None = None
        self._started = False
        self._holding = False
        self._hold: ToolState | None = None
        self._last_desired: ToolState | None = None
        self._ramp: RampOffset | None = None
        self.tracker.reset()
        if self._backend is not None and self._backend is not self._distance_fn:
            self._backend.reset()  # its warm starts; the backend and its binding stay
        self._pos_filter.reset()
        self._ori_filter.reset()
        self._last_near: np.ndarray = _NO_NEAR_ROWS

    def closest_lines(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(robot axis point, obstacle point) [m] of the last step's obstacle pairs within ρ₀.

        The witness points the repulsion of that step used (for the closest-point markers):
        no second distance computation.
        """
        rows = self._last_near
        keep = rows[:, NEAR_D] <= self.config.rho0_m
        return list(zip(rows[keep, NEAR_P_ROBOT:NEAR_P_ROBOT + 3].copy(),
                        rows[keep, NEAR_P_OBSTACLE:NEAR_P_OBSTACLE + 3].copy()))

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
                    n = caps.n_env   # the capsules that meet obstacles
                    placed = [capsule_placement(caps.pab[k, :3, 0], caps.pab[k, :3, 1])
                              for k in range(n)]
                    backend.bind_robot(self._model, self._data, caps.joint[:n],
                                       [p for p, _ in placed], caps.radius[:n],
                                       np.array([length for _, length in placed]))
                self._backend = backend
        return self._backend

    def _ranges(self, ttc_obs: list[bool], tracked: Sequence[Any], seg_a: np.ndarray,
                seg_b: np.ndarray, body_twists: Callable[[], Any],
                speeds: np.ndarray | None = None) -> np.ndarray:
        """Influence distance per tracked obstacle [m]: ρ₀, or the TTC field's reach.

        The TTC field (5.3-5.4) is zero unless d ≤ T₀ (-ḋ) or d ≤ ttc_guard_rho0_m, and
        -ḋ ≤ (fastest robot axis point) + (fastest obstacle surface point), so a TTC
        obstacle's range is min(ttc_influence_m, max(guard, T₀ (v_robot + v_obstacle))):
        the pairs beyond it would get no force. The robot bound is the largest speed of the
        capsule end points (speed is convex along a segment); the obstacle's is
        |v| + |ω| R with R its bounding radius about its origin (`_obstacle_speeds`, which
        the caller may pass as ``speeds``: they only change with a camera frame). The step
        computes the same in `fast_kernels.step_geometry`.
        """
        cfg = self.config
        if speeds is None:
            speeds = self._obstacle_speeds(
                ttc_obs, [o.shape for o in tracked], [o.linear_velocity for o in tracked],
                [o.angular_velocity for o in tracked])
        out = np.empty(speeds.shape[0])
        ttc_ranges(np.asarray(body_twists(), dtype=float), seg_a, seg_b, speeds, cfg.rho0_m,
                   cfg.ttc_influence_m, cfg.ttc_guard_rho0_m, cfg.ttc0_s, out)
        return out

    def _obstacle_speeds(self, ttc_obs: list[bool], shapes: Sequence[Any],
                         linear: Sequence[Any], angular: Sequence[Any]) -> np.ndarray:
        """|v| + |ω| R per TTC obstacle (R: `_reach`), -1 for a distance-field obstacle.

        linear, angular: each obstacle's velocities (3 numbers each, or None: zero).
        """
        out = []
        for ttc, shape, lin, ang in zip(ttc_obs, shapes, linear, angular):
            if not ttc:
                out.append(-1.0)
                continue
            v_o = 0.0 if lin is None else math.sqrt(lin[0] * lin[0] + lin[1] * lin[1]
                                                    + lin[2] * lin[2])
            w_o = 0.0 if ang is None else math.sqrt(ang[0] * ang[0] + ang[1] * ang[1]
                                                    + ang[2] * ang[2])
            if w_o > 0.0:
                v_o += w_o * self._reach(shape)
            out.append(v_o)
        return np.array(out, dtype=float)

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

    def _reference(self, leader: ToolState | None) -> np.ndarray | None:
        """Sync reference rows (leader composed with the offset) of a usable leader state.

        Usable: (3,) vectors and a 3x3 rotation (Σ |RᵀR - I| < 1e-6), all finite; else None.
        """
        if leader is None:
            return None
        try:
            rows, err = compose_offset_rows(leader, self.sync_offset)
        except (TypeError, ValueError, AttributeError):
            return None
        return rows if err < 1e-6 else None

    def _desired(self, inp: ControllerInput, T_ee: np.ndarray, J: np.ndarray,
                 v: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """(desired tool rows tracked, sync reference rows for the status, ramping).

        Rows: the packed (8, 3) tool state of `cell.core.sync_reference`.
        """
        cfg = self.config
        ref = self._reference(inp.leader_tool)
        if ref is not None:
            if not self._started or self._holding:
                last = self._last_desired
                if last is None:
                    start = (T_ee[:3, 3], J[:3] @ v, T_ee[:3, :3])
                else:
                    start = (last[0], last[4], last[1:4])
                self._ramp = make_ramp(inp.t_s, start[0], start[1], start[2],
                                       tool_state_from_rows(ref),
                                       min_duration_s=cfg.ramp_time_s,
                                       accel_max_mps2=cfg.ramp_accel_max_mps2,
                                       angular_accel_max_radps2=cfg.ramp_angular_accel_max_radps2)
                self._started = True
                self._holding = False
                self._hold = None
            ramping = False
            des = ref
            if self._ramp is not None:
                des, ramping = apply_ramp_rows(ref, self._ramp, inp.t_s)
                if not ramping:
                    self._ramp = None
            self._last_desired = des
            return des, ref, ramping
        if not self._holding:
            last = self._last_desired
            hold = np.zeros((8, 3))  # at rest: zero twist and acceleration
            if last is None:
                hold[0], hold[1:4] = T_ee[:3, 3], T_ee[:3, :3]
            else:
                hold[0], hold[1:4] = last[0], last[1:4]
            self._hold = hold
            self._holding = True
            self._ramp = None
            self._last_desired = hold
        return self._hold, self._hold, False

    # -- repulsion ------------------------------------------------------------------------------

    def _leader_q(self, inp: ControllerInput) -> np.ndarray | None:
        """The leader's joint positions if its capsules are obstacles and they are usable."""
        lq = inp.leader_q
        if lq is None or not self.config.leader_avoidance or self._lcaps is None:
            return None
        if type(lq) is not np.ndarray or lq.dtype is not _F64:
            lq = np.asarray(lq, dtype=float)
        return lq if lq.shape == (self.leader.nq,) and _all_finite(lq) else None

    def _obstacle_fields(self, tracks: TrackStack,
                         fields: Mapping[int, str]) -> _ObstacleFields:
        """The field of each track and the TTC obstacles' speed bounds (cached).

        They change only with a camera frame (or a forgotten track: `ObstacleTracker.version`)
        or other obstacle_fields; a frame of the same obstacles only updates the speeds.
        """
        tracker = self.tracker
        oc = self._obs_cache
        if (oc is None or oc[0] is not tracker or oc[1] != tracker.version
                or (oc[2] is not fields and oc[2] != fields)):
            ids = tracks.ids
            n = len(ids)
            if oc is not None and oc[0] is tracker and oc[2] == fields and oc[3] == ids:
                ttc_l, ttc, group = oc[4].ttc_list, oc[4].ttc, oc[4].group
            else:
                default_ttc = self.config.field_default == 'ttc'
                ttc_l = [fields.get(i) == 'ttc' or (default_ttc and i not in fields)
                         for i in ids]
                ttc = np.array(ttc_l, dtype=np.int64).reshape(n)
                group = np.array(ids, dtype=np.int64).reshape(n)
            wide = any(ttc_l)
            if wide:
                twist = tracks.twist.tolist()
                speeds = self._obstacle_speeds(ttc_l, tracks.shapes, twist[:n], twist[n:])
            else:
                speeds = np.full(n, -1.0)
            oc = (tracker, tracker.version, dict(fields), list(ids),
                  _ObstacleFields(ttc_l, ttc, wide, speeds, group))
            self._obs_cache = oc
        return oc[4]

    def _near_objects(self, backend: Any, tracked: Sequence[Any], seg_a: np.ndarray,
                      seg_b: np.ndarray, rng: np.ndarray, wide: bool) -> NearPairs:
        """The pairs within range from a backend's `near`, or from a `DistanceFn`.

        A `DistanceFn` gives all pairs; they are filtered here.
        """
        n = self._caps.n_env   # the capsules that meet obstacles (a prefix)
        radius, seg_a, seg_b = self._caps.radius[:n], seg_a[:n], seg_b[:n]
        near_fn = getattr(backend, 'near', None)
        if near_fn is not None:
            return near_fn(seg_a, seg_b, radius, tracked, rng, velocities=wide)
        res = backend(seg_a, seg_b, radius, tracked)
        d = np.asarray(res.distance, float)
        if not d.size:
            return _near_empty(math.inf)
        obs = np.asarray(res.obs_index, dtype=np.int64)
        near = np.flatnonzero(d <= rng[obs])
        p_obs = np.asarray(res.point_obstacle, float)[near]
        v_obs = getattr(res, 'point_obstacle_velocity', None) if wide else None  # (wide: with
        # velocities)
        if v_obs is not None:
            v_obs = np.asarray(v_obs, float)[near]
        elif wide:
            v_obs = np.array([tracked[j].point_velocity(p) for j, p in
                              zip(obs[near].tolist(), p_obs)], dtype=float).reshape(-1, 3)
        else:
            v_obs = np.zeros_like(p_obs)
        return NearPairs(d[near], np.asarray(res.point_robot, float)[near], p_obs,
                         np.asarray(res.normal, float)[near],
                         np.asarray(res.seg_index, dtype=np.int64)[near], obs[near], v_obs,
                         float(d.min()))

    def _leader_twists(self, inp: ControllerInput, lq: np.ndarray) -> np.ndarray:
        """Spatial twists (L, 6) of the leader's capsule bodies from leader_v ((0, 6): unknown)."""
        lv = None if inp.leader_v is None else np.asarray(inp.leader_v, dtype=float)
        if lv is None or lv.shape != (self.leader.nq,) or not _all_finite(lv):
            return _NO_TWISTS
        lm, ld = self.leader.model, self.leader.data
        pin.computeJointJacobians(lm, ld, lq)
        return np.ascontiguousarray((self._lcaps.support * lv) @ ld.J.T)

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
        # the period the command is held: the time since the last step (1 ms at first)
        t_prev = self._t_prev
        self._sp[SP_PERIOD] = (min(max(t - t_prev, 1e-4), 0.02) if t_prev is not None
                               else 1e-3)
        self._t_prev = t

        # 1. model: M, h, J, J̇ and the joint Jacobians Jw from one computeAllTerms
        native = self._native
        if native is None:
            T_ee, J, Jdot, M, nle, Jw = self._reference_task_model(q, v)
        else:
            T_ee, J, Jdot, M, nle, Jw = native.arm().task_model(q, v)

        # 2. reference (ramped in, or held); a detour of the look-ahead instead while evading
        des, sync, ramping = self._desired(inp, T_ee, J, v)
        if self._lookahead is not None and not self._holding:
            des, ramping = self._detour(t, q, v, des, sync, ramping)

        # 3.-5. J q̇, J̇ q̇, (J Jᵀ + λ² I)⁻¹, e, ė, Φ_e, Φ̇_e; repulsion and contacts; U (6.91)
        # with saturated feedback and τ (6.80, 6.97), clipped; status numbers
        out = np.empty(OUT_SIZE)
        s = self._task
        if cfg.avoidance != 'off':
            normals, min_clear, sat_c = self._avoiding_step(inp, t, q, v, T_ee, J, Jdot, M,
                                                            nle, Jw, des, sync, out)
        else:
            normals, min_clear, sat_c = _NO_NORMALS, math.inf, False
            self._pos_filter.reset()
            self._ori_filter.reset()
            A_inv = self._A_inv
            task_terms(J, Jdot, v, T_ee, des, self._lam2, cfg.rpy_singularity_damping, A_inv, s)
            torque(J, A_inv, s, des, sync, T_ee, M, nle, q, v, _NO_EXTRA, _EYE3, self._lim,
                   self._prm, False, self._sp, _NO_GUARD_ROWS, out)
        e_norm, ep_norm, ori_err, sat_t, fallback, s_a, s_s, code = out[OUT_FLAGS:].tolist()
        # tuple.__new__: the NamedTuples' own __new__ is Python code (twice the cost)
        status = _new_tuple(ControllerStatus, (
            des[0], des[1:4], out[OUT_FLAGS - 3:OUT_FLAGS], e_norm, ori_err, ep_norm,
            min_clear, len(normals), normals, sat_c or sat_t != 0.0,
            time.perf_counter() - t_start, float(s[TS_DET]), self._holding, ramping,
            fallback != 0.0, s_a, s_s, int(code)))
        return _new_tuple(ControllerOutput, (out[:nv], status))

    def _detour(self, t: float, q: np.ndarray, v: np.ndarray, des: np.ndarray,
                ref: np.ndarray, ramping: bool) -> tuple[np.ndarray, bool]:
        """The look-ahead's detour rows while it evades; back to ref through a ramp after."""
        rows = self._lookahead.desired(t, q, v, des, self.tracker.stack(t),
                                       self.follower.elbow_up(q))
        if rows is not None:
            self._detour_rows = rows
            self._last_desired = rows
            return rows, ramping
        last = self._detour_rows
        if last is None:
            return des, ramping
        self._detour_rows = None
        cfg = self.config
        self._ramp = make_ramp(t, last[0], last[4], last[1:4], tool_state_from_rows(ref),
                               min_duration_s=cfg.ramp_time_s,
                               accel_max_mps2=cfg.ramp_accel_max_mps2,
                               angular_accel_max_radps2=cfg.ramp_angular_accel_max_radps2)
        des, ramping = apply_ramp_rows(ref, self._ramp, t)
        self._last_desired = des
        return des, ramping

    def _reference_task_model(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
        """The model update by the Pinocchio calls from Python, on the follower's `data`.

        (T_ee, J, J̇, M, nle, Jw) as `cell.core._pin_dynamics.Arm.task_model` returns them
        (the oracle of it); M, nle, Jw are `data`'s own arrays (`data.J`: the joint
        Jacobians in the world frame), which the next update overwrites.
        """
        model, data, ee = self._model, self._data, self._ee
        pin.computeAllTerms(model, data, q, v)
        T_ee = pin.updateFramePlacement(model, data, ee).homogeneous
        J = pin.getFrameJacobian(model, data, ee, LWA)
        Jdot = pin.getFrameJacobianTimeVariation(model, data, ee, LWA)
        return T_ee, J, Jdot, data.M, data.nle, data.J

    def _avoiding_step(self, inp: ControllerInput, t: float, q: np.ndarray, v: np.ndarray,
                       T_ee: np.ndarray, J: np.ndarray, Jdot: np.ndarray, M: np.ndarray,
                       nle: np.ndarray, Jw: np.ndarray, des: np.ndarray, sync: np.ndarray,
                       out: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """Steps 3-5 with avoidance: the torques into out; (normals, min clearance, sat.).

        `fast_kernels.step_geometry`: the task terms, the capsule axes, the tracks (from
        the camera stream, extrapolated to t) and their ranges (ρ₀, or the TTC reach of
        `_ranges`), the leader and self pairs in closed form (`_ArmScene`); one call of the
        distance backend for the obstacle pairs within range; `fast_kernels.step_forces`:
        their repulsions (distance field 5.1 or time to collision 5.3-5.4), the contacts
        and the torques.

        Contacts: each contact group (an obstacle id, the leader, self) gets its own mapped
        force W_g = J⁺ᵀ Σ_{k in g} J_pkᵀ F_k (5.33); its position part is the group's normal
        (n = W_p/|W_p| of 6.92 per group, so a corner gives two normals, 6.10). End-effector
        mode: obstacles act on the position only (6.2): W_o is dropped, which keeps the
        repulsion's work non-negative: F·(J_p J⁻¹ [W_p; 0]) = |W_p|^2 (for points rigid
        with the tool, wrist or camera, exactly W = [F; 0]). β (6.93): the normals
        n_o = B⁻¹ Rᵀ W_o per group, in Φ-space; β = -γ(Φ_e, Φ̇_e) because Φ_e = f(Rᵀ R_d)
        has the sign of x_d - x. All in `fast_kernels.contacts`.
        """
        cfg = self.config
        caps, arm, data, tracker = self._caps, self._arm, self._data, self.tracker
        if inp.obstacles is not None:
            tracker.update(inp.obstacles)
        st = tracker.stack(t)
        oc = self._obstacle_fields(st, inp.obstacle_fields or {})
        n_obs = len(st.ids)
        if self._rng.shape[0] != n_obs:
            self._poses, self._age, self._rng = (np.empty((n_obs, 4, 4)), np.empty(n_obs),
                                                 np.empty(n_obs))
        backend = self._obstacle_backend() if n_obs else None
        packed = getattr(backend, 'packed', None)
        # the built-in backends: the kernel writes the poses and ranges into their inputs
        n_env = caps.n_env   # the capsules that meet obstacles (a prefix)
        kl = None if packed is None else packed(n_env, st.key)
        poses, rng = (self._poses, self._rng) if kl is None else (kl.poses4, kl.rho)
        lq = self._leader_q(inp)
        arm_in = arm.pair_inputs(lq, cfg.self_collision)
        fk = caps.chain is not None
        # without the chain kernel: from data.oMi (then the reference path updated data)
        seg_a, seg_b = self._seg if fk else caps.axes(data)
        nh, arm_clear = step_geometry(
            J, Jdot, v, T_ee, des, self._lam2, cfg.rpy_singularity_damping, self._A_inv,
            self._task, q, caps.kernel_chain, caps.local, fk, seg_a, seg_b,
            st.T, st.v, st.w, st.stamp, st.motion, t, tracker.config.max_extrapolation_s,
            poses, self._age, caps.support, Jw, oc.speeds, self._rprm, self._twists,
            rng, _NO_Q if lq is None else lq, *arm_in)
        hit_buf, act = arm_in[-1], arm_in[-3]
        near, index, clear = _NO_NEAR_ROWS, _NO_INDEX, math.inf
        # the obstacles' point velocities: for the TTC field, and for the clearance guard
        moving = oc.wide or (cfg.clearance_guard and cfg.joint_safety)
        if kl is not None:
            if moving:
                kl.twist2[...] = st.twist
            near, index, clear = backend.tick_packed(kl, seg_a[:n_env], seg_b[:n_env],
                                                     caps.radius[:n_env], moving)
        elif n_obs:
            near, index, clear = _near_packed(self._near_objects(
                backend, tracker.predict(t), seg_a, seg_b, rng, moving))
        self._last_near = near
        nh = int(nh)
        ltw = _NO_TWISTS
        if nh and lq is not None and (cfg.leader_field == 'ttc' or (
                cfg.clearance_guard and any_leader_hit(hit_buf, act, nh))):
            ltw = self._leader_twists(inp, lq)   # (the guard: how fast the leader closes)
        m = near.shape[0] + 2 * nh
        buf, pos, ori = self._pair_buf, self._pos_filter, self._ori_filter
        if m > self._pair_room:
            buf.fit(m)
            pos.fit(m)
            ori.fit(m)
            self._pair_room = m
        co = self._contact_out   # read within the tick only
        normals = np.empty((3, 3))
        active = step_forces(
            near, index, oc.ttc, oc.group, self._twists, self._seen, hit_buf[:nh], act, ltw,
            self._fprm,
            buf.body, buf.points, buf.forces, buf.group, Jw, caps.support, self._A_inv, J,
            T_ee, self._task, self._cprm, pos.x, pos.key, ori.x, ori.key, t, co, normals, des,
            sync, M, nle, q, v, self._lim, self._prm, self._sp, buf.guard, out)
        normals = normals[:int(co[CO_NB])] if active else _NO_NORMALS
        return normals, min(clear, arm_clear), co[CO_SAT] != 0.0


class _FilterState:
    """The projector filter's state as arrays for `fast_kernels.contacts`.

    x: t, P, Ṗ, P̈ (row-major); key: valid, basis size, count, the active group keys.
    """

    def __init__(self) -> None:
        self.x = np.zeros(FILTER_SIZE)
        self.key = np.zeros(16, dtype=np.int64)

    def reset(self) -> None:
        """Forget the history."""
        self.key[0] = 0

    def fit(self, n_groups: int) -> None:
        """Room for a key of n_groups groups (the history is kept)."""
        if self.key.shape[0] < n_groups + 3:
            key = np.zeros(2 * n_groups + 3, dtype=np.int64)
            key[:self.key.shape[0]] = self.key
            self.key = key

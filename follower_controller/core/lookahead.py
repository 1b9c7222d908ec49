"""A look-ahead over the obstacles' predicted motion: leave a trap before it closes.

The thesis law and the clearance guard are reactive: each tick they push the arm away from
what is near *now*, along the first-order direction of each pair. An arm can be pushed that
way into a corner of its joint limits from which no joint can carry it clear of an obstacle
still coming (`cell stress` seed 22: box_1 slid the elbow-down arm until A1 and A2 sat at
their bounds, then walked into link_2). `cell stress --escape` shows that a path exists
there (50 mm clearance): it raises A2 early, *toward* the box as the guard sees it, so that
link_2 passes on the box's other side. A reactive law cannot choose that; a look-ahead can.

Every `period_s` the look-ahead predicts where the arm will go and where the obstacles will be
over `horizon_s`:

- the obstacles: the tracker's tracks at constant velocity from their capture stamps (the
  controller's own extrapolation, `tracker.py`, continued over the horizon); each as its exact
  shape where that is closed form (sphere, box, half-space), else its bounding sphere
  (conservative);
- the arm: the nominal path, which starts at (q, q̇) and settles on q_ref, the IK of the
  desired tool pose on the arm's elbow branch, as a critically damped joint motion with time
  constant `settle_s`: x(τ) = (x₀ + (v₀ + x₀/T) τ) e^(−τ/T), x = q − q_ref;
- the clearance of a path: the least distance over the horizon's samples of the controller's
  capsules (points along each axis) to the predicted obstacles.

If the nominal path keeps `enter_m`, nothing changes: the desired tool state is the thesis
law's reference. Otherwise it searches detours: the nominal path plus a joint offset that
is 0 now and smoothstep between `knots` knots over the horizon, by the cross-entropy method
(warm-started from the last detour), scored by the predicted clearance (capped at
`target_m`), minus penalties for leaving the joint limits (with `limit_margin_rad`) or
exceeding `speed_fraction` of the speed limits, minus a little of the offset. If the best
detour predicts more clearance than the nominal path by `improve_m`, the follower *evades*:
its desired tool state is the detour's (forward kinematics of the planned joint path: pose,
twist J q̇, acceleration J q̈ + J̇ q̇), replanned every period from the state it reached.
It returns to the reference (through the controller's ramp) once the nominal path keeps
`exit_m` again. Everything downstream stays: the law tracks the detour, the repulsions, the
joint-limit layer and the clearance guard still bound every tick.

Deterministic (a seeded sampler, reseeded per plan from the tick's time), so the lockstep
graph and `cell simulate` stay equal bit for bit. Pure numpy and Pinocchio; the capsule
axes come from `fast_kernels.capsule_axes`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import pinocchio as pin

from cell.core.obstacles import bounding_sphere
from cell.core.obstacles.shapes import Box, HalfSpace, Sphere
from follower_controller.core.fast_kernels import capsule_axes

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# points per capsule axis for the clearance of a path (the capsule is their spheres' union
# to within (L / (2 (P - 1)))² / (2 r) of its surface)
AXIS_POINTS = 5
# the observed positions of a track the predictor fits [s]
HISTORY_S = 1.0


@dataclass(frozen=True)
class LookaheadConfig:
    """The look-ahead's settings (`ControllerConfig.lookahead_*`)."""

    period_s: float = 0.05
    horizon_s: float = 2.0
    samples: int = 16
    knots: int = 3
    population: int = 32
    iterations: int = 6
    joints: int = 3
    discount_mps: float = 0.05
    smooth_weight: float = 0.02
    room_rad: float = 0.3
    room_weight_m_per_rad: float = 0.1
    elite: int = 6
    spread_rad: float = 0.4
    settle_s: float = 0.2
    enter_m: float = 0.03
    exit_m: float = 0.06
    improve_m: float = 0.01
    target_m: float = 0.1
    offset_weight_m_per_rad: float = 0.005
    limit_margin_rad: float = 0.05
    speed_fraction: float = 0.8


class _Obstacles:
    """The tracks' shapes as closed-form distance terms, predicted over the horizon."""

    def __init__(self, shapes: Sequence[Any]) -> None:
        self.kind = []      # 0 sphere (incl. bounding), 1 box, 2 half-space
        self.centre = []    # local centre of the sphere term
        self.size = []      # radius, or the box's half extents
        for s in shapes:
            if isinstance(s, HalfSpace):
                self.kind.append(2)
                self.centre.append(np.zeros(3))
                self.size.append(np.zeros(3))
            elif isinstance(s, Box):
                self.kind.append(1)
                self.centre.append(np.zeros(3))
                self.size.append(0.5 * np.asarray(s.size_m, float))
            else:
                if isinstance(s, Sphere):
                    c, r = np.zeros(3), s.radius_m
                else:
                    c, r = bounding_sphere(s)
                self.kind.append(0)
                self.centre.append(np.asarray(c, float))
                self.size.append(np.full(3, float(r)))

    def point_distances(self, o: int, pts: np.ndarray, T: np.ndarray, c: np.ndarray
                        ) -> np.ndarray:
        """Distance of points (K, S, M, 3) to obstacle o, predicted per sample [m].

        T (4, 4): its last observed pose (its rotation is held), c (S, 3): its predicted
        origin at each sample.
        """
        R = T[:3, :3]
        kind = self.kind[o]
        if kind == 2:   # {z <= 0} of its frame: the height along the local z axis
            return pts @ R[:, 2] - (c @ R[:, 2])[None, :, None]
        if kind == 1:   # box: the signed distance of its half extents
            local = np.einsum('kspj,jl->kspl', pts - c[None, :, None, :], R)
            e = np.abs(local) - self.size[o]
            outside = np.linalg.norm(np.maximum(e, 0.0), axis=-1)
            return outside + np.minimum(np.max(e, axis=-1), 0.0)
        centre = c + R @ self.centre[o]
        return np.linalg.norm(pts - centre[None, :, None, :], axis=-1) - self.size[o][0]


class Lookahead:
    """The look-ahead of one follower (module docstring): `desired` each tick."""

    def __init__(self, config: LookaheadConfig, robot: Any, capsules: Any,
                 joint_accel_max: np.ndarray) -> None:
        self.config = config
        self.robot = robot
        self._model = robot.model
        self._data = robot.model.createData()
        self._ee = robot.ee_id
        self._caps = capsules
        self._n = capsules.n_env
        t = np.linspace(0.0, 1.0, AXIS_POINTS)
        self._w = t
        # the capsule radius of each axis point (`_points` order: capsule-major)
        self._r = np.repeat(np.asarray(capsules.radius[:self._n], float), AXIS_POINTS)
        lim = robot.limits
        self._lo = lim.lower + config.limit_margin_rad
        self._hi = lim.upper - config.limit_margin_rad
        self._vmax = np.asarray(lim.velocity, float) * config.speed_fraction
        self._tau = np.linspace(0.0, config.horizon_s, config.samples + 1)[1:]
        self._knot_t = np.linspace(0.0, config.horizon_s, config.knots + 1)
        self.evading = False
        self.plans = 0
        self.evasions = 0
        self.predicted_clearance_m = math.inf
        self.detour_clearance_m = math.inf
        self._next_t = -math.inf
        self._history: dict[int, list[tuple[float, np.ndarray]]] = {}
        self._theta: np.ndarray | None = None
        self._plan: tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    # -- paths ---------------------------------------------------------------------------

    def _offset(self, theta: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """The smoothstep offsets of knot values theta (..., knots, nv) at tau (S,)."""
        kt = self._knot_t
        i = np.clip(np.searchsorted(kt, tau, side='right') - 1, 0, len(kt) - 2)
        s = np.clip((tau - kt[i]) / (kt[i + 1] - kt[i]), 0.0, 1.0)
        s = s * s * (3.0 - 2.0 * s)
        zero = np.zeros(theta.shape[:-2] + (1, theta.shape[-1]))
        kv = np.concatenate([zero, theta], axis=-2)
        return kv[..., i, :] + s[:, None] * (kv[..., i + 1, :] - kv[..., i, :])

    def _nominal(self, q: np.ndarray, v: np.ndarray, q_ref: np.ndarray,
                 tau: np.ndarray) -> np.ndarray:
        """The critically damped settle on q_ref from (q, q̇) at tau (S,) -> (S, nv)."""
        T = self.config.settle_s
        x0 = q - q_ref
        e = np.exp(-tau / T)[:, None]
        return q_ref + (x0[None, :] + (v + x0 / T)[None, :] * tau[:, None]) * e

    def _points(self, Q: np.ndarray) -> np.ndarray:
        """Axis points of the obstacle-facing capsules at each configuration (.., P*C, 3)."""
        caps, n = self._caps, self._n
        flat = Q.reshape(-1, Q.shape[-1])
        a = np.empty((caps.count, 3))
        b = np.empty((caps.count, 3))
        pts = np.empty((flat.shape[0], n, AXIS_POINTS, 3))
        for k, qk in enumerate(flat):
            capsule_axes(np.ascontiguousarray(qk), caps.chain, caps.local, a, b)
            pts[k] = a[:n, None, :] + self._w[None, :, None] * (b[:n] - a[:n])[:, None, :]
        return pts.reshape(Q.shape[:-1] + (n * AXIS_POINTS, 3))

    def _score(self, Q: np.ndarray, theta: np.ndarray, obs: _Obstacles, T: np.ndarray,
               vel: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(score, predicted clearance) of the paths Q (K, S, nv) with knots theta."""
        pts = self._points(Q)                                   # (K, S, C*P, 3)
        K, S = Q.shape[:2]
        radius = self._r
        clear = np.full((K, S), np.inf)
        if T.shape[0]:
            # per obstacle: distance of the points, less the capsule radius of each point
            for o in range(T.shape[0]):
                d = obs.point_distances(o, pts, T[o], vel[o]) - radius
                clear = np.minimum(clear, d.min(axis=-1))
        worst = clear.min(axis=1)
        cfg = self.config
        v = np.diff(Q, axis=1) / (self._tau[1] - self._tau[0])
        pen = np.sum(np.maximum(np.abs(v) / self._vmax - 1.0, 0.0), axis=(1, 2)) * 0.1
        pen += np.sum(np.maximum(Q - self._hi, 0.0) + np.maximum(self._lo - Q, 0.0),
                      axis=(1, 2))
        # the room an escape needs later: the big joints' distance to their limits at the
        # horizon's end (a path into a corner of the limits leaves none)
        end = Q[:, -1, :cfg.joints]
        room = np.minimum(end - self._lo[:cfg.joints], self._hi[:cfg.joints] - end)
        pen += cfg.room_weight_m_per_rad * np.sum(np.maximum(cfg.room_rad - room, 0.0), axis=1)
        # a clearance predicted further ahead counts for a little more (the prediction is
        # less sure there): min over the samples of d(τ) + κ τ
        soon = (clear + cfg.discount_mps * self._tau[None, :]).min(axis=1)
        score = (np.minimum(soon, cfg.target_m) - pen
                 - cfg.offset_weight_m_per_rad * np.mean(np.abs(theta), axis=(1, 2)))
        return score, worst

    # -- the tick ------------------------------------------------------------------------

    def desired(self, t: float, q: np.ndarray, v: np.ndarray, des: np.ndarray,
                tracks: Any, elbow_up: bool) -> np.ndarray | None:
        """The detour's desired tool rows at t while evading, else None (keep des).

        des: the law's desired rows (the reference, ramped); tracks: the tracker's
        `TrackStack`; elbow_up: the branch the arm is on (for q_ref).
        """
        cfg = self.config
        self._observe(tracks)
        if t >= self._next_t:
            self._next_t = t + cfg.period_s
            self._replan(t, q, v, des, tracks, elbow_up)
        if not self.evading or self._plan is None:
            return None
        return self._rows(t)

    def _replan(self, t: float, q: np.ndarray, v: np.ndarray, des: np.ndarray, tracks: Any,
                elbow_up: bool) -> None:
        cfg = self.config
        if not tracks.ids:
            self._stop()
            return
        q_ref = self._reference_q(des, q, elbow_up)
        # the wrist holds its angles along a detour (the law's ramp turns it back after): the
        # IK's nearest wrist solution can switch by ~π near a wrist singularity, and a detour
        # that followed it turned the tool 0.6-0.8 rad in 0.1 s
        q_ref[cfg.joints:] = q[cfg.joints:]
        obs = _Obstacles(tracks.shapes)
        T = tracks.T
        h = (t + self._tau)[None, :] - tracks.stamp[:, None]            # (N, S)
        vel = np.stack([self._predict(k, tracks, h[k]) for k in range(len(tracks.ids))])
        tau = self._tau
        nominal = self._nominal(q, v, q_ref, tau)[None]
        zero = np.zeros((1, cfg.knots, q.shape[0]))
        _, nom_clear = self._score(nominal, zero, obs, T, vel, h)
        self.plans += 1
        self.predicted_clearance_m = float(nom_clear[0])
        if nom_clear[0] >= (cfg.exit_m if self.evading else cfg.enter_m):
            self._stop()
            return
        rng = np.random.default_rng(int(round(t * 1e3)))
        nv, nj = q.shape[0], cfg.joints
        shape = (cfg.knots, nv)
        # seeds: the last detour (continuity), and staying where the arm is (the offset
        # that cancels the settle toward q_ref at the knots)
        stay = np.zeros(shape)
        stay[:, :nj] = (q - self._nominal(q, v, q_ref, self._knot_t[1:]))[:, :nj]
        prev = np.zeros(shape) if self._theta is None else self._theta
        if not self.evading:
            # a trap, not a crossing: evade only if staying put is predicted to close too (an
            # obstacle coming into the arm where it is); a reference that crosses an obstacle
            # the arm can wait behind is the reactive law's
            Qs = nominal + self._offset(stay[None], tau)
            _, stay_clear = self._score(Qs, stay[None], obs, T, vel, h)
            if stay_clear[0] >= cfg.enter_m:
                self._stop()
                return
        mu = prev.copy()
        sig = np.zeros(shape)
        sig[:, :nj] = cfg.spread_rad
        best, best_score, best_clear = zero[0], -math.inf, float(nom_clear[0])
        for it in range(cfg.iterations):
            cands = mu + sig * rng.standard_normal((cfg.population,) + shape)
            cands[0] = best
            if it == 0:
                cands[1], cands[2] = prev, stay
            Q = nominal + self._offset(cands, tau)
            score, clear = self._score(Q, cands, obs, T, vel, h)
            score -= cfg.smooth_weight * np.mean(np.abs(cands - prev), axis=(1, 2))
            order = np.argsort(score)[-cfg.elite:]
            if score[order[-1]] > best_score:
                best_score = float(score[order[-1]])
                best, best_clear = cands[order[-1]].copy(), float(clear[order[-1]])
            mu = cands[order].mean(axis=0)
            sig = cands[order].std(axis=0)
            sig[:, :nj] += 0.02
        if best_clear < nom_clear[0] + cfg.improve_m and not self.evading:
            self._stop()
            return
        if not self.evading:
            self.evasions += 1
        self.evading = True
        self.detour_clearance_m = best_clear
        self._theta = best
        self._plan = (t, q.copy(), v.copy(), q_ref, best)

    def _observe(self, tracks: Any) -> None:
        """Keep the last HISTORY_S of each track's observed positions (new stamps only)."""
        for k, i in enumerate(tracks.ids):
            hist = self._history.setdefault(i, [])
            stamp = float(tracks.stamp[k])
            if hist and hist[-1][0] >= stamp:
                continue
            hist.append((stamp, tracks.T[k, :3, 3].copy()))
            while hist and hist[0][0] < stamp - HISTORY_S:
                hist.pop(0)

    def _predict(self, k: int, tracks: Any, h: np.ndarray) -> np.ndarray:
        """The predicted origins (S, 3) of the k-th track at times h after its stamp.

        A coordinated-turn model (constant speed and turn rate, Bar-Shalom et al. 2001): v
        and a from a least-squares quadratic fit of the observed positions of the last
        HISTORY_S (at least 8 spanning 0.3 s; else the tracker's v and a = 0), the turn rate
        Ω = v × a / |v|² (capped at 3 rad/s), p(h) = p + sin(wh)/w v + (1 - cos(wh))/w Ω̂ × v.
        """
        i = tracks.ids[k]
        p = tracks.T[k, :3, 3]
        v, a = tracks.v[k].copy(), np.zeros(3)
        hist = self._history.get(i, [])
        if len(hist) >= 8 and hist[-1][0] - hist[0][0] >= 0.3:
            ts = np.array([x[0] for x in hist]) - hist[-1][0]
            P = np.array([x[1] for x in hist])
            A = np.column_stack([np.ones_like(ts), ts, ts * ts])
            coef, *_ = np.linalg.lstsq(A, P, rcond=None)
            p, v, a = coef[0], coef[1], 2.0 * coef[2]
        speed2 = float(v @ v)
        if speed2 < 1e-4:
            return np.repeat(p[None, :], h.shape[0], axis=0)
        omega = np.cross(v, a) / speed2
        w = min(float(np.linalg.norm(omega)), 3.0)
        if w < 1e-3:
            return p[None, :] + v[None, :] * h[:, None]
        side = np.cross(omega / np.linalg.norm(omega), v)
        return (p[None, :] + (np.sin(w * h) / w)[:, None] * v[None, :]
                + ((1.0 - np.cos(w * h)) / w)[:, None] * side[None, :])

    def _stop(self) -> None:
        self.evading = False
        self._theta = None
        self._plan = None

    def _reference_q(self, des: np.ndarray, q: np.ndarray, elbow_up: bool) -> np.ndarray:
        """q_ref: the IK of the desired tool pose nearest q on the branch (q if none)."""
        from cell.core.initial_pose import initial_configuration, InitialPoseError

        T = np.eye(4)
        T[:3, :3], T[:3, 3] = des[1:4], des[0]
        try:
            return initial_configuration(self.robot, T, elbow='up' if elbow_up else 'down',
                                         preferred_q=q).q
        except InitialPoseError:
            return q.copy()

    def _rows(self, t: float) -> np.ndarray:
        """The detour's tool rows at t: FK of the planned joint path, twist, acceleration."""
        t0, q0, v0, q_ref, theta = self._plan
        tau = min(max(t - t0, 0.0), self.config.horizon_s)
        dt = 1e-3
        taus = np.array([max(tau - dt, 0.0), tau, tau + dt])
        Q = self._nominal(q0, v0, q_ref, taus) + self._offset(theta, taus)
        q = Q[1]
        qd = (Q[2] - Q[0]) / (taus[2] - taus[0])
        qdd = (Q[2] - 2.0 * Q[1] + Q[0]) / (dt * dt) if taus[0] < tau else np.zeros_like(q)
        model, data, ee = self._model, self._data, self._ee
        pin.forwardKinematics(model, data, q, qd, qdd)
        M = pin.updateFramePlacement(model, data, ee)
        vel = pin.getFrameVelocity(model, data, ee, LWA)
        acc = pin.getFrameClassicalAcceleration(model, data, ee, LWA)
        rows = np.empty((8, 3))
        rows[0], rows[1:4] = M.translation, M.rotation
        rows[4], rows[5] = vel.linear, vel.angular
        rows[6], rows[7] = acc.linear, acc.angular
        return rows

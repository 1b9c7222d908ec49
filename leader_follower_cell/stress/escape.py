"""Is a seed avoidable at all? An offline search for a collision-free follower path.

The avoidability rule of `cell stress` (`avoidability.classify`) is a screen decided before
the run: obstacle speed against what the follower can do, start and column distances, the
reference within reach. It cannot tell whether the obstacles leave the arm a way out. This
module answers that for one seed, by search: it looks for a joint path of the follower,
within its joint limits, speed limits and the controller's acceleration limits, that keeps
the real meshes clear of the obstacles, of the leader arm and of themselves for the whole
run, using the plant's ground-truth monitor (`plant_sim.core.monitor.ClearanceMonitor`, the
one `cell stress` judges by), with the obstacles' true motion. The controller does not know
that motion (it sees a camera and extrapolates), so a path found here is an upper bound of
what any follower can do: the gap between its clearance and the run's is what a look-ahead
(an MPC over the obstacles' predicted motion) could win over the reactive law.

The search (the cross-entropy method, Rubinstein 1999): the path is the reference's IK (the
leader's path composed with the cell's offset, on the follower's initial elbow branch, as
the avoidability rule computes it) plus a joint offset that is 0 at t = 0 and piecewise
cubic (smoothstep) between knots every `knot_s`; each iteration samples `population`
offsets around the mean, scores them, and refits the mean and spread to the best `elite`.
Score: min(clearance, target) over the samples (every `dt_s`), minus penalties for
exceeding the joint position limits (with a 0.03 rad margin), 0.9 of the speed limits and
the controller's joint acceleration limits (finite differences on the sample grid), minus a
little of the mean offset (prefer paths near the reference). A path is an *escape* when its
clearance is >= 0 and it breaks no limit. Not finding one is evidence, not proof, that the
seed is unavoidable.

`cell stress --seed K --escape` prints the result beside the run.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

# joint position margin of a searched path [rad], its speed fraction of the URDF limits
LIMIT_MARGIN_RAD = 0.03
SPEED_FRACTION = 0.9


class EscapeResult(NamedTuple):
    """What `search_escape` found.

    Attributes:
        times_s: (T,) the sample times [s].
        q: (T, 6) the best path's joint positions [rad].
        clearance_m: its least mesh clearance [m] (the monitor's, on a grid 10x finer than
            the samples, the path linear between them).
        reference_clearance_m: the same for the reference's IK, no offset [m].
        speed_ratio: its largest joint speed / the URDF limit.
        accel_ratio: its largest joint acceleration / the controller's limit.
        limit_margin_rad: its least distance to a joint position limit [rad].
        evaluations: paths scored.
    """

    times_s: np.ndarray
    q: np.ndarray
    clearance_m: float
    reference_clearance_m: float
    speed_ratio: float
    accel_ratio: float
    limit_margin_rad: float
    evaluations: int

    @property
    def escape(self) -> bool:
        """Whether the path is collision-free and within every limit."""
        return (self.clearance_m >= 0.0 and self.speed_ratio <= SPEED_FRACTION + 1e-9
                and self.accel_ratio <= 1.0 + 1e-9 and self.limit_margin_rad >= 0.0)

    def describe(self) -> str:
        """One line for `cell stress --escape`."""
        verdict = 'an escape exists' if self.escape else 'no escape found'
        return (f'{verdict}: least mesh clearance {1e3 * self.clearance_m:.1f} mm on the '
                f'searched path (the reference itself: {1e3 * self.reference_clearance_m:.1f} '
                f'mm), peak joint speed {self.speed_ratio:.2f} of the limit, acceleration '
                f"{self.accel_ratio:.2f} of the controller's, "
                f'{math.degrees(self.limit_margin_rad):.1f} deg from a joint limit; '
                f'{self.evaluations} paths scored')


class _Problem:
    """The reference, the monitor and the limits of one scenario on a time grid."""

    def __init__(self, scenario_path: Any, until_s: float | None, dt_s: float,
                 knot_s: float) -> None:
        from cell.core.initial_pose import initial_configuration, InitialPoseError
        from cell.core.robot import load_robot
        from cell.core.sync_reference import compose_offset
        from cell.core.transforms import pose
        from leader_follower_cell.assembly import assemble
        from leader_sim.core.paths import paths_from_config

        parts = assemble(scenario_path)
        self.monitor = parts.monitor
        robot, leader = load_robot(parts.cell.follower), load_robot(parts.cell.leader)
        end = parts.scenario.duration_s
        if until_s is not None:
            end = min(until_s, end)
        self.times = np.arange(0.0, end + 1e-9, dt_s)
        self.dt = dt_s
        path = paths_from_config(parts.scenario.leader['path'])
        elbow = 'up' if robot.elbow_up(parts.follower_q0) else 'down'
        ref, lq = [], []
        q, ql = np.asarray(parts.follower_q0, float), np.asarray(parts.leader_q0, float)
        for t in self.times:
            st = path.state(float(t))
            try:
                ql = initial_configuration(leader, pose(st.position, st.rotation), elbow='any',
                                           preferred_q=ql).q
            except InitialPoseError:
                pass  # out of reach: the leader stays where it was
            des = compose_offset(st, parts.cell.sync_offset)
            try:
                q = initial_configuration(robot, pose(des.position, des.rotation), elbow=elbow,
                                          preferred_q=q).q
            except InitialPoseError:
                pass  # the follower's reference leaves its reach: hold the last one
            ref.append(q)
            lq.append(ql)
        self.reference = np.array(ref)
        self.reference[0] = parts.follower_q0   # the run starts there
        self.leader_q = np.array(lq)
        self.monitor_leader = self.monitor.nq_leader > 0
        self.lo = robot.limits.lower + LIMIT_MARGIN_RAD
        self.hi = robot.limits.upper - LIMIT_MARGIN_RAD
        self.lower, self.upper = robot.limits.lower, robot.limits.upper
        self.vmax = np.asarray(robot.limits.velocity, float)
        self.amax = np.broadcast_to(np.asarray(parts.controller_config.joint_accel_max_radps2,
                                               float), (robot.nq,)).copy()
        self.knots = np.arange(knot_s, self.times[-1] + knot_s, knot_s)

    def path(self, theta: np.ndarray) -> np.ndarray:
        """The reference plus the offset with knot values theta (K, 6), smoothstep between."""
        kt = np.r_[0.0, self.knots]
        kv = np.vstack([np.zeros((1, theta.shape[1])), theta])
        i = np.clip(np.searchsorted(kt, self.times, side='right') - 1, 0, len(kt) - 2)
        s = np.clip((self.times - kt[i]) / (kt[i + 1] - kt[i]), 0.0, 1.0)
        s = s * s * (3.0 - 2.0 * s)
        return self.reference + kv[i] + s[:, None] * (kv[i + 1] - kv[i])

    def clearance(self, Q: np.ndarray, window: np.ndarray | None = None) -> float:
        """The least mesh clearance of the path over the samples (those of window) [m]."""
        worst = math.inf
        for k, t in enumerate(self.times):
            if window is not None and not window[k]:
                continue
            ql = self.leader_q[k] if self.monitor_leader else None
            worst = min(worst, self.monitor.check(float(t), Q[k], ql,
                                                  per_pair=False).min_distance_m)
        return worst

    def fine_clearance(self, Q: np.ndarray, refine: int = 10) -> float:
        """The least clearance of the path (linear between its samples) at dt / refine [m].

        The search scores the samples only; the verdict is taken on this finer grid, so
        that a link passing through an obstacle between two samples is not missed.
        """
        t = np.linspace(self.times[0], self.times[-1], refine * (len(self.times) - 1) + 1)
        Qf = np.column_stack([np.interp(t, self.times, Q[:, j]) for j in range(Q.shape[1])])
        Lf = np.column_stack([np.interp(t, self.times, self.leader_q[:, j])
                              for j in range(self.leader_q.shape[1])])
        worst = math.inf
        for k, tk in enumerate(t):
            ql = Lf[k] if self.monitor_leader else None
            worst = min(worst, self.monitor.check(float(tk), Qf[k], ql,
                                                  per_pair=False).min_distance_m)
        return worst

    def ratios(self, Q: np.ndarray) -> tuple[float, float, float]:
        """(speed / URDF limit, acceleration / controller limit, least limit margin)."""
        v = np.diff(Q, axis=0) / self.dt
        a = np.diff(Q, n=2, axis=0) / self.dt ** 2
        speed = float(np.max(np.abs(v) / self.vmax)) if len(v) else 0.0
        accel = float(np.max(np.abs(a) / self.amax)) if len(a) else 0.0
        margin = float(np.min(np.minimum(Q - self.lower, self.upper - Q))) - LIMIT_MARGIN_RAD
        return speed, accel, margin

    def penalty(self, Q: np.ndarray, window: np.ndarray) -> float:
        """The limit penalties of the score over the samples of window [m-equivalent]."""
        idx = np.flatnonzero(window)
        Q = Q[max(idx[0] - 2, 0):idx[-1] + 1]
        v = np.abs(np.diff(Q, axis=0)) / self.dt
        a = np.abs(np.diff(Q, n=2, axis=0)) / self.dt ** 2
        p = 0.1 * float(np.sum(np.maximum(v / (SPEED_FRACTION * self.vmax) - 1.0, 0.0)))
        p += 0.1 * float(np.sum(np.maximum(a / self.amax - 1.0, 0.0)))
        p += float(np.sum(np.maximum(Q - self.hi, 0.0) + np.maximum(self.lo - Q, 0.0)))
        return p


def search_escape(scenario_path: Any, *, until_s: float | None = None, dt_s: float = 0.05,
                  knot_s: float = 0.4, window_knots: int = 6, commit_knots: int = 3,
                  iterations: int = 20, population: int = 40, elite: int = 8,
                  spread_rad: float = 0.4, target_m: float = 0.05,
                  seed: int = 0) -> EscapeResult:
    """Search a collision-free follower path for a scenario (module docstring).

    Receding windows: the knots of [t_w, t_w + window_knots * knot_s] are searched with the
    earlier ones fixed, scored on that window's samples; the first `commit_knots` are kept
    and the window moves on (an MPC that knows the obstacles' true motion).

    Args:
        scenario_path: a scenario file (or a name `cell.core.scenario` resolves).
        until_s: search over [0, until_s] only (default: the scenario's duration).
        dt_s: sample spacing of the path and of the clearance checks [s].
        knot_s: knot spacing of the offset [s].
        window_knots: knots searched per window.
        commit_knots: knots kept per window (the window then moves on by these).
        iterations: cross-entropy iterations per window.
        population: paths sampled per iteration.
        elite: the best paths the sampler refits to.
        spread_rad: the initial spread of the knot offsets [rad].
        target_m: clearances above this score alike (the search then prefers small offsets).
        seed: the sampler's seed (the search is deterministic for a given seed).
    """
    for name, value in (('dt_s', dt_s), ('knot_s', knot_s), ('spread_rad', spread_rad)):
        if not value > 0.0:
            raise ValueError(f'{name} must be > 0, got {value}')
    if iterations < 1 or population < 2 or not 1 <= elite <= population:
        raise ValueError(f'need iterations >= 1, population >= 2 and 1 <= elite <= population,'
                         f' got {iterations}, {population}, {elite}')
    if not 1 <= commit_knots <= window_knots:
        raise ValueError(f'need 1 <= commit_knots <= window_knots, got {commit_knots}, '
                         f'{window_knots}')
    prob = _Problem(scenario_path, until_s, dt_s, knot_s)
    rng = np.random.default_rng(seed)
    theta = np.zeros((len(prob.knots), prob.reference.shape[1]))
    evaluations = 1
    for k0 in range(0, len(prob.knots), commit_knots):
        k1 = min(k0 + window_knots, len(prob.knots))
        t_lo = 0.0 if k0 == 0 else prob.knots[k0 - 1]
        t_hi = prob.knots[k1 - 1]
        win = (prob.times >= t_lo - 1e-9) & (prob.times <= t_hi + 1e-9)
        mu = theta[k0:k1].copy()
        if k0:   # start the new knots from the last kept offset
            mu[:] = theta[k0 - 1]
        sig = np.full_like(mu, spread_rad)
        best_score, best = -math.inf, mu.copy()
        for _ in range(iterations):
            cands = mu + sig * rng.standard_normal((population,) + mu.shape)
            cands[0] = best   # keep the best so far in the population
            scores = np.empty(population)
            for c, cand in enumerate(cands):
                theta[k0:k1] = cand
                Q = prob.path(theta)
                scores[c] = (min(prob.clearance(Q, win), target_m) - prob.penalty(Q, win)
                             - 0.002 * float(np.mean(np.abs(cand))))
            evaluations += population
            order = np.argsort(scores)[-elite:]
            if scores[order[-1]] > best_score:
                best_score, best = float(scores[order[-1]]), cands[order[-1]].copy()
            mu = cands[order].mean(axis=0)
            sig = cands[order].std(axis=0) + 0.02
        theta[k0:k1] = best
    Q = prob.path(theta)
    speed, accel, margin = prob.ratios(Q)
    return EscapeResult(prob.times, Q, prob.fine_clearance(Q), prob.fine_clearance(
        prob.reference), speed, accel, margin, evaluations)


def search_spec(spec: Any, **kwargs: Any) -> EscapeResult:
    """`search_escape` of a generated scenario dict (`generator.generate_scenario`)."""
    import tempfile
    from pathlib import Path

    from leader_follower_cell.stress.generator import write_scenario

    with tempfile.TemporaryDirectory(prefix='cell-escape-') as tmp:
        return search_escape(write_scenario(spec, Path(tmp) / f'{spec["name"]}.yaml'),
                             **kwargs)

"""Operator paths of the leader tool: analytic pose, twist and acceleration at time t.

Each path is a world-frame position profile p(τ) and an orientation chain R(τ), both with
analytic first and second derivatives in a warped time τ(t) that starts the motion from
rest (a C² ramp over `ramp_s`):

    τ(t) = t/2 - T_r/(2π) sin(π t/T_r) for t < T_r, τ = t - T_r/2 after
    v = p'(τ) τ',  a = p''(τ) τ'² + p'(τ) τ'',  ω = w(τ) τ',  α = w'(τ) τ'² + w(τ) τ''

(τ' rises from 0 to 1 with τ'' = 0 at both ends). States are `cell.core.sync_reference.
ToolState`: position [m], rotation, linear velocity [m/s], angular velocity [rad/s], both
accelerations (classical linear acceleration, world frame).

Orientation: R(τ) is a product of constant rotations and axis-angle factors,
R = C_0 Exp(a_1 θ_1) C_1 Exp(a_2 θ_2) ..., whose world angular velocity and acceleration
accumulate factor by factor (u_k = F_{k-1} a_k the world axis of factor k):
ω_k = ω_{k-1} + u_k θ_k',  α_k = α_{k-1} + (ω_{k-1} × u_k) θ_k' + u_k θ_k''.

Paths (`paths_from_config`, the scenario's `leader.path`, docs/scenario_format.md):

- `hold`: constant pose.
- `figure_eight`: Lissajous 1:2 about a centre in the plane of two world axes.
- `line`: start -> end with a minimum-jerk profile (`once`) or back and forth
  (`back_and_forth`, cosine profile); e.g. a line driving the reference through the floor.
- `corner`: minimum-jerk approach into a corner (plus an overshoot past it), while
  oscillating along a free axis (thesis 6.10: sync on the remaining free direction).
- `smooth_random`: seeded sum of sinusoids per axis, amplitudes normalised so the tool
  stays inside centre ± half_extent_m (and the wobble inside ± rotation_amplitude_rad).
- `sweep`: the tool swings on an arc about a vertical axis through a pivot (the leader's
  A1 axis by default) with an optional radial reach, turning with the arc: the leader arm
  sweeps through the shared workspace (scenario leader_proximity).
- `teleop`: `TwistTeleop`, live MoveIt-Servo-style twists integrated into a pose.

Every path can add an orientation `wobble`: sinusoidal rotations about tool-frame axes.

Cost (the leader and its node query a path every 1 ms tick): a path is packed into flat
arrays once, read once into the C++ types of `leader_sim.core._paths` (_paths.cpp: the
equations above, the arithmetic of the numpy code it replaced, bit for bit; its oracles are
test/paths_reference.py and test/test_paths.py), and each state is one call into it (warp,
profile, chain and derivatives together); `TwistTeleop` integrates in one call per state too.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Sequence

import numpy as np

from cell.core.sync_reference import tool_state_from_rows, ToolState
from cell.core.transforms import pose as make_pose, rpy_to_matrix
from leader_sim.core import _paths
from leader_sim.core.config import TeleopConfig
from leader_sim.core.errors import LeaderSimError, PathError

PATH_TYPES = ('hold', 'figure_eight', 'line', 'corner', 'smooth_random', 'sweep', 'teleop')
# Default tool orientation: tool0 z (the approach axis) along world +x, towards the
# follower in config/cell.yaml (the KR16's tool0 orientation at q = 0 and at HOME).
DEFAULT_RPY_RAD = (0.0, math.pi / 2, 0.0)
# Default path centre in front of the leader at the origin [m] (reachable, elbow up).
DEFAULT_CENTRE_M = (1.1, 0.0, 1.1)

_EYE3 = np.eye(3)
Triple = tuple[np.ndarray, np.ndarray, np.ndarray]


# -- scalar and vector profiles -----------------------------------------------------------
#
# Each profile packs itself once (`packed`, the layouts of leader_sim/core/_paths.cpp) and is
# evaluated in C++; calling a profile packs it anew (for tests and plots: a ToolPath reads its
# parts once and evaluates them in one call per state).


class ScalarSines(NamedTuple):
    """θ(τ) = offset + Σ A_j sin(ω_j τ + φ_j): amplitudes [rad or m], ω [rad/s], φ [rad]."""

    amplitudes: np.ndarray
    omegas: np.ndarray
    phases: np.ndarray
    offset: float = 0.0

    def packed(self) -> list[float]:
        """The sines block [offset, m, m x (A, ω, φ)] (evaluated in C++ only)."""
        terms = np.column_stack((self.amplitudes, self.omegas, self.phases)).reshape(-1)
        return [float(self.offset), float(len(self.amplitudes)), *terms.tolist()]


def _profile_at(packed: np.ndarray, tau: float) -> Triple:
    out = _paths.profile(packed, float(tau))
    return out[0], out[1], out[2]


def _sinusoids_block(s: Sinusoids) -> list[float]:
    k = len(s.omegas)
    terms = np.column_stack((np.asarray(s.amplitudes, dtype=float).reshape(k, 3), s.omegas,
                             s.phases)).reshape(-1)
    return [*np.asarray(s.centre, dtype=float).tolist(), float(k), *terms.tolist()]


class Sinusoids(NamedTuple):
    """p(τ) = centre + Σ_j A_j sin(ω_j τ + φ_j), A_j (k, 3) [m], ω_j (k,) [rad/s]."""

    centre: np.ndarray
    amplitudes: np.ndarray
    omegas: np.ndarray
    phases: np.ndarray

    def packed(self) -> np.ndarray:
        """The packed profile (_paths.PROFILE_SINES)."""
        return np.array([_paths.PROFILE_SINES, *_sinusoids_block(self)])

    def __call__(self, tau: float) -> Triple:
        """(p, p', p'') at τ."""
        return _profile_at(self.packed(), tau)


class Segment(NamedTuple):
    """start -> end over travel_s: min-jerk `once`, or `back_and_forth` (period 2 travel_s).

    An optional `extra` profile (zero-centred Sinusoids) is added on top (corner path).
    """

    start: np.ndarray
    end: np.ndarray
    travel_s: float
    mode: str
    extra: Sinusoids | None = None

    def packed(self) -> np.ndarray:
        """The packed profile (_paths.PROFILE_ONCE or PROFILE_BACK_AND_FORTH)."""
        kind = _paths.PROFILE_ONCE if self.mode == 'once' else _paths.PROFILE_BACK_AND_FORTH
        extra = [] if self.extra is None else _sinusoids_block(self.extra)
        # 2.0: the exponent of the min-jerk (1 - x)², read at run time (_paths.cpp)
        return np.array([kind, *self.start.tolist(), *self.end.tolist(),
                         float(self.travel_s), 2.0, float(bool(extra)), *extra])

    def __call__(self, tau: float) -> Triple:
        """(p, p', p'') at τ."""
        return _profile_at(self.packed(), tau)


class Arc(NamedTuple):
    """p = pivot + Rot(axis, φ(τ)) (r0 + ρ(τ) u0): a swing about `axis` through `pivot`.

    r0 is the tool position relative to the pivot at φ = 0, u0 the unit horizontal radial
    direction of r0, ρ(τ) an optional radial reach [m].
    """

    pivot: np.ndarray
    r0: np.ndarray
    u0: np.ndarray
    axis: np.ndarray
    angle: ScalarSines
    radial: ScalarSines

    def packed(self) -> np.ndarray:
        """The packed profile (_paths.PROFILE_ARC)."""
        return np.array([_paths.PROFILE_ARC, *self.pivot.tolist(), *self.r0.tolist(),
                         *self.u0.tolist(), *self.axis.tolist(), *self.angle.packed(),
                         *self.radial.packed()])

    def __call__(self, tau: float) -> Triple:
        """(p, p', p'') at τ."""
        return _profile_at(self.packed(), tau)


Profile = Sinusoids | Segment | Arc


class RotationChain:
    """R(τ) = product of factors, each a constant (3x3) or an (axis, ScalarSines) pair.

    Axes of the axis-angle factors are in the frame built so far (the first factor's axis
    is a world axis); see the module docstring for ω and α. The chain is packed once
    (`packed`, the layout of _paths.cpp), its leading constants multiplied out here by
    numpy: the C++ evaluates the rest.

    Args:
        factors: the factors, in product order.
    """

    def __init__(self, factors: tuple) -> None:
        self.factors = tuple(factors)
        F = _EYE3
        k = 0
        for f in self.factors:  # the leading constants: F_0
            if not isinstance(f, np.ndarray):
                break
            F = f.copy() if k == 0 else F.dot(f)
            k += 1
        ops: list[float] = []
        for f in self.factors[k:]:
            if isinstance(f, np.ndarray):
                ops += [_paths.CHAIN_CONSTANT, *np.asarray(f, dtype=float).reshape(9).tolist()]
            else:
                axis, theta = f
                ops += [_paths.CHAIN_TURN, *np.asarray(axis, dtype=float).reshape(3).tolist(),
                        *theta.packed()]
        self.packed = np.array([*np.asarray(F, dtype=float).reshape(9).tolist(),
                                float(len(self.factors) - k), *ops])

    def __call__(self, tau: float) -> Triple:
        """(R, w, w'): rotation, world angular velocity and its derivative per unit τ."""
        out = _paths.chain(self.packed, float(tau))
        return out[0:3], out[3], out[4]


# -- the path ------------------------------------------------------------------------------


class ToolPath:
    """A leader tool path: position profile + orientation chain + start ramp.

    One call into C++ per state (`_paths.Path`, read once here).

    Args:
        kind: the path type (one of PATH_TYPES).
        position: the profile τ -> (p, p', p'') [m].
        orientation: the chain τ -> (R, w, w') (world angular velocity per unit τ).
        ramp_s: start-from-rest ramp [s].
    """

    def __init__(self, kind: str, position: Profile, orientation: RotationChain,
                 ramp_s: float = 1.0) -> None:
        self.kind = kind
        self._position = position
        self._orientation = orientation
        self.ramp_s = float(ramp_s)
        self._native = _paths.Path(position.packed(), orientation.packed, self.ramp_s)

    def state(self, t_s: float) -> ToolState:
        """Pose, twist and acceleration of the ideal path at time t_s [s] (world frame)."""
        if not math.isfinite(t_s):
            raise LeaderSimError(f't_s must be finite, got {t_s!r}')
        return tool_state_from_rows(self._native.state_rows(t_s))

    def pose(self, t_s: float) -> np.ndarray:
        """4x4 world pose at t_s [s]."""
        s = self.state(t_s)
        return make_pose(s.position, s.rotation)


# -- teleop ------------------------------------------------------------------------------


class TwistTeleop:
    """Integrates live commanded twists into a leader tool pose (a path driven by input).

    The commanded twist (world or tool frame; a tool-frame command turns with the tool) is
    clamped to `max_linear_mps` / `max_angular_radps` (norms); the tool velocity follows it
    with acceleration limits (so the reported acceleration is finite and consistent with the
    integration); a command older than `timeout_s` (MoveIt Servo's
    incoming_command_timeout) is replaced by a zero twist, so the tool decelerates to rest;
    the position is clamped to the workspace box, and the outward velocity there zeroed.
    Per sub-step dt, with the clamped target twist (v_t, w_t):

        v⁺ = v + clip(v_t − v, a_max dt),  p⁺ = p + (v + v⁺) dt / 2  (then the box clamp)
        w⁺ = w + clip(w_t − w, α_max dt),  R⁺ = Exp(w_m dt) R,  w_m = (w + w⁺) / 2

    with a = (v⁺ − v) / dt, α = (w⁺ − w) / dt; in C++ (`_paths.Teleop`).

    Args:
        initial_pose: 4x4 world pose of the tool at t0_s.
        config: limits and timeout.
        t0_s: start time [s].
    """

    kind = 'teleop'

    def __init__(self, initial_pose: np.ndarray, config: TeleopConfig | None = None, *,
                 t0_s: float = 0.0) -> None:
        self.config = cfg = config if config is not None else TeleopConfig()
        self._native = _paths.Teleop(
            np.asarray(initial_pose, dtype=float), timeout_s=cfg.timeout_s,
            max_linear_mps=cfg.max_linear_mps, max_angular_radps=cfg.max_angular_radps,
            max_linear_accel_mps2=cfg.max_linear_accel_mps2,
            max_angular_accel_radps2=cfg.max_angular_accel_radps2, substep_s=cfg.substep_s,
            workspace_min_m=cfg.workspace_min_m, workspace_max_m=cfg.workspace_max_m,
            t0_s=float(t0_s))
        self._stamp_s: float | None = None  # of the command in force (none yet)
        self.commands = 0
        self.rejected = 0

    @property
    def timeouts(self) -> int:
        """Number of times a command in force timed out."""
        return self._native.timeouts

    def command(self, stamp_s: float, linear_m_s: Sequence[float],
                angular_rad_s: Sequence[float], frame: str = 'world') -> None:
        """Store a twist command; the latest one wins.

        Raises:
            PathError: non-finite numbers or an unknown frame (the command is counted as
                rejected and ignored; the last good command stays in force).
        """
        lin = np.asarray(linear_m_s, dtype=float).reshape(-1)
        ang = np.asarray(angular_rad_s, dtype=float).reshape(-1)
        if frame not in ('world', 'tool'):
            self.rejected += 1
            raise PathError('cmd_twist.frame', "must be 'world' or 'tool'", frame)
        values = lin.tolist() + ang.tolist()  # (scalar checks: cheaper than numpy's)
        if lin.shape != (3,) or ang.shape != (3,) or not (
                all(map(math.isfinite, values)) and math.isfinite(stamp_s)):
            self.rejected += 1
            raise PathError('cmd_twist', 'must be finite 3-vectors with a finite stamp',
                            (stamp_s, linear_m_s, angular_rad_s))
        self._native.command(float(stamp_s), lin, ang, frame == 'tool')
        self._stamp_s = float(stamp_s)
        self.commands += 1

    def timed_out(self, t_s: float) -> bool:
        """True if no command is in force at t_s (none yet, or older than timeout_s)."""
        return self._stamp_s is None or t_s - self._stamp_s > self.config.timeout_s

    def state(self, t_s: float) -> ToolState:
        """Integrate up to t_s [s] (sub-steps <= substep_s) and return the tool state.

        Times are monotonic: t_s before the last integrated time returns the current state.
        """
        if not math.isfinite(t_s):
            raise LeaderSimError(f't_s must be finite, got {t_s!r}')
        return tool_state_from_rows(self._native.advance(t_s))

    def pose(self, t_s: float) -> np.ndarray:
        """4x4 world pose at t_s [s] (integrates up to t_s)."""
        s = self.state(t_s)
        return make_pose(s.position, s.rotation)


# -- configuration ------------------------------------------------------------------------

_COMMON = ('type', 'rpy_rad', 'wobble', 'ramp_s')
_KEYS: dict[str, tuple[str, ...]] = {
    'hold': ('xyz_m',),
    'figure_eight': ('centre_xyz_m', 'amplitude_m', 'period_s', 'axes'),
    'line': ('start_xyz_m', 'end_xyz_m', 'travel_s', 'mode'),
    'corner': ('start_xyz_m', 'corner_xyz_m', 'approach_s', 'overshoot_m', 'free_axis',
               'free_amplitude_m', 'free_period_s'),
    'smooth_random': ('centre_xyz_m', 'half_extent_m', 'components', 'min_frequency_hz',
                      'max_frequency_hz', 'rotation_amplitude_rad', 'seed'),
    'sweep': ('pivot_xyz_m', 'start_xyz_m', 'amplitude_rad', 'period_s', 'axis',
              'radial_amplitude_m', 'radial_period_s'),
    'teleop': ('xyz_m',) + tuple(TeleopConfig.__dataclass_fields__),
}


class _Reader:
    """Validated access to a path dict; errors name '<where>.<key>'."""

    def __init__(self, d: dict, where: str) -> None:
        self.d = d
        self.where = where

    def _f(self, key: str) -> str:
        return f'{self.where}.{key}'

    def num(self, key: str, default: float | None = None, *, positive: bool = False,
            nonneg: bool = False) -> float:
        if key not in self.d:
            if default is None:
                raise PathError(self._f(key), 'is required', None)
            return float(default)
        v = self.d[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise PathError(self._f(key), 'must be a finite number', v)
        if positive and not v > 0.0:
            raise PathError(self._f(key), 'must be > 0', v)
        if nonneg and not v >= 0.0:
            raise PathError(self._f(key), 'must be >= 0', v)
        return float(v)

    def integer(self, key: str, default: int, *, minimum: int = 0) -> int:
        v = self.d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            raise PathError(self._f(key), f'must be an integer >= {minimum}', v)
        return int(v)

    def vec(self, key: str, default: Sequence[float] | None = None, n: int = 3, *,
            unit: bool = False, positive: bool = False) -> np.ndarray:
        if key not in self.d:
            if default is None:
                raise PathError(self._f(key), 'is required', None)
            v = np.asarray(default, dtype=float)
        else:
            raw = self.d[key]
            try:
                v = np.asarray(raw, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise PathError(self._f(key), f'must be {n} numbers', raw) from None
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise PathError(self._f(key), f'must be {n} finite numbers', raw)
            if positive and np.any(v <= 0.0):
                raise PathError(self._f(key), 'must be > 0', raw)
        if unit:
            norm = float(np.linalg.norm(v))
            if norm < 1e-9:
                raise PathError(self._f(key), 'must be a nonzero vector', self.d.get(key))
            v = v / norm
        return v


def _wobble(r: _Reader) -> tuple:
    """Tool-frame axis-angle factors from `wobble: [{axis, amplitude_rad, period_s, ...}]`."""
    items = r.d.get('wobble', [])
    if not isinstance(items, list):
        raise PathError(f'{r.where}.wobble', 'must be a list', items)
    out = []
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise PathError(f'{r.where}.wobble[{i}]', 'must be a mapping', item)
        wr = _Reader(item, f'{r.where}.wobble[{i}]')
        bad = sorted(set(item) - {'axis', 'amplitude_rad', 'period_s', 'phase_rad'})
        if bad:
            raise PathError(f'{wr.where}.{bad[0]}', 'is not a known key (axis, amplitude_rad, '
                            'period_s, phase_rad)', item[bad[0]])
        axis = wr.vec('axis', unit=True)
        amp = wr.num('amplitude_rad')
        period = wr.num('period_s', positive=True)
        phase = wr.num('phase_rad', 0.0)
        out.append((axis, ScalarSines(np.array([amp]), np.array([2 * math.pi / period]),
                                      np.array([phase]))))
    return tuple(out)


def paths_from_config(d: Any, *, where: str = 'leader.path',
                      teleop_defaults: TeleopConfig | None = None) -> ToolPath | TwistTeleop:
    """Build a leader path from its scenario dict (`leader.path`, docs/scenario_format.md).

    Common keys: type, rpy_rad (base tool orientation, default DEFAULT_RPY_RAD), wobble
    (list of {axis (tool frame), amplitude_rad, period_s, phase_rad}), ramp_s (default 1.0).

    Raises:
        PathError: unknown type or key, a missing or bad value; the message names the field
            (e.g. 'leader.path.period_s must be > 0, got -1.0').
    """
    if not isinstance(d, dict):
        raise PathError(where, 'must be a mapping', d)
    kind = d.get('type')
    if kind not in PATH_TYPES:
        raise PathError(f'{where}.type', f'must be one of {PATH_TYPES}', kind)
    allowed = set(_COMMON) | set(_KEYS[kind])
    bad = sorted(set(d) - allowed)
    if bad:
        raise PathError(f'{where}.{bad[0]}', f'is not a key of a {kind} path (allowed: '
                        f'{", ".join(sorted(allowed))})', d[bad[0]])
    r = _Reader(d, where)
    R0 = rpy_to_matrix(r.vec('rpy_rad', DEFAULT_RPY_RAD))
    ramp = r.num('ramp_s', 1.0, nonneg=True)
    wobble = _wobble(r)
    orient = RotationChain((R0,) + wobble)
    if kind == 'teleop':
        base = teleop_defaults if teleop_defaults is not None else TeleopConfig()
        kw = {k: d[k] for k in TeleopConfig.__dataclass_fields__ if k in d}
        try:
            cfg = TeleopConfig(**{**{f: getattr(base, f) for f in
                                     TeleopConfig.__dataclass_fields__}, **kw})
        except LeaderSimError as exc:
            raise PathError(where, f'has a bad teleop setting: {exc}', kw) from exc
        return TwistTeleop(make_pose(r.vec('xyz_m', DEFAULT_CENTRE_M), R0), cfg)
    if kind == 'hold':
        pos = Sinusoids(r.vec('xyz_m', DEFAULT_CENTRE_M), np.zeros((0, 3)), np.zeros(0),
                        np.zeros(0))
    elif kind == 'figure_eight':
        c = r.vec('centre_xyz_m', DEFAULT_CENTRE_M)
        amp = r.vec('amplitude_m', (0.3, 0.2), n=2)
        period = r.num('period_s', 8.0, positive=True)
        axes = d.get('axes', [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        if not (isinstance(axes, list) and len(axes) == 2):
            raise PathError(f'{where}.axes', 'must be two 3-vectors', axes)
        ea = _Reader({'axes[0]': axes[0]}, where).vec('axes[0]', unit=True)
        eb = _Reader({'axes[1]': axes[1]}, where).vec('axes[1]', unit=True)
        w = 2 * math.pi / period
        pos = Sinusoids(c, np.array([amp[0] * ea, amp[1] * eb]), np.array([w, 2 * w]),
                        np.zeros(2))
    elif kind == 'line':
        mode = d.get('mode', 'once')
        if mode not in ('once', 'back_and_forth'):
            raise PathError(f'{where}.mode', "must be 'once' or 'back_and_forth'", mode)
        pos = Segment(r.vec('start_xyz_m', DEFAULT_CENTRE_M), r.vec('end_xyz_m'),
                      r.num('travel_s', 4.0, positive=True), mode)
    elif kind == 'corner':
        start = r.vec('start_xyz_m', DEFAULT_CENTRE_M)
        corner = r.vec('corner_xyz_m')
        over = r.num('overshoot_m', 0.1, nonneg=True)
        dirn = corner - start
        dist = float(np.linalg.norm(dirn))
        if dist < 1e-6:
            raise PathError(f'{where}.corner_xyz_m', 'must differ from start_xyz_m',
                            d.get('corner_xyz_m'))
        end = corner + over * dirn / dist
        free_axis = r.vec('free_axis', (0.0, 0.0, 1.0), unit=True)
        famp = r.num('free_amplitude_m', 0.1, nonneg=True)
        fper = r.num('free_period_s', 4.0, positive=True)
        extra = Sinusoids(np.zeros(3), np.array([famp * free_axis]),
                          np.array([2 * math.pi / fper]), np.zeros(1))
        pos = Segment(start, end, r.num('approach_s', 4.0, positive=True), 'once', extra)
    elif kind == 'smooth_random':
        pos, orient = _smooth_random(r, R0, wobble)
    else:  # sweep
        pivot = r.vec('pivot_xyz_m', (0.0, 0.0, 0.0))
        start = r.vec('start_xyz_m', DEFAULT_CENTRE_M)
        axis = r.vec('axis', (0.0, 0.0, 1.0), unit=True)
        r0 = start - pivot
        radial = r0 - axis * float(axis @ r0)
        if float(np.linalg.norm(radial)) < 1e-6:
            raise PathError(f'{where}.start_xyz_m', 'must not lie on the sweep axis',
                            d.get('start_xyz_m'))
        u0 = radial / float(np.linalg.norm(radial))
        amp = r.num('amplitude_rad', 0.6)
        w = 2 * math.pi / r.num('period_s', 6.0, positive=True)
        ramp_amp = r.num('radial_amplitude_m', 0.0)
        rw = 2 * math.pi / r.num('radial_period_s', 3.0, positive=True)
        angle = ScalarSines(np.array([amp]), np.array([w]), np.zeros(1))
        rad = ScalarSines(np.array([ramp_amp]), np.array([rw]), np.zeros(1))
        pos = Arc(pivot, r0, u0, axis, angle, rad)
        orient = RotationChain(((axis, angle), R0) + wobble)
    return ToolPath(kind, pos, orient, ramp)


def _smooth_random(r: _Reader, R0: np.ndarray,
                   wobble: tuple) -> tuple[Sinusoids, RotationChain]:
    """Seeded sums of sinusoids, bounded: Σ|A| = half extent per axis (and for rotation)."""
    c = r.vec('centre_xyz_m', DEFAULT_CENTRE_M)
    half = r.vec('half_extent_m', (0.25, 0.25, 0.2), positive=True)
    k = r.integer('components', 3, minimum=1)
    fmin = r.num('min_frequency_hz', 0.05, positive=True)
    fmax = r.num('max_frequency_hz', 0.25, positive=True)
    if fmax < fmin:
        raise PathError(f'{r.where}.max_frequency_hz', f'must be >= min_frequency_hz = {fmin}',
                        fmax)
    rot_amp = r.num('rotation_amplitude_rad', 0.2, nonneg=True)
    seed = r.integer('seed', 0)
    rng = np.random.default_rng(seed)
    amps, omegas, phases = [], [], []
    for axis in range(3):
        wts = rng.uniform(0.5, 1.0, k)
        wts = wts / wts.sum() * half[axis]
        for j in range(k):
            a = np.zeros(3)
            a[axis] = wts[j]
            amps.append(a)
        omegas.extend(2 * math.pi * rng.uniform(fmin, fmax, k))
        phases.extend(rng.uniform(0.0, 2 * math.pi, k))
    pos = Sinusoids(c, np.array(amps), np.array(omegas), np.array(phases))
    factors: list = [R0]
    if rot_amp > 0.0:
        for axis in np.eye(3):
            wts = rng.uniform(0.5, 1.0, k)
            wts = wts / wts.sum() * rot_amp
            factors.append((axis, ScalarSines(wts, 2 * math.pi * rng.uniform(fmin, fmax, k),
                                              rng.uniform(0.0, 2 * math.pi, k))))
    return pos, RotationChain(tuple(factors) + wobble)

"""Settings of the simulated leader (config/leader_sim.yaml): arm controller and teleop.

Frozen dataclasses validated in __post_init__; the error names the bad field. Every field
has a default, so the node can declare one ROS parameter per field (cell.params).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
import math
from pathlib import Path
from typing import Any

from cell.core.dynamics import DynamicsConfig, DynamicsError, INTEGRATORS
from cell.core.params_file import read_params_file as _read_params_file
from leader_sim.core.errors import LeaderConfigError

ELBOWS = ('up', 'down', 'any')


def _check_num(obj: object, name: str, *, positive: bool = False, nonneg: bool = False,
               upper: float | None = None) -> None:
    v = getattr(obj, name)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise LeaderConfigError(f'{name} must be a finite number, got {v!r}')
    if positive and not v > 0.0:
        raise LeaderConfigError(f'{name} must be > 0, got {v!r}')
    if nonneg and not v >= 0.0:
        raise LeaderConfigError(f'{name} must be >= 0, got {v!r}')
    if upper is not None and v > upper:
        raise LeaderConfigError(f'{name} must be <= {upper}, got {v!r}')
    object.__setattr__(obj, name, float(v))


def _check_vec(obj: object, name: str, n: int = 3) -> None:
    v = getattr(obj, name)
    try:
        t = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise LeaderConfigError(f'{name} must be {n} numbers, got {v!r}') from None
    if len(t) != n or not all(math.isfinite(x) for x in t):
        raise LeaderConfigError(f'{name} must be {n} finite numbers, got {v!r}')
    object.__setattr__(obj, name, t)


@dataclass(frozen=True)
class TeleopConfig:
    """Live twist teleop (MoveIt Servo style) limits.

    Attributes:
        timeout_s: a command older than this is replaced by a zero twist [s].
        max_linear_mps: clamp on the commanded linear speed [m/s].
        max_angular_radps: clamp on the commanded angular speed [rad/s].
        max_linear_accel_mps2: tool linear acceleration limit [m/s^2].
        max_angular_accel_radps2: tool angular acceleration limit [rad/s^2].
        workspace_min_m: lower corner of the workspace box (world) [m].
        workspace_max_m: upper corner of the workspace box (world) [m].
        substep_s: integration sub-step [s].
    """

    timeout_s: float = 0.1
    max_linear_mps: float = 0.5
    max_angular_radps: float = 1.0
    max_linear_accel_mps2: float = 2.0
    max_angular_accel_radps2: float = 4.0
    workspace_min_m: tuple[float, ...] = (0.5, -0.9, 0.3)
    workspace_max_m: tuple[float, ...] = (1.6, 0.9, 1.8)
    substep_s: float = 0.001

    def __post_init__(self) -> None:
        """Validate every field, naming the bad one."""
        for name in ('timeout_s', 'max_linear_mps', 'max_angular_radps',
                     'max_linear_accel_mps2', 'max_angular_accel_radps2', 'substep_s'):
            _check_num(self, name, positive=True)
        _check_vec(self, 'workspace_min_m')
        _check_vec(self, 'workspace_max_m')
        for i, (lo, hi) in enumerate(zip(self.workspace_min_m, self.workspace_max_m)):
            if not lo < hi:
                raise LeaderConfigError(f'workspace_min_m[{i}] = {lo} must be < '
                                        f'workspace_max_m[{i}] = {hi}')


@dataclass(frozen=True)
class LeaderConfig:
    """The simulated leader arm: a deliberately soft task-space PD (thesis ch. 7).

    Control law (resolved acceleration, the follower's structure (5.9) with soft gains and
    no acceleration feed-forward by default, so the leader visibly lags its path):
    U = f ẍ_d + kp e + kd ė, τ = M J⁺(U − J̇q̇) + h, e = (x_d − x, log(R_d Rᵀ)).

    Attributes:
        dt_s: integration step [s].
        kp_pos_per_s2, kd_pos_per_s: position gains [1/s^2], [1/s].
        kp_rot_per_s2, kd_rot_per_s: orientation gains [1/s^2], [1/s].
        accel_feedforward: fraction f of the path acceleration fed forward [-] (0 = none,
            the "badly tuned" default; 1 = the ideal computed-torque tracker).
        max_accel_mps2: clamp on |U_p| [m/s^2] (a large error never produces a spike).
        max_angular_accel_radps2: clamp on |U_o| [rad/s^2].
        dls_damping: damping λ of J⁺ = Jᵀ (J Jᵀ + λ I)⁻¹ (thesis ch. 7: 1e-3).
        joint_damping_per_s: extra joint-space damping −M k q̇ [1/s] (singularities).
        friction_compensation: add the arm's own viscous friction b q̇ to τ (the leader
            knows its model; without it the wrist friction, large against the wrist's
            small inertia, dominates the soft PD and the orientation lags by ~0.5 rad).
        elbow: initial IK branch 'up' | 'down' | 'any'.
        payload_kg: point mass on the flange (0 = none) [kg].
        integrator, viscous_nm_s_per_rad, coulomb_nm, coulomb_smoothing_radps,
            limit_stop_omega_radps, limit_stop_damping_ratio, effort_scale: the arm's
            `cell.core.dynamics.DynamicsConfig`.
        publish_decimation: publish every n-th step (topics 250-1000 Hz) [-].
        tool_rate_hz: rate of the tool topics leader/ee_pose, ee_twist, ee_accel, for users
            and plots [Hz] (0 = off): every `tool_every()`-th publication. The controller
            derives the tool state from leader/state, which goes out every publication.
        teleop_*: see TeleopConfig (used when the path type is teleop and no override).
    """

    dt_s: float = 0.001
    kp_pos_per_s2: float = 16.0
    kd_pos_per_s: float = 5.0
    kp_rot_per_s2: float = 16.0
    kd_rot_per_s: float = 5.0
    accel_feedforward: float = 0.0
    max_accel_mps2: float = 8.0
    max_angular_accel_radps2: float = 16.0
    dls_damping: float = 1e-3
    joint_damping_per_s: float = 0.0
    friction_compensation: bool = True
    elbow: str = 'up'
    payload_kg: float = 0.0
    integrator: str = 'rk4'
    viscous_nm_s_per_rad: tuple[float, ...] = (4.0, 4.0, 2.0, 0.2, 0.2, 0.02)
    coulomb_nm: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    coulomb_smoothing_radps: float = 0.5
    limit_stop_omega_radps: float = 1000.0
    limit_stop_damping_ratio: float = 1.0
    effort_scale: float = 1.0
    publish_decimation: int = 1
    tool_rate_hz: float = 50.0
    teleop_timeout_s: float = 0.1
    teleop_max_linear_mps: float = 0.5
    teleop_max_angular_radps: float = 1.0

    def __post_init__(self) -> None:
        """Validate every field, naming the bad one."""
        _check_num(self, 'dt_s', positive=True, upper=0.01)
        for name in ('kp_pos_per_s2', 'kd_pos_per_s', 'kp_rot_per_s2', 'kd_rot_per_s',
                     'max_accel_mps2', 'max_angular_accel_radps2', 'dls_damping'):
            _check_num(self, name, positive=True)
        for name in ('joint_damping_per_s', 'payload_kg'):
            _check_num(self, name, nonneg=True)
        _check_num(self, 'accel_feedforward', nonneg=True, upper=1.0)
        if not isinstance(self.friction_compensation, bool):
            raise LeaderConfigError(f'friction_compensation must be a bool, got '
                                    f'{self.friction_compensation!r}')
        if self.elbow not in ELBOWS:
            raise LeaderConfigError(f'elbow must be one of {ELBOWS}, got {self.elbow!r}')
        if self.integrator not in INTEGRATORS:
            raise LeaderConfigError(f'integrator must be one of {INTEGRATORS}, got '
                                    f'{self.integrator!r}')
        d = self.publish_decimation
        if isinstance(d, bool) or not isinstance(d, int) or d < 1:
            raise LeaderConfigError(f'publish_decimation must be an integer >= 1, got {d!r}')
        _check_num(self, 'tool_rate_hz', nonneg=True,
                   upper=1.0 / (self.dt_s * self.publish_decimation))
        for name in ('teleop_timeout_s', 'teleop_max_linear_mps', 'teleop_max_angular_radps'):
            _check_num(self, name, positive=True)
        try:
            self.dynamics_config()
        except DynamicsError as exc:
            raise LeaderConfigError(str(exc)) from exc
        for name in ('viscous_nm_s_per_rad', 'coulomb_nm'):
            object.__setattr__(self, name, tuple(float(x) for x in getattr(self, name)))

    def dynamics_config(self) -> DynamicsConfig:
        """The arm's DynamicsConfig."""
        return DynamicsConfig(
            integrator=self.integrator, viscous_nm_s_per_rad=tuple(self.viscous_nm_s_per_rad),
            coulomb_nm=tuple(self.coulomb_nm),
            coulomb_smoothing_radps=self.coulomb_smoothing_radps,
            limit_stop_omega_radps=self.limit_stop_omega_radps,
            limit_stop_damping_ratio=self.limit_stop_damping_ratio,
            effort_scale=self.effort_scale)

    def tool_every(self) -> int:
        """Publications per tool-topic message (tool_rate_hz; 0: the tool topics are off)."""
        if self.tool_rate_hz == 0.0:
            return 0
        return max(1, round(1.0 / (self.tool_rate_hz * self.dt_s * self.publish_decimation)))

    def teleop_config(self) -> TeleopConfig:
        """The teleop limits, with this config's teleop_* overrides."""
        return TeleopConfig(timeout_s=self.teleop_timeout_s,
                            max_linear_mps=self.teleop_max_linear_mps,
                            max_angular_radps=self.teleop_max_angular_radps)

    @classmethod
    def from_dict(cls, d: dict | None, where: str = 'leader') -> LeaderConfig:
        """Build from a mapping of field names (an unknown key is an error naming it)."""
        d = dict(d or {})
        names = {f.name for f in fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise LeaderConfigError(f'{where}.{bad[0]} is not a LeaderConfig field '
                                    f'(known: {", ".join(sorted(names))})')
        for key in ('viscous_nm_s_per_rad', 'coulomb_nm'):
            if isinstance(d.get(key), list):
                d[key] = tuple(d[key])
        try:
            return cls(**d)
        except LeaderConfigError as exc:
            raise LeaderConfigError(f'{where}.{exc}') from exc

    def with_scenario(self, leader: dict | None) -> LeaderConfig:
        """This config with a scenario's `leader:` section applied.

        `leader.config` overrides fields by name, `leader.initial` (elbow_up | elbow_down |
        any) sets `elbow`; `leader.path` is read by `paths_from_config`.

        Raises:
            LeaderConfigError: an unknown key or bad value, named (e.g. leader.config.kd).
        """
        leader = dict(leader or {})
        bad = sorted(set(leader) - {'path', 'config', 'initial'})
        if bad:
            raise LeaderConfigError(f'leader.{bad[0]} is not a leader key (path, config, '
                                    f'initial)')
        over = leader.get('config') or {}
        if not isinstance(over, dict):
            raise LeaderConfigError(f'leader.config must be a mapping, got {over!r}')
        merged = {f.name: getattr(self, f.name) for f in fields(self)}
        names = set(merged)
        unknown = sorted(set(over) - names)
        if unknown:
            raise LeaderConfigError(f'leader.config.{unknown[0]} is not a LeaderConfig field')
        merged.update(over)
        if 'initial' in leader:
            elbows = {'elbow_up': 'up', 'elbow_down': 'down', 'any': 'any'}
            if leader['initial'] not in elbows:
                raise LeaderConfigError(f'leader.initial must be one of {sorted(elbows)}, '
                                        f'got {leader["initial"]!r}')
            merged['elbow'] = elbows[leader['initial']]
        return LeaderConfig.from_dict(merged, where='leader.config')

    @classmethod
    def from_params_file(cls, path: str | Path, node: str = 'leader_teleop') -> LeaderConfig:
        """Read `<node>: ros__parameters:` (merged over `/**:`) of a ROS params file."""
        known = {f.name for f in fields(cls)}
        return cls.from_dict(read_params_file(path, node, known), where=f'{path}:{node}')


def read_params_file(path: str | Path, node: str,
                     known: set[str] | None = None) -> dict[str, Any]:
    """The ros__parameters of `node` (cell.core.params_file), errors as LeaderConfigError."""
    return _read_params_file(path, node, known, error=LeaderConfigError)

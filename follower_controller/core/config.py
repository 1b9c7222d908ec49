"""Settings of the follower controller: one frozen dataclass, validated once, here.

The node declares one ROS parameter per field (same name, same type) and builds the config
with `ControllerConfig.from_dict`; offline tools read `config/follower_controller.yaml`
with `ControllerConfig.from_params_file`. Units are in the field names (STYLE.md).

Gains are scalars (thesis 6.17: the projection proof needs k_p I, k_d I), and the
orientation gains follow (5.18): Φ̈_e = -k_do Φ̇_e - k_po Φ_e.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
import math
from pathlib import Path
from typing import Any, Mapping

import yaml

from follower_controller.core.errors import ControllerConfigError

NODE_NAME = 'follower_controller'
AVOIDANCE_MODES = ('full_body', 'full_body_position', 'end_effector', 'off')
OUTPUTS = ('effort', 'position')  # what the node commands (output)
DISTANCE_BACKENDS = ('steepest_descent', 'coal')
FIELDS = ('distance', 'ttc')
GAMMA_MODES = ('off', 'velocity', 'full')
# Parameters every ROS node may carry; they are not controller settings.
_ROS_KEYS = frozenset({'use_sim_time', 'qos_overrides', 'start_type_description_service'})


@dataclass(frozen=True)
class ControllerConfig:
    """All controller settings (thesis ch. 5-6, DESIGN.md section 3).

    Attributes:
        kp_per_s2: position stiffness k_p [1/s^2] (5.11, scalar by 6.17).
        kd_per_s: position damping k_d [1/s].
        kpo_per_s2: orientation stiffness k_po [1/s^2] (5.18).
        kdo_per_s: orientation damping k_do [1/s].
        dls_damping: the damping constant k of the damped least-squares inverse
            J⁺ = Jᵀ(JJᵀ + k I)⁻¹ (thesis ch. 7: "damping constant 10⁻³"), the same name and
            meaning as the leader's (`leader_sim.core.config.LeaderConfig.dls_damping`):
            k = λ² of the usual (JJᵀ + λ²I), λ ≈ 0.032; the largest gain of J⁺ along a
            vanishing singular value is 1/(2√k) ≈ 16 [units of JJᵀ].
        rpy_singularity_damping: λ_B of the damped B⁻¹(Φ_e) near θ_e = ±π/2: 1/cos θ is
            replaced by cos θ / max(cos² θ, λ_B²) (6.28), exact for |cos θ_e| ≥ λ_B.
        position_error_max_m: the PD feedback sees e saturated to this norm [m].
        velocity_error_max_mps: the PD feedback sees ė saturated to this norm [m/s].
        orientation_error_max_rad: the PD feedback sees Φ_e saturated to this norm [rad].
            At most k_do ω_max / k_po (0.4 rad with the defaults): then the saturated damping
            k_do ω_max still meets the saturated pull k_po Φ_max, so a large error closes at
            ω_max = angular_velocity_error_max_radps at most. At 0.6 rad the pull (240) beat
            the damping (160), nothing but the joint speed bounds held the wrist, and a
            follower released from its joint limits turned its tool 0.62 rad in 0.1 s
            toward the reference (stress seed 18).
        angular_velocity_error_max_radps: the PD feedback sees Φ̇_e saturated [rad/s].
        linear_accel_max_mps2: norm limit of the tracking part of U_p (without W_p) [m/s^2].
        angular_accel_max_radps2: norm limit of the tracking part of U_o [rad/s^2].
        ramp_time_s: minimum duration of the ramp-in from the current pose to the
            reference at start and after a stale reference resumes; 0 disables it [s].
        ramp_accel_max_mps2: the ramp lasts long enough that its offset acceleration stays
            below this [m/s^2].
        ramp_angular_accel_max_radps2: same for the orientation offset [rad/s^2].
        torque_limit_scale: torques are clipped at this fraction of the URDF effort limits.
        friction_viscous_nm_s_per_rad: identified viscous joint friction b, fed forward as
            tau += b q̇ (a computed-torque controller carries its friction model; without it
            the plant's wrist friction alone costs ~7 mrad of orientation error) [N m s/rad].
        avoidance: which capsules the obstacles of the camera push, and how:
            'full_body' (every capsule, forces mapped by 5.33 onto position and
            orientation, thesis 6.9/7.4/7.5); 'full_body_position' (every capsule, but the
            mapped force acts on the tool position only, W = [W_p; 0], orientation
            unaffected); 'end_effector' (thesis 6.2-6.5, 7.2/7.3: only the capsules of the
            tool body, the links after the last joint, see the obstacles, W_p = Σ F
            (5.19), W_o = 0); 'off'. The leader arm and the self pairs act on every
            capsule in every mode but 'off' (robot-robot safety is not the camera's).
        distance_backend: obstacle distance backend: 'steepest_descent' (thesis 4.15/4.32)
            or 'coal' (GJK/EPA).
        field_default: repulsion field of obstacles without an explicit choice: 'distance'
            (5.1) or 'ttc' (5.3-5.4).
        leader_field: repulsion field used for the leader arm's capsules.
        rho0_m: influence distance ρ₀ of the distance field (5.1) [m].
        eta_distance_m4ps2: gain η of the distance field; F = η(1/d - 1/ρ₀)/d² [m^4/s^2].
        ttc0_s: threshold T₀ of the time-to-collision field (5.4) [s].
        eta_ttc_m_s: gain η of the TTC field; F = η(1/T_c - 1/T₀)/T_c² [m s].
        ttc_guard_rho0_m: a distance field with this ρ₀ (and eta_distance_m4ps2) backs up the
            TTC field close to the surface (noise in ḋ); 0 disables it [m].
        ttc_influence_m: broad-phase range of TTC obstacles (T₀ times the largest closing
            speed expected) [m].
        repulsion_max_mps2: norm limit of one pair's repulsion and of W_p [m/s^2]. It must
            exceed the sync law's largest pull, kp position_error_max + kd
            velocity_error_max (180 m/s² by default), with margin: mapped onto a link point
            far from the tool, a clipped repulsion lost to it (200 m/s²: a moving sphere
            pushed the forearm 28 mm deep in spheres_full_body_elbow_down; 500: 53 mm clear).
        repulsion_angular_max_radps2: norm limit of the mapped torque W_o [rad/s^2].
        self_collision: avoid non-adjacent capsule pairs (6.11, full-body mode).
        self_rho0_m: ρ₀ of the self-collision distance field [m].
        self_eta_m4ps2: η of the self-collision distance field [m^4/s^2].
        leader_avoidance: treat the leader arm's capsules as obstacles.
        joint_limit_avoidance: joint-limit repulsion (6.98) added to q̈.
        joint_limit_rho0_rad: ρ₀ of the joint-limit repulsion [rad].
        joint_limit_eta_rad3ps2: η of the joint-limit repulsion [rad^3/s^2].
        joint_limit_accel_max_radps2: per-joint limit of that repulsion [rad/s^2].
        gamma_mode: feed-forward γ/β of (6.47/6.54, 6.93): 'off', 'velocity' (no Ë term,
            as the thesis runs 7.3) or 'full'.
        normal_filter_tau_s: time constant of the low-pass on the finite-difference
            derivatives of the contact projector [s].
        gamma_max_mps2: norm limit of γ [m/s^2] (and of β in [rad/s^2]).
        contact_force_min_mps2: a contact (obstacle, leader or self group) is active when
            its mapped force exceeds this [m/s^2].
        contact_merge_angle_rad: contact normals closer than this angle count as one
            constraint direction (6.10: parallel forces remove one DOF) [rad].
        tracker_velocity_tau_s: time constant of the obstacle velocity filter [s].
        tracker_timeout_s: an obstacle unseen for this long is forgotten [s].
        tracker_max_extrapolation_s: latency compensation extrapolates at most this [s].
        tracker_max_speed_mps: estimated obstacle speeds are clipped to this [m/s].
        leader_timeout_s: the node declares the leader reference stale after this [s].
        joint_safety: keep the commanded joint accelerations within the robot's limits
            (`follower_controller.core.joint_limits`): when the thesis law asks for more,
            the sync part of q̈ is scaled down first, then the avoidance part, toward a
            joint-space brake; the follower slows or holds instead of diverging.
        joint_accel_max_radps2: the joint accelerations the controller commands at most
            [rad/s^2] (A1..A6).
        joint_speed_fraction: the controller keeps |q̇| below this fraction of the URDF
            velocity limits (the plant stops the robot above them, as a KRC does).
        joint_velocity_horizon_s: time over which the speed bound is approached [s].
        joint_limit_margin_rad: the controller stops this far before the URDF position
            limits [rad].
        joint_brake_fraction: fraction of joint_accel_max_radps2 the position bound keeps in
            reserve to brake before a position limit (the joint can always stop in time).
        joint_brake_time_s: time constant of the joint-space brake the scaling falls back
            to [s].
        clearance_guard: keep every pair within range closing no faster than it can still
            stop before clearance_guard_margin_m (`joint_limits.clearance_guard`, with
            joint_safety): the velocity damper that outranks the synchronization.
        clearance_guard_margin_m: the capsule clearance the guard stops at [m].
        clearance_guard_decel_mps2: the deceleration along the normal the guard keeps in
            reserve for that stop [m/s^2].
        clearance_guard_horizon_s: time over which the guard's speed bound is approached [s].
        lookahead: plan detours over the obstacles' predicted motion and evade along one when
            the reference's path is predicted to close within lookahead_enter_m
            (`follower_controller.core.lookahead`).
        lookahead_enter_m: predicted capsule clearance below which a detour is searched [m].
        output: what the node commands: 'effort' (τ on follower/effort_command) or 'position'
            (`follower_controller.core.position_output`: the law on a reference model, its
            setpoints on follower/position_controller/commands every position_cycle_s).
        position_cycle_s: the robot's command cycle in position output [s] (RSI: 0.004).
        position_resync_tolerance_rad: the reference model restarts from the measured joints
            when they are further than this from where the robot should be [rad].
        position_servo_delay_cycles: the robot's dead time before it interpolates towards a
            setpoint [cycles] (as identified on the robot: the expected robot state).
        position_servo_bandwidth_hz: the robot's position loop natural frequency [Hz].
        position_servo_damping: the robot's position loop damping ratio [-].
    """

    kp_per_s2: float = 400.0
    kd_per_s: float = 40.0
    kpo_per_s2: float = 400.0
    kdo_per_s: float = 40.0
    dls_damping: float = 1.0e-3
    rpy_singularity_damping: float = 0.03
    position_error_max_m: float = 0.25
    velocity_error_max_mps: float = 2.0
    orientation_error_max_rad: float = 0.4
    angular_velocity_error_max_radps: float = 4.0
    linear_accel_max_mps2: float = 100.0
    angular_accel_max_radps2: float = 200.0
    ramp_time_s: float = 0.5
    ramp_accel_max_mps2: float = 2.0
    ramp_angular_accel_max_radps2: float = 4.0
    torque_limit_scale: float = 1.0
    friction_viscous_nm_s_per_rad: tuple[float, ...] = (4.0, 4.0, 2.0, 0.2, 0.2, 0.02)
    avoidance: str = 'full_body'
    distance_backend: str = 'steepest_descent'
    field_default: str = 'distance'
    leader_field: str = 'distance'
    rho0_m: float = 0.18
    eta_distance_m4ps2: float = 0.2
    ttc0_s: float = 0.5
    eta_ttc_m_s: float = 0.5
    ttc_guard_rho0_m: float = 0.04
    ttc_influence_m: float = 1.0
    repulsion_max_mps2: float = 500.0
    repulsion_angular_max_radps2: float = 200.0
    self_collision: bool = True
    self_rho0_m: float = 0.08
    self_eta_m4ps2: float = 0.02
    leader_avoidance: bool = True
    joint_limit_avoidance: bool = True
    joint_limit_rho0_rad: float = 0.15
    joint_limit_eta_rad3ps2: float = 0.01
    joint_limit_accel_max_radps2: float = 100.0
    gamma_mode: str = 'velocity'
    normal_filter_tau_s: float = 0.005
    gamma_max_mps2: float = 50.0
    contact_force_min_mps2: float = 1.0e-3
    contact_merge_angle_rad: float = 0.2
    tracker_velocity_tau_s: float = 0.05
    tracker_timeout_s: float = 0.5
    tracker_max_extrapolation_s: float = 0.15
    tracker_max_speed_mps: float = 10.0
    leader_timeout_s: float = 0.05
    joint_safety: bool = True
    joint_accel_max_radps2: tuple[float, ...] = (20.0, 20.0, 25.0, 40.0, 40.0, 60.0)
    joint_speed_fraction: float = 0.9
    joint_velocity_horizon_s: float = 0.02
    joint_limit_margin_rad: float = 0.02
    joint_brake_fraction: float = 0.5
    joint_brake_time_s: float = 0.1
    clearance_guard: bool = True
    clearance_guard_margin_m: float = 0.01
    clearance_guard_decel_mps2: float = 5.0
    clearance_guard_horizon_s: float = 0.005
    lookahead: bool = False
    lookahead_enter_m: float = 0.03
    output: str = 'effort'
    position_cycle_s: float = 0.004
    position_resync_tolerance_rad: float = 0.05
    position_servo_delay_cycles: int = 1
    position_servo_bandwidth_hz: float = 10.0
    position_servo_damping: float = 1.0

    def __post_init__(self) -> None:
        """Check every field; the error names the first bad one."""
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ('float', float):
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ControllerConfigError(f.name, value, 'must be a number')
                if not math.isfinite(value):
                    raise ControllerConfigError(f.name, value, 'must be finite')
                object.__setattr__(self, f.name, float(value))
            elif f.type in ('bool', bool):
                if not isinstance(value, bool):
                    raise ControllerConfigError(f.name, value, 'must be true or false')
            elif f.type in ('str', str) and not isinstance(value, str):
                raise ControllerConfigError(f.name, value, 'must be a string')
        positive = ('kp_per_s2', 'kd_per_s', 'kpo_per_s2', 'kdo_per_s', 'dls_damping',
                    'rpy_singularity_damping', 'position_error_max_m',
                    'velocity_error_max_mps', 'orientation_error_max_rad',
                    'angular_velocity_error_max_radps', 'linear_accel_max_mps2',
                    'angular_accel_max_radps2', 'ramp_accel_max_mps2',
                    'ramp_angular_accel_max_radps2', 'torque_limit_scale', 'rho0_m',
                    'eta_distance_m4ps2', 'ttc0_s', 'eta_ttc_m_s', 'ttc_influence_m',
                    'repulsion_max_mps2', 'repulsion_angular_max_radps2', 'self_rho0_m',
                    'self_eta_m4ps2', 'joint_limit_rho0_rad', 'joint_limit_eta_rad3ps2',
                    'joint_limit_accel_max_radps2', 'normal_filter_tau_s', 'gamma_max_mps2',
                    'contact_force_min_mps2', 'tracker_velocity_tau_s', 'tracker_timeout_s',
                    'leader_timeout_s', 'tracker_max_speed_mps', 'joint_speed_fraction',
                    'joint_velocity_horizon_s', 'joint_brake_fraction', 'joint_brake_time_s',
                    'clearance_guard_decel_mps2', 'clearance_guard_horizon_s',
                    'position_cycle_s', 'position_resync_tolerance_rad',
                    'position_servo_bandwidth_hz', 'position_servo_damping')
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ControllerConfigError(name, getattr(self, name), 'must be > 0')
        for name in ('ramp_time_s', 'ttc_guard_rho0_m', 'tracker_max_extrapolation_s',
                     'joint_limit_margin_rad', 'clearance_guard_margin_m'):
            if getattr(self, name) < 0.0:
                raise ControllerConfigError(name, getattr(self, name), 'must be >= 0')
        try:
            fr = tuple(float(x) for x in self.friction_viscous_nm_s_per_rad)
        except (TypeError, ValueError):
            fr = ()
        if len(fr) != 6 or not all(math.isfinite(x) and x >= 0.0 for x in fr):
            raise ControllerConfigError('friction_viscous_nm_s_per_rad',
                                        self.friction_viscous_nm_s_per_rad,
                                        'must be 6 finite numbers >= 0')
        object.__setattr__(self, 'friction_viscous_nm_s_per_rad', fr)
        try:
            am = tuple(float(x) for x in self.joint_accel_max_radps2)
        except (TypeError, ValueError):
            am = ()
        if len(am) != 6 or not all(math.isfinite(x) and x > 0.0 for x in am):
            raise ControllerConfigError('joint_accel_max_radps2', self.joint_accel_max_radps2,
                                        'must be 6 finite numbers > 0')
        object.__setattr__(self, 'joint_accel_max_radps2', am)
        if self.position_cycle_s > 0.1:
            raise ControllerConfigError('position_cycle_s', self.position_cycle_s,
                                        'must be in (0, 0.1] s')
        d = self.position_servo_delay_cycles
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not (
                float(d).is_integer() and 0 <= d <= 10):
            raise ControllerConfigError('position_servo_delay_cycles', d,
                                        'must be a whole number of cycles in [0, 10]')
        object.__setattr__(self, 'position_servo_delay_cycles', int(d))
        for name in ('joint_speed_fraction', 'joint_brake_fraction'):
            if getattr(self, name) > 1.0:
                raise ControllerConfigError(name, getattr(self, name), 'must be in (0, 1]')
        if self.torque_limit_scale > 1.0:
            raise ControllerConfigError('torque_limit_scale', self.torque_limit_scale,
                                        'must be in (0, 1] (fraction of the URDF limits)')
        if not 0.0 < self.contact_merge_angle_rad < math.pi / 2:
            raise ControllerConfigError('contact_merge_angle_rad', self.contact_merge_angle_rad,
                                        'must be in (0, pi/2)')
        if self.ttc_guard_rho0_m >= self.rho0_m:
            raise ControllerConfigError('ttc_guard_rho0_m', self.ttc_guard_rho0_m,
                                        f'must be below rho0_m = {self.rho0_m}')
        choices = {'avoidance': AVOIDANCE_MODES, 'distance_backend': DISTANCE_BACKENDS,
                   'field_default': FIELDS, 'leader_field': FIELDS, 'gamma_mode': GAMMA_MODES,
                   'output': OUTPUTS}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ControllerConfigError(name, getattr(self, name),
                                            f'must be one of {", ".join(allowed)}')

    # -- construction -----------------------------------------------------------------------

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all settings, in declaration order (one ROS parameter each)."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None = None,
                  **overrides: Any) -> ControllerConfig:
        """Build a config from a mapping of field values, then keyword overrides.

        Raises:
            ControllerConfigError: an unknown key (typo) or a bad value, named.
        """
        merged = dict(values or {})
        merged.update(overrides)
        known = set(cls.field_names())
        for key in merged:
            if key not in known and key not in _ROS_KEYS:
                raise ControllerConfigError(key, merged[key], 'is not a controller setting')
        return cls(**{k: v for k, v in merged.items() if k in known})

    @classmethod
    def from_params_file(cls, path: str | Path, *, node_name: str = NODE_NAME,
                         **overrides: Any) -> ControllerConfig:
        """Read a ROS 2 params file (``<node>: ros__parameters: ...``; ``/**`` merged first).

        Args:
            path: the YAML params file.
            node_name: the node section to read (with or without a leading namespace).
            **overrides: field values that win over the file.

        Raises:
            ControllerConfigError: unreadable file, missing section or a bad field.
        """
        try:
            with open(path, encoding='utf-8') as f:
                doc = yaml.safe_load(f)
        except (OSError, yaml.YAMLError) as exc:
            raise ControllerConfigError('<file>', str(path), f'cannot read: {exc}') from exc
        if not isinstance(doc, dict):
            raise ControllerConfigError('<file>', str(path), 'top level must be a mapping')
        values: dict[str, Any] = {}
        found = False
        for key in ('/**', '**'):
            values.update(_section(doc, key, path))
            found = found or key in doc  # a per-node file keyed /** (config/*.yaml)
        for key, section in doc.items():
            if str(key).strip('/').split('/')[-1] == node_name:
                values.update(_section(doc, key, path))
                found = True
        if not found:
            raise ControllerConfigError('<file>', str(path),
                                        f'has no "/**:" or "{node_name}:" ros__parameters section')
        return cls.from_dict(values, **overrides)

    def to_dict(self) -> dict[str, Any]:
        """All fields as a plain dict (e.g. to declare the node's parameters)."""
        return {name: getattr(self, name) for name in self.field_names()}


def _section(doc: dict, key: Any, path: str | Path) -> dict[str, Any]:
    if key not in doc:
        return {}
    sec = doc[key]
    if not isinstance(sec, dict) or not isinstance(sec.get('ros__parameters', {}), dict):
        raise ControllerConfigError('<file>', str(path),
                                    f'section {key!r} must hold a ros__parameters mapping')
    return dict(sec.get('ros__parameters') or {})

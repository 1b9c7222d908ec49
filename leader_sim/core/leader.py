"""The simulated leader arm: a KR16 with a deliberately soft PD following an operator path.

Thesis ch. 7: "the leader is fitted with a badly tuned PD controller such that we can see
that the follower is actually tracking the leader". The leader is a KR16 (the RobotModel
of the cell's leader placement) integrated by `cell.core.dynamics` (ABA, friction,
saturation, limit stops), driven by a task-space resolved-acceleration PD:

    U_p = f ẍ_d + k_p e_p + k_d (ẋ_d − ẋ),       e_p = p_d − p
    U_o = f α_d + k_po e_o + k_do (ω_d − ω),     e_o = log(R_d Rᵀ) (world rotation vector)
    τ   = M (J⁺ (U − J̇q̇) − k_j q̇) + h − τ_f(q̇),   J⁺ = Jᵀ (J Jᵀ + λ I)⁻¹

(−τ_f: the arm's own viscous/Coulomb friction compensated, LeaderConfig.
friction_compensation; the PD is soft, not the model.)

Task space rather than joint PD via IK: no IK branch switching along the path and no blow
up of the IK joint velocities near the singular poses the thesis paths pass through (7.1);
the damped least-squares inverse (λ = 1e-3, ch. 7) keeps τ finite there. With f = 0 (the
default) the error obeys ë + k_d ė + k_p e = ẍ_d, so the leader lags its path by about
|ẍ_d| / |k_p − ω² + i k_d ω| at path frequency ω: a few cm for the default figure eight with
k_p = 16 /s², k_d = 5 /s — visible, bounded, and it converges when the path holds still.

The leader starts at rest at the thesis IK solution (elbow choice of LeaderConfig) of the
path's initial pose, so the initial error is zero.

`step(t, dt)` returns the state *at t* — joint positions, velocities and the motor torque
applied over [t, t + dt] — and the actual tool ToolState at t: pose, twist J q̇ and
acceleration J q̈ + J̇q̇ with q̈ the ABA acceleration under that torque; then it integrates
to t + dt. This is what the leader publishes on leader/joint_states, leader/state (q, q̇, q̈
and the torque, from which `cell.core.tool_kinematics.ToolKinematics` derives that tool state
bit for bit) and, at a
display rate, leader/ee_*.

A step is one call into C++ (`cell.core._pin_dynamics.Arm.leader_step`): the model update,
the errors, the control law above (J⁺ by a Cholesky factorisation of J Jᵀ + λ I), the
integrator step of `cell.core.dynamics` and the tool state; the only implementation of the
law. Its oracle is a numpy transcription of these equations, test/leader_reference.py
(test_leader.py compares them tick by tick within rounding). A step costs ~13 µs median
(bench/bench_plant.py, 2 shared cores), most of it the integrator's 4 ABA evaluations and
computeAllTerms, a few µs the path's state.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

import numpy as np

from cell.core.dynamics import RigidBodyDynamics
from cell.core.initial_pose import initial_configuration
from cell.core.robot import RobotModel
from cell.core.sync_reference import ToolState
from cell.core.tool_kinematics import ToolKinematics
from cell.core.transforms import pose as make_pose
from leader_sim.core.config import LeaderConfig
from leader_sim.core.errors import LeaderSimError

_new = tuple.__new__  # NamedTuples without their Python __new__


class PathLike(Protocol):
    """Anything with a ToolState at time t (ToolPath, TwistTeleop)."""

    def state(self, t_s: float) -> ToolState:
        """Ideal tool state at t_s [s]."""
        ...


class LeaderStep(NamedTuple):
    """Leader state at t_s (before integrating to t_s + dt).

    Attributes:
        t_s: time [s].
        q: joint positions [rad].
        v: joint velocities [rad/s].
        effort_nm: motor torque applied over [t, t + dt] (saturated) [N m].
        tool: actual tool state (world): pose, J q̇, J q̈ + J̇q̇.
        reference: the path's ideal tool state at t_s.
        saturated: (6,) bool, joints at their effort limit.
        position_error_m: |p_d − p| [m].
        rotation_error_rad: |log(R_d Rᵀ)| [rad].
        qdd: joint accelerations over [t, t + dt] (the step's q̈ at the start) [rad/s²]:
            with q and v, what `ToolKinematics.tool` derives ``tool`` from, bit for bit.
    """

    t_s: float
    q: np.ndarray
    v: np.ndarray
    effort_nm: np.ndarray
    tool: ToolState
    reference: ToolState
    saturated: np.ndarray
    position_error_m: float
    rotation_error_rad: float
    qdd: np.ndarray


class LeaderArm:
    """A KR16 following an operator path with a soft task-space PD (module docstring).

    Args:
        robot: the leader's RobotModel (cell leader placement; ee frame = the path's frame,
            tool0 in config/cell.yaml). A payload of config.payload_kg is added to it.
        path: the operator path (ToolPath or TwistTeleop).
        config: gains, dynamics, initial elbow.
        t0_s: start time [s].
        q0: initial joint positions [rad] (default: thesis IK of the path pose at t0_s).
    """

    def __init__(self, robot: RobotModel, path: PathLike, config: LeaderConfig | None = None,
                 *, t0_s: float = 0.0, q0: np.ndarray | None = None) -> None:
        self.config = config if config is not None else LeaderConfig()
        self.robot = robot
        self.path = path
        cfg = self.config
        if cfg.payload_kg > 0.0:
            robot.add_payload(cfg.payload_kg, np.array([0.258, 0.0, 0.0]))
        if q0 is None:
            s0 = path.state(t0_s)
            q0 = initial_configuration(robot, make_pose(s0.position, s0.rotation),
                                       elbow=cfg.elbow, name='leader initial pose').q
        self.dynamics = RigidBodyDynamics(robot, cfg.dynamics_config(), q0=q0)
        self.t_s = float(t0_s)
        self.steps = 0
        self.saturated_steps = 0
        kp = np.array([cfg.kp_pos_per_s2] * 3 + [cfg.kp_rot_per_s2] * 3)
        kd = np.array([cfg.kd_pos_per_s] * 3 + [cfg.kd_rot_per_s] * 3)
        # The gains of Arm.leader_step (_pin_dynamics.cpp): k_p (6), k_d (6), f, max linear
        # accel, max angular accel, λ, k_j, friction compensation on (> 0), 0.
        self._gains = np.concatenate((kp, kd, [
            cfg.accel_feedforward, cfg.max_accel_mps2, cfg.max_angular_accel_radps2,
            cfg.dls_damping, cfg.joint_damping_per_s, float(bool(cfg.friction_compensation)),
            0.0]))

    def step(self, t_s: float, dt_s: float | None = None) -> LeaderStep:
        """Control at t_s, return the state at t_s, integrate to t_s + dt_s (module doc).

        Raises:
            LeaderSimError: non-finite time or step.
            DynamicsError: the torque or the integrated state is not finite
                (`RigidBodyDynamics.step`).
        """
        dt = self.config.dt_s if dt_s is None else float(dt_s)
        if not (math.isfinite(t_s) and dt > 0.0):
            raise LeaderSimError(f'step needs a finite t_s and dt_s > 0, got {t_s!r}, {dt!r}')
        ref = self.path.state(t_s)
        dyn = self.dynamics
        # q and v are the state's arrays, which the step replaces (by q_new, v_new) and never
        # writes into; the tool state's fields are views of one block of rows
        arm, q, v, P, rk4 = dyn.native_inputs(dt)
        code, tau_m, sat, q_new, v_new, fields, n_p, n_o, qdd = arm.leader_step(
            ref, self._gains, q, v, P, dt, rk4)
        dyn.end_native_step(code, tau_m, tau_m, dt, q_new, v_new)
        tool = _new(ToolState, fields)
        t = float(t_s)
        self.t_s = t + dt
        self.steps += 1
        if True in sat.tolist():
            self.saturated_steps += 1
        return _new(LeaderStep, (t, q, v, tau_m, tool, ref, sat, n_p, n_o, qdd))

    def tool_state(self, q: np.ndarray, v: np.ndarray, qdd: np.ndarray) -> ToolState:
        """Tool state of the arm at (q, q̇, q̈): pose, J q̇, J q̈ + J̇q̇ (`ToolKinematics`)."""
        kin = getattr(self, '_kinematics', None)
        if kin is None:
            kin = self._kinematics = ToolKinematics(self.robot)
        return kin.tool(np.asarray(q, float), np.asarray(v, float), np.asarray(qdd, float))

"""LeaderArm.step in numpy: the oracle of the C++ leader step (`_pin_dynamics.Arm.leader_step`).

The law of the module docstring of leader_sim/core/leader.py, written down again from it
with Pinocchio's Python calls and numpy (`np.linalg.solve` for the damped least-squares
inverse, where the C++ factorises by Cholesky):

    e_p = p_d − p,                 e_o = log(R_d Rᵀ)
    U_p = f ẍ_d + k_p e_p + k_d (ẋ_d − ẋ),    scaled down to |U_p| ≤ max linear accel
    U_o = f α_d + k_po e_o + k_do (ω_d − ω),   scaled down to |U_o| ≤ max angular accel
    τ   = M (Jᵀ (J Jᵀ + λ I)⁻¹ (U − J̇q̇) − k_j q̇) + h − τ_f(q̇)   (− τ_f: compensating)

then the integrator step under τ (test/dynamics_reference.py) and the tool state at t:
p, R, J q̇, J q̈ + J̇q̇ with q̈ the step's acceleration at its start. `tolerances` bounds the
rounding by which the C++ step may differ (derived in its docstring).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

import dynamics_reference as dr

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class Kinematics(NamedTuple):
    """The end-effector frame at (q, q̇): pose, J, J̇q̇ (classical), J q̇; M and h."""

    p: np.ndarray
    R: np.ndarray
    J: np.ndarray
    dJdq: np.ndarray
    twist: np.ndarray
    M: np.ndarray
    h: np.ndarray


class Control(NamedTuple):
    """The law's torque τ and its pieces (for the tolerances)."""

    tau: np.ndarray
    e_p: np.ndarray
    e_o: np.ndarray
    U: np.ndarray
    terms: np.ndarray  # per component of U: the sum of the magnitudes of its terms
    y: np.ndarray  # (J Jᵀ + λ I)⁻¹ (U − J̇q̇)
    A: np.ndarray  # J Jᵀ + λ I
    qdd: np.ndarray  # Jᵀ y − k_j q̇
    tau_f: np.ndarray  # the friction compensated (zeros when not)


def kinematics(model: pin.Model, frame: str, q: np.ndarray, v: np.ndarray) -> Kinematics:
    """Pinocchio's Python calls at (q, q̇) for the frame `frame`."""
    data = model.createData()
    fid = model.getFrameId(frame)
    pin.computeAllTerms(model, data, q, v)
    pin.updateFramePlacement(model, data, fid)
    J = pin.getFrameJacobian(model, data, fid, LWA).copy()
    pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
    dJdq = pin.getFrameClassicalAcceleration(model, data, fid, LWA).vector.copy()
    T = data.oMf[fid]
    M = np.triu(data.M) + np.triu(data.M, 1).T
    return Kinematics(T.translation.copy(), T.rotation.copy(), J, dJdq, J @ v, M,
                      data.nle.copy())


def _clip_norm(u: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(u))
    return u * (limit / n) if n > limit else u


def control(cfg, params: dr.Params, kin: Kinematics, ref, v: np.ndarray) -> Control:
    """The law's torque at the kinematics `kin` towards the path state `ref` (a ToolState).

    `cfg` is the LeaderConfig, `params` the integrator's (for τ_f).
    """
    e_p = ref.position - kin.p
    e_o = pin.log3(ref.rotation @ kin.R.T)
    f = cfg.accel_feedforward
    kp = np.array([cfg.kp_pos_per_s2] * 3 + [cfg.kp_rot_per_s2] * 3)
    kd = np.array([cfg.kd_pos_per_s] * 3 + [cfg.kd_rot_per_s] * 3)
    e = np.concatenate((e_p, e_o))
    x_d = np.concatenate((ref.linear_velocity, ref.angular_velocity))
    a_d = np.concatenate((ref.linear_acceleration, ref.angular_acceleration))
    U = f * a_d + kp * e + kd * (x_d - kin.twist)
    terms = np.abs(f * a_d) + np.abs(kp * e) + np.abs(kd) * (np.abs(x_d) + np.abs(kin.twist))
    U = np.concatenate((_clip_norm(U[:3], cfg.max_accel_mps2),
                        _clip_norm(U[3:], cfg.max_angular_accel_radps2)))
    A = kin.J @ kin.J.T + cfg.dls_damping * np.eye(6)
    y = np.linalg.solve(A, U - kin.dJdq)
    qdd = kin.J.T @ y - cfg.joint_damping_per_s * v
    tau_f = dr.friction(params, v) if cfg.friction_compensation else np.zeros_like(v)
    tau = kin.M @ qdd + kin.h - tau_f
    return Control(tau, e_p, e_o, U, terms + np.abs(kin.dJdq), y, A, qdd, tau_f)


class LeaderOracle(NamedTuple):
    """The oracle's step from (q, q̇) at t.

    The law, its kinematics, the integrator step under the C++ step's applied torque, the
    tool state (p, R, v, ω, a, α) and q̇.
    """

    control: Control
    kin: Kinematics
    step: dr.Step
    tool: tuple[np.ndarray, ...]
    v: np.ndarray


def leader_step(robot, cfg, params: dr.Params, ref, q: np.ndarray, v: np.ndarray,
                dt: float, tau_applied: np.ndarray) -> LeaderOracle:
    """The oracle of one LeaderArm.step from (q, q̇) towards `ref`.

    The integrator step runs under `tau_applied` (the C++ step's saturated torque), so that
    its comparison does not carry the law's rounding; the law's own τ is compared with that
    torque separately (`tolerances`).
    """
    kin = kinematics(robot.model, robot.ee_frame, q, v)
    law = control(cfg, params, kin, ref, v)
    step = dr.step(robot.model, params, q, v, tau_applied, dt)
    acc = kin.J @ step.qdd + kin.dJdq
    tool = (kin.p, kin.R, kin.twist[:3], kin.twist[3:], acc[:3], acc[3:])
    return LeaderOracle(law, kin, step, tool, v)


def tolerances(o: LeaderOracle, step_tol: dict[str, float]) -> dict[str, float]:
    """Absolute tolerances of the C++ leader step against the oracle `o` [field units].

    ROUNDINGS ε (dynamics_reference) of each quantity's scale, as there. U sums terms of
    magnitude `terms` (|f ẍ_d| + |k e| + |k_d| (|ẋ_d| + |ẋ|) + |J̇q̇|), so r = U − J̇q̇ is
    known to δr = ROUNDINGS ε |terms|; a backward-stable solve (Cholesky or LU) of
    A y = r gives y to δy = ROUNDINGS ε κ(A) |y| + |A⁻¹| δr (κ the 2-norm condition number,
    up to ~4e3 with λ = 1e-3 near the singular poses); τ = M (Jᵀ y − k_j q̇) + h − τ_f then
    carries δτ = |M| |J| δy + ROUNDINGS ε (|M| |q̈_d| + |h| + |τ_f|) (2-norms). The tool
    rows: the pose and J q̇ from the same Pinocchio functions at the same q, q̇ (ROUNDINGS ε
    of |p| + 1, of 1, of |J| |q̇|); J q̈ + J̇q̇ with q̈ within step_tol['qdd'] (the
    integrator's tolerance, dynamics_reference.tolerances): |J| of that plus ROUNDINGS ε
    (|J| |q̈| + |J̇q̇|). The error norms: ROUNDINGS ε of |p_d| + |p|, and of 1 + |e_o|.
    """
    c, k = o.control, o.kin
    tol = dr.ROUNDINGS * dr.EPS
    norm = np.linalg.norm
    Ainv = np.linalg.inv(c.A)
    dr_ = tol * norm(c.terms)
    dy = tol * np.linalg.cond(c.A) * norm(c.y) + norm(Ainv, 2) * dr_
    M2, J2 = norm(k.M, 2), norm(k.J, 2)
    dtau = M2 * J2 * dy + tol * (M2 * norm(c.qdd) + norm(k.h) + norm(c.tau_f))
    qdd = o.step.qdd
    return {'tau': dtau,
            'position': tol * (norm(k.p) + 1.0), 'rotation': tol,
            'twist': tol * J2 * norm(o.v),
            'acceleration': J2 * step_tol['qdd'] + tol * (J2 * norm(qdd) + norm(k.dJdq)),
            'position_error': tol * (norm(k.p) + norm(k.p + c.e_p)),
            'rotation_error': tol * (1.0 + norm(c.e_o))}

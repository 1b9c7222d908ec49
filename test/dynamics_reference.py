"""The integrator step of cell/core/dynamics.py in numpy: the oracle of the C++ step.

`RigidBodyDynamics.step` is one call into C++ (`cell/core/_pin_dynamics.cpp`, `Arm.step`);
this module writes the same equations down again from the module docstring of
cell/core/dynamics.py, in numpy around `pin.aba`, for the tests to compare with (within
rounding, test_pin_dynamics.py):

    M(q) q̈ + h(q, q̇) = τ_m + τ_f(q̇) + τ_s(q, q̇),   q̈ = ABA(q, q̇, τ)
    τ_m = clip(τ_cmd, −τ_max, τ_max)               (saturate on; else τ_cmd)
    τ_f = −b q̇ − τ_c tanh(q̇ / v_s)
    τ_s = −max(0, k (q − q_max) + c q̇)   above q_max,
          +max(0, k (q_min − q) − c q̇)   below q_min,   else 0

RK4 on x = (q, q̇) with τ_m held over the step: k1 = f(x), k2 = f(x + dt/2 k1),
k3 = f(x + dt/2 k2), k4 = f(x + dt k3), x' = x + dt/6 (k1 + 2 k2 + 2 k3 + k4); or
semi-implicit Euler: q̇' = q̇ + dt q̈(x), q' = q + dt q̇'.

The parameters are read from the integrator's public settings (`params_of`: its config,
the stop gains and effort limits it reports, the robot's limits), not from the packed
matrix the C++ step reads, so a packing error shows too.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin


class Params(NamedTuple):
    """The constants of the equations above, per joint (n,) unless scalar."""

    b: np.ndarray
    tau_c: np.ndarray
    v_s: float
    k: np.ndarray
    c: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    effort: np.ndarray
    saturate: bool
    rk4: bool


class Step(NamedTuple):
    """The fields of a DynamicsStep, and the four stage accelerations (RK4; else one)."""

    q: np.ndarray
    v: np.ndarray
    qdd: np.ndarray
    tau_motor: np.ndarray
    tau_friction: np.ndarray
    tau_stop: np.ndarray
    saturated: np.ndarray
    stage_qdd: tuple[np.ndarray, ...]


def params_of(dyn) -> Params:
    """The Params of a RigidBodyDynamics, from its public settings."""
    cfg = dyn.config
    return Params(np.array(cfg.viscous_nm_s_per_rad), np.array(cfg.coulomb_nm),
                  float(cfg.coulomb_smoothing_radps), dyn.stop_stiffness_nm_per_rad,
                  dyn.stop_damping_nm_s_per_rad, dyn.robot.limits.lower.copy(),
                  dyn.robot.limits.upper.copy(), dyn.effort_limit_nm, bool(cfg.saturate),
                  cfg.integrator == 'rk4')


def friction(p: Params, v: np.ndarray) -> np.ndarray:
    """τ_f = −b q̇ − τ_c tanh(q̇ / v_s) [N m]."""
    return -p.b * v - p.tau_c * np.tanh(v / p.v_s)


def stop(p: Params, q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """τ_s: the push-only spring-damper beyond each joint limit [N m]."""
    above = -np.maximum(p.k * (q - p.upper) + p.c * v, 0.0)
    below = np.maximum(p.k * (p.lower - q) - p.c * v, 0.0)
    return np.where(q > p.upper, above, np.where(q < p.lower, below, 0.0))


def motor(p: Params, tau_cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(τ_m, saturated mask) of a command."""
    tau_m = np.clip(tau_cmd, -p.effort, p.effort) if p.saturate else np.array(tau_cmd, float)
    return tau_m, tau_m != tau_cmd


def step(model: pin.Model, p: Params, q: np.ndarray, v: np.ndarray, tau_cmd: np.ndarray,
         dt: float) -> Step:
    """One step from (q, q̇) under τ_cmd held over dt [s] (module docstring)."""
    data = model.createData()
    tau_m, sat = motor(p, np.asarray(tau_cmd, dtype=float))

    def qdd(qq: np.ndarray, vv: np.ndarray) -> np.ndarray:
        return pin.aba(model, data, qq, vv, tau_m + friction(p, vv) + stop(p, qq, vv)).copy()

    a1 = qdd(q, v)
    if p.rk4:
        h = 0.5 * dt
        q2, v2 = q + h * v, v + h * a1
        a2 = qdd(q2, v2)
        q3, v3 = q + h * v2, v + h * a2
        a3 = qdd(q3, v3)
        q4, v4 = q + dt * v3, v + dt * a3
        a4 = qdd(q4, v4)
        q_new = q + dt / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
        v_new = v + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        stages = (a1, a2, a3, a4)
    else:
        v_new = v + dt * a1
        q_new = q + dt * v_new
        stages = (a1,)
    return Step(q_new, v_new, a1, tau_m, friction(p, v), stop(p, q, v), sat, stages)


# Rounding allowance in units of ε · scale (below): the two sides evaluate the same formulas
# but not in the same order everywhere (the RK4 sums, v / v_s against v · (1 / v_s), numpy's
# tanh against libm's), each a rounding or two of the field's scale per stage; 64 covers
# the ~8 operations of each of the 4 stages, twice over.
ROUNDINGS = 64
EPS = float(np.finfo(float).eps)


def tolerances(model: pin.Model, p: Params, q: np.ndarray, v: np.ndarray, dt: float,
               ref: Step) -> dict[str, float]:
    """Absolute tolerances of a C++ step against `step` from the same (q, q̇) [field units].

    The scale of each field is that of the terms its computation sums. Torques, per joint:
    S_τ = |τ_m| + |b q̇| + τ_c + |τ_s| + |c q̇| (stop terms only past a limit) + |h(q, q̇)|
    (ABA subtracts the bias h), q̇ the larger of the start's and the end's. ABA applies
    M⁻¹ to their sum, so the accelerations' scale is S_a = max|q̈| + max_i Σ_j |M⁻¹_ij| S_τj;
    q̇' = q̇ + dt (...) has S_v = |q̇| + dt S_a, q' has S_q = |q| + dt |q̇| + dt² S_a. Each
    tolerance is ROUNDINGS ε of its scale: rounding only (a wrong term, sign or stage
    weight is off by a fraction of dt |q̈| or more). The friction and stop torques at the
    start: ROUNDINGS ε of their own terms (0 when no joint is past a limit: exactly 0).
    """
    data = model.createData()
    vabs = np.maximum(np.abs(v), np.abs(ref.v))
    past = (q > p.upper) | (q < p.lower)
    stop_terms = np.where(past, p.k * np.maximum(q - p.upper, p.lower - q) + p.c * vabs, 0.0)
    s_tau = (np.abs(ref.tau_motor) + p.b * vabs + p.tau_c + stop_terms
             + np.abs(pin.nonLinearEffects(model, data, q, v)))
    Minv = pin.computeMinverse(model, data, q)
    Minv = np.triu(Minv) + np.triu(Minv, 1).T
    s_a = max(np.abs(a).max() for a in ref.stage_qdd) + (np.abs(Minv) @ s_tau).max()
    tol = ROUNDINGS * EPS
    return {'q': tol * (np.abs(q).max() + dt * np.abs(v).max() + dt * dt * s_a),
            'v': tol * (np.abs(v).max() + dt * s_a), 'qdd': tol * s_a,
            'tau_friction': tol * (p.b * np.abs(v) + p.tau_c).max(),
            'tau_stop': tol * stop_terms.max()}

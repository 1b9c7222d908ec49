"""Rigid-body integrator of a KR16: Pinocchio ABA, friction, torque saturation, limit stops.

Shared by the follower plant (plant_sim) and the simulated leader arm (leader_sim): node
packages never import each other, so the one integrator lives here.

Equation of motion (joint space, world gravity):

    M(q) q̈ + h(q, q̇) = τ_m + τ_f(q̇) + τ_s(q, q̇)

with τ_m = clip(τ_cmd, -τ_max, τ_max) the motor torque saturated at the URDF effort limits,
τ_f = -b q̇ - τ_c tanh(q̇ / v_s) viscous plus (optional) smoothed Coulomb friction, and
τ_s the joint-limit stops: beyond a position limit a stiff spring-damper pushes back,
never pulls (τ_s = -max(0, k e + c q̇) past the upper limit, e = q - q_max, mirrored at
the lower one). q̈ comes from Pinocchio's ABA on a private Model and Data (a C++ twin of
the robot's, `cell.core._pin_dynamics`), so the integrator never disturbs the
RobotModel's own cached kinematics.

Integrator: classical RK4 on x = (q, q̇) with the torque held over the step (zero-order
hold of the command). Chosen by measurement (KR16 follower model with the 3 kg camera,
no friction, zero torque, gravity only; reference RK4 at 0.1 ms; 2 shared cores,
Python 3.11):

    ==========================  ===============  ==================  ===============
    integrator, dt              |ΔE| over 2 s    |ΔE| over 20 s      |q - q_ref| 2 s
    ==========================  ===============  ==================  ===============
    semi-implicit Euler, 1 ms   2.8 J            1.7e3 J (drifts)    3.9 rad
    semi-implicit Euler, 0.5 ms 1.4 J            3.8e3 J (drifts)    1.8 rad
    RK4, 1 ms                   3.9e-7 J         1.5e-4 J            5.8e-8 rad
    ==========================  ===============  ==================  ===============

(free swing from rest at q = (0.2, -0.3, 0.5, 0.3, 0.5, 0) rad, total energy 1381 J, no
joint limits; the arm falls through, so the motion is chaotic and the Euler errors grow).
On the 0.6 s swing inside the limits of test_dynamics.py: RK4 3e-9 J, Euler 9e-3 J.
Semi-implicit Euler is *not* symplectic for q-dependent M(q) in (q, q̇) coordinates and
drifts; RK4 is six to seven orders of magnitude more accurate at 1 ms. A step is one call
into C++ (`cell/core/_pin_dynamics.cpp`, `Arm.step`, with Pinocchio's ABA): ≈ 8 µs median
(bench/bench_plant.py, 2 shared cores), most of it the 4 ABA evaluations; numpy glue
around 4 `pin.aba` calls took ≈ 80 µs. Its oracle is a numpy transcription of the equations
above, test/dynamics_reference.py (test_pin_dynamics.py compares the two within rounding;
test_dynamics.py checks the step against energy, the equation of motion and RK4's order).
RK4 is the default; `integrator='semi_implicit_euler'` stays available for comparisons and
benchmarks.

Stiff terms and stability: the limit-stop spring and damper are set per joint from a
natural frequency ω_s and damping ratio ζ_s scaled by the *smallest effective inertia*
of that joint over the workspace, I_i = 1 / max_q (M⁻¹(q))_ii (sampled once at
construction): k_i = I_i ω_s², c_i = 2 ζ_s I_i ω_s. So a stop never rings faster than
ω_s anywhere, and `max_stable_dt_s()` gives the step below which RK4 (real-axis bound
2.78, imaginary-axis bound 2.83) stays stable with the chosen friction and stops. The
defaults (ω_s = 1000 rad/s, ζ_s = 1) allow dt ≤ 1.4 ms.

Everything is deterministic: no randomness, no threads, a fixed sequence of floating
point operations.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from cell.core import _pin_dynamics as _pd
from cell.core.robot import NativeTwin, RobotModel

INTEGRATORS = ('rk4', 'semi_implicit_euler')
# RK4 stability bounds |λ dt| on the negative real axis and on the imaginary axis.
_RK4_REAL_BOUND = 2.78
_RK4_IMAG_BOUND = 2.82


class DynamicsError(ValueError):
    """A dynamics setting or input is invalid (named in the message)."""


def _six(name: str, value: object, *, nonneg: bool = True) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise DynamicsError(f'{name} must be 6 numbers, got {value!r}') from exc
    if arr.size == 1:
        arr = np.full(6, float(arr[0]))
    if arr.shape != (6,) or not np.all(np.isfinite(arr)):
        raise DynamicsError(f'{name} must be 6 finite numbers, got {value!r}')
    if nonneg and np.any(arr < 0.0):
        raise DynamicsError(f'{name} must be >= 0, got {value!r}')
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class DynamicsConfig:
    """Friction, saturation, limit stops and integrator of `RigidBodyDynamics`.

    Attributes:
        integrator: 'rk4' (default, see the module docstring) or 'semi_implicit_euler'.
        viscous_nm_s_per_rad: viscous friction b per joint [N m s/rad] (a scalar is
            broadcast to all six joints).
        coulomb_nm: Coulomb friction τ_c per joint [N m] (0 = off).
        coulomb_smoothing_radps: velocity scale v_s of the tanh smoothing [rad/s].
        limit_stop_omega_radps: natural frequency ω_s of the joint-limit stops [rad/s].
        limit_stop_damping_ratio: damping ratio ζ_s of the stops [-].
        saturate: clip commanded torques at the URDF effort limits.
        effort_scale: fraction of the URDF effort limits used as the saturation level.
    """

    integrator: str = 'rk4'
    viscous_nm_s_per_rad: tuple[float, ...] = (4.0, 4.0, 2.0, 0.2, 0.2, 0.02)
    coulomb_nm: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    coulomb_smoothing_radps: float = 0.5
    limit_stop_omega_radps: float = 1000.0
    limit_stop_damping_ratio: float = 1.0
    saturate: bool = True
    effort_scale: float = 1.0

    def __post_init__(self) -> None:
        """Validate every field, naming the bad one."""
        if self.integrator not in INTEGRATORS:
            raise DynamicsError(f'integrator must be one of {INTEGRATORS}, '
                                f'got {self.integrator!r}')
        object.__setattr__(self, 'viscous_nm_s_per_rad',
                           _six('viscous_nm_s_per_rad', self.viscous_nm_s_per_rad))
        object.__setattr__(self, 'coulomb_nm', _six('coulomb_nm', self.coulomb_nm))
        for name in ('coulomb_smoothing_radps', 'limit_stop_omega_radps', 'effort_scale'):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0.0):
                raise DynamicsError(f'{name} must be a finite number > 0, got {val!r}')
        z = self.limit_stop_damping_ratio
        if not (isinstance(z, (int, float)) and math.isfinite(z) and z >= 0.0):
            raise DynamicsError(f'limit_stop_damping_ratio must be >= 0, got {z!r}')
        if not isinstance(self.saturate, bool):
            raise DynamicsError(f'saturate must be a bool, got {self.saturate!r}')

    @classmethod
    def from_dict(cls, d: dict | None, where: str = 'dynamics') -> DynamicsConfig:
        """Build from a mapping of field names (unknown keys are an error naming them)."""
        d = dict(d or {})
        names = set(cls.__dataclass_fields__)
        bad = sorted(set(d) - names)
        if bad:
            raise DynamicsError(f'{where}: unknown field(s) {bad}; known: {sorted(names)}')
        for key in ('viscous_nm_s_per_rad', 'coulomb_nm'):
            if key in d and isinstance(d[key], list):
                d[key] = tuple(d[key])
        try:
            return cls(**d)
        except DynamicsError as exc:
            raise DynamicsError(f'{where}.{exc}') from exc


class DynamicsStep(NamedTuple):
    """One integration step from (q_k, q̇_k) at t_k to (q_k+1, q̇_k+1) at t_k + dt.

    Attributes:
        q: joint positions after the step [rad].
        v: joint velocities after the step [rad/s].
        qdd: joint accelerations at the *start* of the step (t_k) [rad/s^2], so that
            M(q_k) qdd + h(q_k, q̇_k) = tau_motor + tau_friction + tau_stop.
        tau_motor: applied (saturated) motor torque, held over the step [N m].
        tau_friction: friction torque at the start of the step [N m].
        tau_stop: joint-limit stop torque at the start of the step [N m].
        saturated: (6,) bool, which joints were clipped at their effort limit.
    """

    q: np.ndarray
    v: np.ndarray
    qdd: np.ndarray
    tau_motor: np.ndarray
    tau_friction: np.ndarray
    tau_stop: np.ndarray
    saturated: np.ndarray


@dataclass
class _Gains:
    b: np.ndarray
    tc: np.ndarray
    inv_vs: float
    k: np.ndarray
    c: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    effort: np.ndarray
    coulomb: bool = field(default=False)


def min_effective_inertia(robot: RobotModel, *, samples: int = 256,
                          seed: int = 0) -> np.ndarray:
    """Smallest effective inertia 1 / max_q (M⁻¹(q))_ii per joint [kg m^2].

    Sampled deterministically (seeded) over the joint position limits; A1 does not change
    M, so it is kept at 0. Used to scale the limit-stop stiffness and the stability bound.
    """
    model = robot.model
    data = model.createData()
    rng = np.random.default_rng(seed)
    lo, hi = robot.limits.lower, robot.limits.upper
    worst = np.zeros(robot.nq)
    qs = rng.uniform(lo, hi, (samples, robot.nq))
    qs[:, 0] = 0.0
    for q in qs:
        pin.computeMinverse(model, data, q)
        Minv = np.triu(data.Minv)
        worst = np.maximum(worst, np.diag(Minv))
    return 1.0 / worst


class RigidBodyDynamics:
    """State (q, q̇) of one KR16 and its integration under held torques.

    A step is one call into Pinocchio's C++ (`cell.core._pin_dynamics.Arm.step`, its own
    Model rebuilt from the robot's and its own Data).

    Args:
        robot: the robot model (payloads must be added *before* construction: the limit
            stops are scaled from its inertia then; a later `add_payload` still changes
            the accelerations, as it changes the model).
        config: friction, saturation, stops and integrator.
        q0: initial joint positions [rad].
        v0: initial joint velocities [rad/s] (default zero).
    """

    def __init__(self, robot: RobotModel, config: DynamicsConfig | None = None, *,
                 q0: np.ndarray, v0: np.ndarray | None = None) -> None:
        self.robot = robot
        self.config = config if config is not None else DynamicsConfig()
        self._model = robot.model
        self._data = robot.model.createData()
        self.inertia_min = min_effective_inertia(robot)
        cfg = self.config
        w, z = cfg.limit_stop_omega_radps, cfg.limit_stop_damping_ratio
        self._g = _Gains(
            b=np.array(cfg.viscous_nm_s_per_rad), tc=np.array(cfg.coulomb_nm),
            inv_vs=1.0 / cfg.coulomb_smoothing_radps,
            k=self.inertia_min * w * w, c=2.0 * z * self.inertia_min * w,
            lower=robot.limits.lower.copy(), upper=robot.limits.upper.copy(),
            effort=robot.limits.effort * cfg.effort_scale,
            coulomb=bool(np.any(np.array(cfg.coulomb_nm) > 0.0)))
        self._rk4 = cfg.integrator == 'rk4'
        self._neg_b = -self._g.b
        self._lower_l = self._g.lower.tolist()
        self._upper_l = self._g.upper.tolist()
        self._k_l = self._g.k.tolist()
        self._c_l = self._g.c.tolist()
        # The packed parameters of the C++ step (_pin_dynamics.cpp, Arm.step): rows −b, τ_c,
        # q_min, q_max, k_stop, c_stop, effort limit, [1/v_s, coulomb on, saturate on, 0 ...].
        g = self._g
        extra = np.zeros(robot.nq)
        extra[:3] = g.inv_vs, float(g.coulomb), float(cfg.saturate)
        self._P = np.ascontiguousarray(np.vstack((self._neg_b, g.tc, g.lower, g.upper, g.k,
                                                  g.c, g.effort, extra)))
        self._twin = NativeTwin(robot)
        self.reset(q0, v0)

    # -- state ------------------------------------------------------------------------------

    @property
    def q(self) -> np.ndarray:
        """Joint positions [rad] (a copy)."""
        return self._q.copy()

    @property
    def v(self) -> np.ndarray:
        """Joint velocities [rad/s] (a copy)."""
        return self._v.copy()

    @property
    def stop_stiffness_nm_per_rad(self) -> np.ndarray:
        """Limit-stop spring k per joint [N m/rad]."""
        return self._g.k.copy()

    @property
    def stop_damping_nm_s_per_rad(self) -> np.ndarray:
        """Limit-stop damper c per joint [N m s/rad]."""
        return self._g.c.copy()

    @property
    def effort_limit_nm(self) -> np.ndarray:
        """Saturation level per joint [N m]."""
        return self._g.effort.copy()

    def reset(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        """Set the state; raise DynamicsError unless q, v are finite 6-vectors."""
        q = np.array(q, dtype=float)
        v = np.zeros(self.robot.nq) if v is None else np.array(v, dtype=float)
        for name, x in (('q', q), ('v', v)):
            if x.shape != (self.robot.nq,) or not np.all(np.isfinite(x)):
                raise DynamicsError(f'{name} must be {self.robot.nq} finite numbers, '
                                    f'got {x!r}')
        self._q, self._v = q, v

    def max_stable_dt_s(self) -> float:
        """Largest step [s] for which the chosen integrator is stable on the stiff terms.

        The stiffest joint-local terms are the stop spring (oscillatory, ω_s) and the
        damping slope b + c + τ_c / v_s over the smallest effective inertia (real axis).
        """
        g = self._g
        slope = (g.b + g.c + g.tc * g.inv_vs) / self.inertia_min
        omega = np.sqrt(g.k / self.inertia_min)
        if self._rk4:
            return float(min(_RK4_REAL_BOUND / slope.max(), _RK4_IMAG_BOUND / omega.max()))
        # Semi-implicit Euler: real-axis bound 2 / λ, oscillator bound 2 / ω (undamped).
        return float(min(2.0 / slope.max(), 2.0 / omega.max()))

    # -- torques -----------------------------------------------------------------------------

    def saturate(self, tau_nm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clip a torque command at the effort limits: (tau_motor, saturated mask)."""
        tau = np.asarray(tau_nm, dtype=float)
        if tau.shape != (self.robot.nq,) or not np.all(np.isfinite(tau)):
            raise DynamicsError(f'tau must be {self.robot.nq} finite numbers, got {tau_nm!r}')
        if not self.config.saturate:
            return tau.copy(), np.zeros(self.robot.nq, dtype=bool)
        tau_m = np.clip(tau, -self._g.effort, self._g.effort)
        return tau_m, tau_m != tau

    def friction_torque(self, v: np.ndarray) -> np.ndarray:
        """τ_f = -b q̇ - τ_c tanh(q̇ / v_s) [N m]."""
        tau = self._neg_b * v
        if self._g.coulomb:
            tau -= self._g.tc * np.tanh(v * self._g.inv_vs)
        return tau

    def stop_torque(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Joint-limit stop torque [N m]: a push-only spring-damper beyond each limit."""
        tau = np.zeros(self.robot.nq)
        self._add_stop(q, v, tau)
        return tau

    def _add_stop(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> None:
        """Add the stop torque to tau in place (a Python-level scan: cheaper than numpy)."""
        ql = q.tolist()
        lo, hi = self._lower_l, self._upper_l
        for i in range(len(ql)):
            x = ql[i]
            if x > hi[i]:
                f = self._k_l[i] * (x - hi[i]) + self._c_l[i] * float(v[i])
                if f > 0.0:
                    tau[i] -= f
            elif x < lo[i]:
                f = self._k_l[i] * (lo[i] - x) - self._c_l[i] * float(v[i])
                if f > 0.0:
                    tau[i] += f

    # -- integration -------------------------------------------------------------------------

    def step(self, tau_nm: np.ndarray, dt_s: float) -> DynamicsStep:
        """Advance the state by dt_s [s] under the torque command tau_nm [N m], held.

        One call into C++ (`_pin_dynamics.Arm.step`: the module docstring's equations, its
        oracle test/dynamics_reference.py). Each step returns fresh arrays (not the state's).

        Raises:
            DynamicsError: tau is not 6 finite numbers, dt_s is not > 0, or the state
                became non-finite (a diverged integration is never returned silently).
        """
        tau = self._step_torque(tau_nm, dt_s)
        code, q_out, v_out, qdd, tau_m, tf, ts, sat, q_new, v_new = self._twin.arm().step(
            tau, self._q, self._v, self._P, dt_s, self._rk4)
        self.end_native_step(code, tau_nm, tau_m, dt_s, q_new, v_new)
        return DynamicsStep(q_out, v_out, qdd, tau_m, tf, ts, sat)

    def native_inputs(self, dt_s: float) -> tuple[_pd.Arm, np.ndarray, np.ndarray, np.ndarray,
                                                  bool]:
        """(C++ twin, q, v, P, rk4) of a step that a caller fuses into its own C++ call.

        For `_pin_dynamics.Arm.leader_step` (LeaderArm.step): the twin is current (rebuilt
        after an `add_payload`); q and v are the state's own arrays, to be read only (a
        step replaces them, never writes into them); P and rk4 are those of `step`. The
        call's result goes to `end_native_step`.

        Raises:
            DynamicsError: dt_s is not > 0 (as `step`).
        """
        self._check_dt(dt_s)
        return self._twin.arm(), self._q, self._v, self._P, self._rk4

    def end_native_step(self, code: int, tau_nm: object, tau_m: np.ndarray, dt_s: float,
                        q_new: np.ndarray, v_new: np.ndarray) -> None:
        """Make (q_new, v_new) the state after a C++ step with result `code`, or raise.

        Raises:
            DynamicsError: `code` is STEP_BAD_TAU (the message names tau_nm) or
                STEP_DIVERGED (the state is left as it was), as `step` raises them.
        """
        if code != _pd.STEP_OK:
            if code == _pd.STEP_BAD_TAU:
                raise DynamicsError(f'tau must be {self.robot.nq} finite numbers, '
                                    f'got {tau_nm!r}')
            raise self._diverged(self._q, self._v, tau_m, dt_s)
        self._q, self._v = q_new, v_new

    @staticmethod
    def _check_dt(dt_s: float) -> None:
        """Raise DynamicsError unless the step dt_s [s] is finite and > 0."""
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise DynamicsError(f'dt_s must be > 0, got {dt_s!r}')

    def _step_torque(self, tau_nm: np.ndarray, dt_s: float) -> np.ndarray:
        """The torque of a step as a float array, after checking dt_s and its shape."""
        self._check_dt(dt_s)
        tau = np.asarray(tau_nm, dtype=float)
        if tau.shape != (self.robot.nq,):
            raise DynamicsError(f'tau must be {self.robot.nq} finite numbers, got {tau_nm!r}')
        return tau

    def _diverged(self, q: np.ndarray, v: np.ndarray, tau_m: np.ndarray,
                  dt_s: float) -> DynamicsError:
        """The error of a step from (q, v) that left the finite numbers."""
        return DynamicsError(f'integration diverged at q={q!r}, v={v!r}, tau={tau_m!r}, '
                             f'dt_s={dt_s} (max stable dt {self.max_stable_dt_s():.2e} s)')

    def energy_j(self, q: np.ndarray | None = None, v: np.ndarray | None = None) -> float:
        """Kinetic + potential energy [J] (potential zero at the world origin height)."""
        q = self._q if q is None else q
        v = self._v if v is None else v
        return float(pin.computeKineticEnergy(self._model, self._data, q, v)
                     + pin.computePotentialEnergy(self._model, self._data, q))

"""The follower plant: a KR16 integrated by cell.core.dynamics, with the stale-command faults.

Each step applies the torque command held over dt (zero-order hold) through the shared
integrator (RK4 on Pinocchio ABA, viscous friction, saturation at the URDF effort limits,
joint-limit stops; see cell/core/dynamics.py). The plant counts saturated steps (any joint
clipped) and per-joint saturation, steps beyond the URDF velocity limits, and rejected
commands.

Faults (DESIGN.md 6): a command that is missing, stale (older than command_timeout_s) or
invalid (NaN/inf, wrong size: rejected and counted) is not applied. The plant then holds —
gravity compensation plus damping, τ = g(q) − k M(q) q̇ (the joint velocities decay at the
rate k [1/s], up to Coriolis terms and saturation) — and after brake_after_s without a fresh
command it brakes: q̇ = 0 and q frozen (KR16 holding brakes). A fresh valid command releases
the brakes unless brake_latch is set (then `release_brake()` does).

Overspeed stop (config.overspeed_stop, on by default): a KR16's safety controller stops the
robot when an axis runs faster than allowed. When a step ends with a joint faster than
overspeed_tolerance times its URDF velocity limit, the plant latches an overspeed stop
(`overspeed`: which joint, how fast, when): from the next step on it ignores the commands,
every joint's speed ramps down to zero at its overspeed_decel_radps2 (the KR 16-2's axis
accelerations). A braking ramp, not an instant halt, so that the stopping distance v²/2a is
part of the motion the monitor checks (A1 from 3 rad/s travels 0.83 rad; KUKA's published
stop distances of the KR 16 at full speed are of that order, tens of degrees). A joint that
reaches a position limit on the way stops there; once every joint is at rest the brakes hold
(mode 'brake', q frozen). The state is published as always; only `release_brake()` ends the
stop (a real robot needs the operator's acknowledgement). Modelled kinematically: the
drives' braking torque is not simulated (effort_nm reads zero while stopping).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from cell.core.dynamics import RigidBodyDynamics
from cell.core.robot import RobotModel
from plant_sim.core.config import PlantConfig
from plant_sim.core.errors import PlantSimError

MODE_COMMAND = 'command'
MODE_HOLD = 'hold'
MODE_BRAKE = 'brake'
MODE_STOP = 'overspeed_stop'


class OverspeedEvent(NamedTuple):
    """What tripped the overspeed stop.

    Attributes:
        joint: index of the (first) joint above its threshold.
        joint_name: its name (e.g. 'joint_a6').
        speed_radps: its speed at the end of that step [rad/s].
        threshold_radps: overspeed_tolerance x its URDF velocity limit [rad/s].
        t_s: plant time at the end of that step [s].
    """

    joint: int
    joint_name: str
    speed_radps: float
    threshold_radps: float
    t_s: float

    def message(self) -> str:
        """One line naming the joint and its speed."""
        return (f'overspeed stop: {self.joint_name} at {self.speed_radps:+.3f} rad/s exceeded '
                f'{self.threshold_radps:.3f} rad/s at t = {self.t_s:.3f} s')


class PlantState(NamedTuple):
    """Plant state after `step` steps.

    Attributes:
        step: number of steps taken (state k).
        t_s: plant time [s].
        q: joint positions [rad].
        v: joint velocities [rad/s].
        effort_nm: motor torque applied over the last step (saturated) [N m].
        qdd: joint acceleration at the start of the last step [rad/s^2].
        saturated: (6,) bool, joints clipped at their effort limit in the last step.
        mode: what the last step applied: 'command', 'hold', 'brake' or 'overspeed_stop'
            (decelerating after an overspeed; 'brake' once at rest).
    """

    step: int
    t_s: float
    q: np.ndarray
    v: np.ndarray
    effort_nm: np.ndarray
    qdd: np.ndarray
    saturated: np.ndarray
    mode: str


class FollowerPlant:
    """The follower KR16 as a simulated plant.

    Args:
        robot: the follower's RobotModel (a payload of config.payload_kg is added to it).
        config: plant settings.
        q0: initial joint positions [rad] (default: config.initial_q_rad).
        v0: initial joint velocities [rad/s] (default zero).
        t0_s: initial time [s].
    """

    def __init__(self, robot: RobotModel, config: PlantConfig | None = None, *,
                 q0: np.ndarray | None = None, v0: np.ndarray | None = None,
                 t0_s: float = 0.0) -> None:
        self.config = config if config is not None else PlantConfig()
        cfg = self.config
        if q0 is None:
            if not cfg.initial_q_rad:
                raise PlantSimError('FollowerPlant needs q0 or config.initial_q_rad')
            q0 = np.array(cfg.initial_q_rad)
        if cfg.payload_kg > 0.0:
            robot.add_payload(cfg.payload_kg, np.array([0.258, 0.0, 0.0]))
        self.robot = robot
        self.dynamics = RigidBodyDynamics(robot, cfg.dynamics_config(), q0=q0, v0=v0)
        if cfg.dt_s > self.dynamics.max_stable_dt_s():
            raise PlantSimError(f'dt_s = {cfg.dt_s} s exceeds the stable step '
                                f'{self.dynamics.max_stable_dt_s():.2e} s of the friction and '
                                f'limit-stop settings')
        self._gdata = robot.model.createData()
        self._vlim_l = robot.limits.velocity.tolist()
        self._trip_l = [cfg.overspeed_tolerance * v for v in self._vlim_l]
        self._decel = np.array(cfg.overspeed_decel_radps2, dtype=float)
        self._q_lo = robot.limits.lower.copy()
        self._q_hi = robot.limits.upper.copy()
        self.overspeed: OverspeedEvent | None = None  # latched until release_brake()
        self.stop_steps = 0
        n = robot.nq
        self.t0_s = float(t0_s)
        self.steps = 0
        self.saturated_steps = 0
        self.saturated_joint_steps = np.zeros(n, dtype=int)
        self.hold_steps = 0
        self.brake_steps = 0
        self.overspeed_steps = 0
        self.rejected_commands = 0
        self._stale_s = 0.0
        self._braked = False
        self._last = PlantState(0, self.t0_s, self.dynamics.q, self.dynamics.v, np.zeros(n),
                                np.zeros(n), np.zeros(n, dtype=bool), MODE_COMMAND)

    # -- state ---------------------------------------------------------------------------

    @property
    def state(self) -> PlantState:
        """Current state k: the one the next command must answer."""
        return self._last

    @property
    def t_s(self) -> float:
        """Plant time [s] (t0 + steps dt, computed without accumulating rounding)."""
        return self.t0_s + self.steps * self.config.dt_s

    @property
    def braked(self) -> bool:
        """True while the brakes hold the arm."""
        return self._braked

    @property
    def saturation_fraction(self) -> float:
        """Fraction of steps with at least one joint saturated [-]."""
        return self.saturated_steps / self.steps if self.steps else 0.0

    @property
    def stopping(self) -> bool:
        """True from an overspeed until `release_brake()` (decelerating, then braked)."""
        return self.overspeed is not None

    def release_brake(self) -> None:
        """Open the brakes (needed after a latched brake) and clear an overspeed stop."""
        self._braked = False
        self._stale_s = 0.0
        self.overspeed = None

    def valid_command(self, tau_nm: object) -> bool:
        """True if tau_nm is 6 finite numbers."""
        try:
            tau = np.asarray(tau_nm, dtype=float)
        except (TypeError, ValueError):
            return False
        # tau·tau is inf/nan iff an entry is (or |tau| > 1e154 N m: not a torque either)
        return tau.shape == (self.robot.nq,) and math.isfinite(float(tau.dot(tau)))

    def hold_torque(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Gravity compensation plus damping, τ = g(q) − k M(q) q̇ [N m]."""
        model, data = self.robot.model, self._gdata
        g = pin.computeGeneralizedGravity(model, data, q).copy()
        M = pin.crba(model, data, q)
        return g - self.config.hold_damping_per_s * (M @ v)

    # -- stepping --------------------------------------------------------------------------

    def step(self, tau_nm: np.ndarray | None, *, command_age_s: float = 0.0) -> PlantState:
        """Advance one dt under the command (or the fault behaviour) and return state k+1.

        Args:
            tau_nm: the torque command [N m], or None when no command is available.
            command_age_s: age of that command at this step [s] (realtime mode: now minus
                the time it was received; lockstep: 0 for the answer to this state).

        Returns:
            The new state; its `mode` tells what was applied.
        """
        cfg = self.config
        dt = cfg.dt_s
        fresh = False
        if tau_nm is not None:
            if self.valid_command(tau_nm):
                fresh = command_age_s <= cfg.command_timeout_s
            else:
                self.rejected_commands += 1
        if fresh:
            self._stale_s = 0.0
            if not cfg.brake_latch and self.overspeed is None:
                self._braked = False
        else:
            self._stale_s += dt
            if self._stale_s > cfg.brake_after_s + 1e-12:
                self._braked = True
        n = self.robot.nq
        if self.overspeed is not None and not self._braked:
            q_new, v_new, res_qdd = self._stop_ramp(dt)
            if not v_new.any():
                self._braked = True  # at rest: the brakes hold from the next step on
            mode = MODE_STOP
            self.stop_steps += 1
            self.dynamics.reset(q_new, v_new)
            res_tau, sat = np.zeros(n), np.zeros(n, dtype=bool)
        elif self._braked:
            q = self.dynamics.q
            mode = MODE_BRAKE
            self.brake_steps += 1
            self.dynamics.reset(q, np.zeros(n))
            res_tau, res_qdd, sat = np.zeros(n), np.zeros(n), np.zeros(n, dtype=bool)
            q_new, v_new = q, np.zeros(n)
        else:
            if fresh:
                mode = MODE_COMMAND
                tau = np.asarray(tau_nm, dtype=float)
            else:
                mode = MODE_HOLD
                self.hold_steps += 1
                tau = self.hold_torque(self.dynamics.q, self.dynamics.v)
            res = self.dynamics.step(tau, dt)
            res_tau, res_qdd, sat = res.tau_motor, res.qdd, res.saturated
            q_new, v_new = res.q, res.v
        self.steps += 1
        if True in sat.tolist():  # (Python scans of 6 entries: cheaper than numpy calls)
            self.saturated_steps += 1
            self.saturated_joint_steps += sat
        speeds = v_new.tolist()
        if any(abs(x) > lim for x, lim in zip(speeds, self._vlim_l)):
            self.overspeed_steps += 1
        t = self.t0_s + self.steps * dt
        if not math.isfinite(t):
            raise PlantSimError('plant time overflowed')
        if cfg.overspeed_stop and self.overspeed is None:
            for j, (x, trip) in enumerate(zip(speeds, self._trip_l)):
                if abs(x) > trip:
                    self.overspeed = OverspeedEvent(j, self.robot.JOINT_NAMES[j], float(x),
                                                    float(trip), t)
                    break
        self._last = PlantState(self.steps, t, q_new, v_new, res_tau, res_qdd, sat, mode)
        return self._last

    def _stop_ramp(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step of the overspeed stop: (q, q̇, q̈) after dt of constant deceleration.

        Each joint's speed falls by its deceleration a_j times dt, to zero at most (a joint
        that comes to rest within the step travels v²/2a); a joint that would pass a position
        limit stops on it.
        """
        q = np.asarray(self.dynamics.q, dtype=float)
        v = np.asarray(self.dynamics.v, dtype=float)
        a = self._decel
        speed = np.abs(v)
        dv = np.minimum(speed, a * dt)  # speed lost this step
        v_new = np.sign(v) * (speed - dv)
        # distance: the mean speed (|v| + |v_new|) / 2 over the time moving, dv / a
        q_new = q + np.sign(v) * (speed - 0.5 * dv) * (dv / a)
        at_limit = (q_new < self._q_lo) | (q_new > self._q_hi)
        if at_limit.any():
            q_new = np.clip(q_new, self._q_lo, self._q_hi)
            v_new = np.where(at_limit, 0.0, v_new)
        return q_new, v_new, (v_new - v) / dt

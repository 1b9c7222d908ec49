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
        mode: what the last step applied: 'command', 'hold' or 'brake'.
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

    def release_brake(self) -> None:
        """Open the brakes (needed after a latched brake)."""
        self._braked = False
        self._stale_s = 0.0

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
        return g - self.config.hold_damping_1_s * (M @ v)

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
            if not cfg.brake_latch:
                self._braked = False
        else:
            self._stale_s += dt
            if self._stale_s > cfg.brake_after_s + 1e-12:
                self._braked = True
        n = self.robot.nq
        if self._braked:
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
        if any(abs(x) > lim for x, lim in zip(v_new.tolist(), self._vlim_l)):
            self.overspeed_steps += 1
        t = self.t0_s + self.steps * dt
        if not math.isfinite(t):
            raise PlantSimError('plant time overflowed')
        self._last = PlantState(self.steps, t, q_new, v_new, res_tau, res_qdd, sat, mode)
        return self._last

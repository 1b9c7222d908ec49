"""The position output stage: the thesis law driving a position-controlled robot.

A KR16 on a KRC takes joint positions, not torques: RSI reads a correction every 4 ms
(12 ms on older controllers), and ros2_control's forward position controller takes setpoints
the same way. In position mode the controller's law runs unchanged, at its own tick, on an
internal reference model of the arm: the joint positions and velocities (q_r, q̇_r) the robot
is asked to follow. Each tick

1. the law sees (q_r, q̇_r) in place of the measured state (so its dynamics are those of the
   arm it commands, not of the robot's servo lag; the measured state only re-seeds the model
   when the robot did not follow, below);
2. its torque τ gives the resolved acceleration it stands for, q̈ = M(q_r)⁻¹ (τ − h(q_r, q̇_r))
   (forward dynamics, ``pin.aba``): the law's q̈ (6.80/6.97 compute τ = M q̈ + h), clipped
   where the torque limits clipped τ;
3. the model integrates it over the tick within the robot's limits: |q̈| at most the joint
   accelerations, |q̇| at most the speed limits, q inside the position limits (a joint that
   reaches one stops there);
4. on the robot's cycle (every ``cycle_s``; 4 ms: RSI on a KR C4) the new q_r is the setpoint.

Re-seeding: when the measured joints are more than ``resync_tolerance_rad`` from the model
(the robot stopped on a missed cycle, was braked, or is blocked), following the model would
command a jump; the model restarts from the measured state (counted in ``resyncs``).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import numpy as np
import pinocchio as pin

from cell.core.robot import RobotModel


class PositionOutputError(ValueError):
    """A bad position-output setting or input (the message names it)."""


@dataclass(frozen=True)
class PositionOutputConfig:
    """Settings of the position output stage.

    Attributes:
        cycle_s: the robot's command cycle [s] (RSI: 0.004; 0.012 on KR C2).
        accel_max_radps2: per-joint acceleration limits of the reference model [rad/s^2]
            (the KR 16-2's axis accelerations, as the controller's joint_accel_max_radps2).
        resync_tolerance_rad: re-seed the model from the measured joints beyond this [rad].
    """

    cycle_s: float = 0.004
    accel_max_radps2: tuple[float, ...] = (20.0, 20.0, 25.0, 40.0, 40.0, 60.0)
    resync_tolerance_rad: float = 0.05

    def __post_init__(self) -> None:
        """Check every field (PositionOutputError names the bad one)."""
        if not (math.isfinite(self.cycle_s) and 0.0 < self.cycle_s <= 0.1):
            raise PositionOutputError(f'cycle_s must be in (0, 0.1] s, got {self.cycle_s!r}')
        a = tuple(float(x) for x in self.accel_max_radps2)
        if len(a) != 6 or not all(math.isfinite(x) and x > 0.0 for x in a):
            raise PositionOutputError(
                f'accel_max_radps2 must be 6 numbers > 0, got {self.accel_max_radps2!r}')
        object.__setattr__(self, 'accel_max_radps2', a)
        if not (math.isfinite(self.resync_tolerance_rad) and self.resync_tolerance_rad > 0.0):
            raise PositionOutputError(f'resync_tolerance_rad must be > 0, got '
                                      f'{self.resync_tolerance_rad!r}')


def position_output_config(cfg: Any) -> PositionOutputConfig:
    """The stage's settings from a ControllerConfig (its position_* fields, its joint accels)."""
    return PositionOutputConfig(cycle_s=cfg.position_cycle_s,
                                accel_max_radps2=cfg.joint_accel_max_radps2,
                                resync_tolerance_rad=cfg.position_resync_tolerance_rad)


class PositionOutput:
    """The reference model of the position output stage (module docstring).

    Args:
        robot: the follower's model (its limits and dynamics: the law's own model).
        config: the stage's settings.
    """

    def __init__(self, robot: RobotModel, config: PositionOutputConfig | None = None) -> None:
        self.config = config or PositionOutputConfig()
        self.robot = robot
        self._model = robot.model
        self._data = robot.model.createData()
        lim = robot.limits
        self._v_l = [float(x) for x in lim.velocity]
        self._a_l = [float(x) for x in self.config.accel_max_radps2]
        self._lo_l = [float(x) for x in lim.lower]
        self._hi_l = [float(x) for x in lim.upper]
        self.q: np.ndarray | None = None   # q_r [rad]
        self.v: np.ndarray | None = None   # q̇_r [rad/s]
        self.qdd = np.zeros(robot.nq)      # the last resolved acceleration [rad/s^2]
        self.resyncs = 0
        self._cycle_ns = int(round(self.config.cycle_s * 1e9))
        self._next_cycle_ns: int | None = None

    def law_state(self, q_meas: np.ndarray, v_meas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The state the law answers: (q_r, q̇_r), seeded from the measured one when needed."""
        if self.q is None:
            self.q = np.array(q_meas, dtype=float)
            self.v = np.array(v_meas, dtype=float)
        else:
            tol = self.config.resync_tolerance_rad
            if any(abs(a - b) > tol for a, b in zip(q_meas.tolist(), self.q.tolist())):
                self.q = np.array(q_meas, dtype=float)
                self.v = np.array(v_meas, dtype=float)
                self.resyncs += 1
        return self.q, self.v

    def advance(self, tau_nm: np.ndarray, dt_s: float) -> np.ndarray:
        """Integrate the law's q̈ (from its torque at (q_r, q̇_r)) over dt_s; the new q_r.

        Raises:
            PositionOutputError: before `law_state`, a non-finite torque, or dt_s <= 0.
        """
        if self.q is None or self.v is None:
            raise PositionOutputError('advance before law_state: the model has no state yet')
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise PositionOutputError(f'dt_s must be > 0, got {dt_s!r}')
        tau = np.asarray(tau_nm, dtype=float)
        if tau.shape != self.q.shape or not math.isfinite(float(tau @ tau)):
            raise PositionOutputError(f'tau must be {self.q.shape[0]} finite numbers, '
                                      f'got {tau_nm!r}')
        q, v = self.q, self.v
        qdd = pin.aba(self._model, self._data, q, v, tau).tolist()
        # per joint, in Python floats (six of them: cheaper than numpy's calls)
        q_new, v_new, a_new = [], [], []
        for qj, vj, aj, a_max, v_max, lo, hi in zip(q.tolist(), v.tolist(), qdd, self._a_l,
                                                    self._v_l, self._lo_l, self._hi_l):
            aj = min(max(aj, -a_max), a_max)
            vn = min(max(vj + dt_s * aj, -v_max), v_max)
            qn = qj + 0.5 * dt_s * (vj + vn)
            if qn < lo or qn > hi:   # a joint that reaches a limit stops there
                qn, vn = (lo if qn < lo else hi), 0.0
            q_new.append(qn)
            v_new.append(vn)
            a_new.append((vn - vj) / dt_s)
        self.q, self.v, self.qdd = np.array(q_new), np.array(v_new), np.array(a_new)
        return self.q

    def due(self, t_ns: int) -> bool:
        """True when a setpoint is due at the stamp t_ns [ns] (the first call starts the cycle).

        Integer nanoseconds, so a 4 ms cycle on 1 ms ticks is every fourth tick exactly.
        """
        t_ns = int(t_ns)
        nxt = self._next_cycle_ns
        if nxt is None or t_ns >= nxt:
            base = t_ns if nxt is None else nxt
            while base + self._cycle_ns <= t_ns:   # (a gap: the next cycle after t_ns)
                base += self._cycle_ns
            self._next_cycle_ns = base + self._cycle_ns
            return True
        return False

"""`cell simulate`: the four cores stepped without DDS, recorded like the graph.

The loop at tick k (t_k = k dt), in the order the lockstep graph uses:
  1. the camera releases the frames whose capture time + latency has come (t_k);
  2. the leader publishes its state at t_k (then integrates to t_{k+1});
  3. the controller answers the follower state k with a torque stamped t_k, seeing the leader
     and the camera only through their messages (the leader's q, q̇, q̈ of leader/state, from
     which it derives the tool state as the controller node does; marker encodings);
  4. the ground-truth monitor checks state k; the plant integrates to t_{k+1}.
The bag has the topics and types of the ROS graph (DESIGN.md section 1), so one report
reads both; log times are sim times (a command is logged at t_k + its solve time). It also has
what ``cell_state_publisher`` publishes for a viewer (:mod:`cell.viewer_bag`): both arms'
``robot_description`` and ``/tf_static`` at t = 0, and ``/tf`` for the joint states of both
arms at the publisher's rate, logged at their sim time.

Two stages. Only the controller and the plant form a closed loop (each tick needs the one
before). The camera and the leader see neither (the world moves on its own, the leader
follows its operator), and the ground-truth monitor, the messages' encoding and the bag only
read what was computed. So the cell runs as two stages that exchange blocks of BLOCK_TICKS
ticks as rows of float64 (exact):

- the world side (`WorldSide`): steps the camera and the leader a block ahead and hands the
  loop each tick's leader row (`LeaderRow`: joint state and q̈, tool pose with the quaternion
  it is sent with, twist, acceleration, path reference) and the camera's observations (as decoded
  from their marker records); when the loop's rows of a block come back (`FollowerRow`: the
  follower state, the torque, the controller's state record) it checks, encodes and writes
  every tick of it in the graph's publish order;
- the closed loop (`simulate`): controller and plant, the controller's leader input built
  from the row's q, q̇, q̈ as the controller node builds it from leader/state
  (`cell.core.tool_kinematics.ToolKinematics`: the tool state of the leader's own step, bit
  for bit).

With ``jobs=2`` the world side runs in a second process (forked after assembly: the same
cores, configs and state; `Pipeline`), so on two cores the loop waits for neither the leader
nor the bag; with ``jobs=1`` it runs in the loop's process. Both give the same messages: the
same code on the same numbers (test_simulate.py).

The parts, one concept per module: the rows the stages exchange
(:mod:`leader_follower_cell.sim_rows`), the world side (:mod:`leader_follower_cell.sim_world`)
and where it runs (:mod:`leader_follower_cell.sim_stages`); this module is the closed loop and
still exports the names it had before the split.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
import sys
import time
from typing import Any, NamedTuple

import numpy as np

from cell.core.metrics import Metrics
from cell.core.records import controller_state_values
from leader_follower_cell.assembly import assemble, CellParts, run_output
# (names this module had before the split, re-exported: BLOCK_TICKS ... WorldSideError)
from leader_follower_cell.sim_rows import (BLOCK_TICKS, FollowerRow, JOINTS,  # noqa: F401
                                           LeaderBlock, LeaderRow, LOOKAHEAD_BLOCKS)
from leader_follower_cell.sim_stages import InProcess, Pipeline, WorldSideError  # noqa: F401
from leader_follower_cell.sim_world import WorldSide

MIN_PIPELINED_TICKS = 500  # shorter runs: a second process costs more than it saves


class SimResult(NamedTuple):
    """What a simulation produced: the bag directory, steps, wall time, metrics."""

    bag: Path
    steps: int
    wall_s: float
    metrics: Metrics | None


class SimulateConfigError(ValueError):
    """The run cannot start: a bad scenario, override, duration or output (named)."""


def _progress(k: int, n: int, t0: float, stream: Any) -> None:
    frac = k / max(n, 1)
    el = time.monotonic() - t0
    eta = el / frac - el if frac > 0 else 0.0
    bar = '#' * int(30 * frac)
    stream.write(f'\r  [{bar:30s}] {100 * frac:5.1f} %  {el:6.1f} s elapsed, eta {eta:5.1f} s')
    stream.flush()


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # (not Linux)
        return os.cpu_count() or 1


def _position_stage(parts: CellParts) -> tuple[Any, Any]:
    """The position output stage and the robot's position servo of a position-mode run."""
    from follower_controller.core.position_output import PositionOutput, position_output_config
    from plant_sim.core.position_servo import PositionServo

    stage = PositionOutput(parts.controller.follower,
                           position_output_config(parts.controller_config,
                                                  parts.plant_config.dt_s))
    return stage, PositionServo(parts.plant, parts.plant_config.servo_config())


class _ClosedLoop:
    """The controller and the plant, a block of ticks at a time (`simulate`).

    In position mode the law drives the position output stage, whose setpoints drive the
    robot's position servo (`_position_stage`). ``rows[:filled]``: the follower rows of the
    block's completed ticks, also when a tick failed (the caller keeps them).
    """

    def __init__(self, parts: CellParts, output: str, dt_ns: int, n_steps: int,
                 progress: bool) -> None:
        self.plant, self.ctrl = parts.plant, parts.controller
        self.fields = parts.scenario.obstacle_fields()
        self.stage_out, self.servo = (_position_stage(parts) if output == 'position'
                                      else (None, None))
        self.dt, self.dt_ns, self.n_steps = parts.plant_config.dt_s, dt_ns, n_steps
        self.progress = progress
        from cell.core.tool_kinematics import ToolKinematics
        self.leader_kin = ToolKinematics(parts.leader.robot)  # (its own Data)
        self.rows = np.empty((BLOCK_TICKS, FollowerRow.SIZE))  # (reused: each block is sent)
        self.filled = 0

    def run_block(self, k0: int, block: LeaderBlock, wall0: float) -> None:
        """Run the ticks k0, k0 + 1, ... of a leader block (module docstring).

        wall0: the run's start (monotonic) [s], for the progress bar.
        """
        from follower_controller.core.controller import ControllerInput

        plant, ctrl, fields = self.plant, self.ctrl, self.fields
        stage_out, servo = self.stage_out, self.servo
        dt, dt_ns, n_steps = self.dt, self.dt_ns, self.n_steps
        concatenate = np.concatenate
        L, F = LeaderRow, FollowerRow
        rows = self.rows
        observations = block.observations
        leader_tool = self.leader_kin.tool
        for i, lrow in enumerate(block.rows):
            k = k0 + i
            t = k * dt_ns * 1e-9
            st = plant.state
            # the controller's inputs as decoded from their messages (CDR carries float64
            # exactly): the leader's tool state derived from leader/state as the node does
            lq, lv = lrow[L.Q:L.Q + 6], lrow[L.V:L.V + 6]
            tool = leader_tool(lq, lv, lrow[L.QDD:L.QDD + 6])
            q_in, v_in = (st.q, st.v) if stage_out is None else stage_out.law_state(st.q,
                                                                                    st.v)
            out_c = ctrl.step(ControllerInput(
                t, q_in, v_in, tool, lq, lv,
                observations.get(i), fields))
            row = rows[i]
            concatenate((st.q, st.v, st.effort_nm, out_c.tau), out=row[:F.SETPOINT])
            row[F.STATE:] = controller_state_values(t, out_c.status)
            self.filled = i + 1
            if stage_out is None:
                if k < n_steps:  # integrate to k + 1
                    plant.step(out_c.tau)  # (the command's effort, exactly)
                continue
            # position output: the law's q̈ moves the reference model; on the cycle its
            # q_r is the setpoint the robot's servo samples
            setpoint, due = stage_out.output(out_c.tau, dt, k * dt_ns)
            row[F.SETPOINT:F.SETPOINT + 6] = setpoint
            row[F.SETPOINT + 6:F.DUE] = stage_out.v
            row[F.DUE] = 1.0 if due else 0.0
            if due:
                servo.receive(row[F.SETPOINT:F.SETPOINT + 6])
            if k < n_steps:
                servo.step()
            if self.progress and k % 200 == 0:
                _progress(k, n_steps, wall0, sys.stderr)


def simulate(scenario: str | Path, *, out: Path, duration_s: float | None = None,
             overrides: dict[str, Any] | None = None, progress: bool | None = None,
             report: bool = True, plots: bool = True, quiet: bool = False,
             jobs: int | None = None, output: str | None = None) -> SimResult:
    """Run a scenario offline and write its bag (and metrics/plots) into `out`.

    ``jobs``: 2 runs the world side in a second process (module docstring), 1 in this one;
    default 2 when this process may use two CPUs and the run has at least
    MIN_PIPELINED_TICKS ticks. ``output``: 'effort' (the torque drives the plant) or
    'position' (the law drives the position output stage, whose setpoints drive the robot's
    own position servo: `follower_controller.core.position_output`,
    `plant_sim.core.position_servo`); default: the scenario's (controller.output, which
    plant.command_interface must match).
    """
    if jobs is not None and jobs not in (1, 2):
        raise ValueError(f'jobs must be 1 or 2, got {jobs!r}')
    if duration_s is not None and not (math.isfinite(float(duration_s))
                                       and float(duration_s) > 0.0):
        raise SimulateConfigError(f'duration must be a finite time > 0 s, got {duration_s}')
    try:
        parts: CellParts = assemble(scenario, overrides=overrides)
    except (ValueError, TypeError, KeyError) as exc:
        raise SimulateConfigError(str(exc).strip('"\'')) from exc
    sc = parts.scenario
    dt = parts.plant_config.dt_s
    dt_ns = int(round(dt * 1e9))
    duration = sc.duration_s if duration_s is None else float(duration_s)
    n_steps = int(round(duration / dt))
    if n_steps < 1:
        raise SimulateConfigError(f'duration {duration:g} s is shorter than one step '
                                  f'({dt:g} s)')
    progress = (duration > 3.0 and sys.stderr.isatty()) if progress is None else progress
    if jobs is None:
        jobs = 2 if _cpus() >= 2 and n_steps >= MIN_PIPELINED_TICKS else 1
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f'{out} exists and is not empty')
    out.mkdir(parents=True, exist_ok=True)
    try:
        output = run_output(parts.controller_config, parts.plant_config, output)
    except ValueError as exc:
        raise SimulateConfigError(str(exc)) from exc
    loop = _ClosedLoop(parts, output, dt_ns, n_steps, progress)
    side_args = (parts, out, dt_ns, n_steps, output)
    stage: InProcess | Pipeline = (Pipeline(side_args) if jobs == 2
                                   else InProcess(WorldSide(*side_args)))
    wall0 = time.monotonic()
    _run_blocks(stage, loop, n_steps, wall0)
    wall = time.monotonic() - wall0
    if progress:
        _progress(n_steps, n_steps, wall0, sys.stderr)
        sys.stderr.write('\n')
    metrics = None
    if report:
        from leader_follower_cell.report import report as do_report
        metrics = do_report(out, plots=plots, quiet=quiet, scenario=str(sc.path))
    if not quiet:
        print(f'simulated {duration:.2f} s in {wall:.2f} s wall '
              f'({duration / wall:.1f}x real time), bag: {out}')
    return SimResult(out, n_steps + 1, wall, metrics)


def _run_blocks(stage: InProcess | Pipeline, loop: _ClosedLoop, n_steps: int,
                wall0: float) -> None:
    """Run the loop over the stage's leader blocks, handing back its rows; close the bag.

    On a failure the block's completed ticks are kept, then the bag is closed, and the
    first error is raised.
    """
    k0 = 0  # the block being run: its first tick (its completed rows: loop.filled)
    try:
        while k0 <= n_steps:
            block = stage.next_block()
            loop.run_block(k0, block, wall0)
            stage.put(k0, loop.rows[:loop.filled])
            k0, loop.filled = k0 + loop.filled, 0
            if block.error is not None:
                raise block.error
        stage.close()
    except BaseException:
        # keep what was computed: the block's completed ticks, then a closed bag
        try:
            if loop.filled:
                stage.put(k0, loop.rows[:loop.filled])
            stage.close()
        except BaseException:  # noqa: B902 (the stage failed: the first error is raised)
            stage.abort()
        raise

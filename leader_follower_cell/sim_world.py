"""The simulator's world side: camera, leader, monitor, messages, bag (`WorldSide`).

The camera and the leader see nothing of the loop; the monitor, the messages' encoding and
the bag only read what was computed. So they run as one stage, a block ahead of the closed
loop (:mod:`leader_follower_cell.simulate`), in its process or in a second one
(:mod:`leader_follower_cell.sim_stages`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cell import cdr, topics
from cell.bag import BagWriter
from cell.core.records import CLEARANCE_PREFIX, CONTROLLER_STATE_FIELDS
from cell.core.transforms import matrix_to_quat
from cell.qos import offered_qos_yaml
from leader_follower_cell.assembly import CellParts
from leader_follower_cell.sim_rows import (BLOCK_TICKS, FollowerRow, JOINTS, LeaderBlock,
                                           LeaderRow, N_STATE)

_SOLVE_TIME = CONTROLLER_STATE_FIELDS.index('solve_time_s')
_new = tuple.__new__  # NamedTuples without their Python __new__


class WorldSide:
    """The camera and the leader, a block at a time; the monitor, encoding and bag of a block.

    Args:
        parts: the assembled cell.
        out: the bag directory (created by the caller, empty).
        dt_ns: the tick [ns].
        n_steps: the last tick.
        output: 'effort' (the effort command echo) or 'position' (the position output's echo
            each tick and its setpoints on the cycle).
    """

    def __init__(self, parts: CellParts, out: Path, dt_ns: int, n_steps: int,
                 output: str = 'effort') -> None:
        self.parts = parts
        self.dt_ns, self.n_steps = dt_ns, n_steps
        self.position = output == 'position'
        self._obstacles = {o.id: o for o in parts.scenario.obstacles}
        self._produced: dict[int, tuple[np.ndarray, dict[int, list]]] = {}  # k0: rows, marks
        self.bag = bag = BagWriter(out)
        channel: dict[str, int] = {}  # topic -> bag channel id
        skip = {topics.LEADER_CMD_TWIST, topics.FOLLOWER_EFFORT_FORWARD}
        specs = topics.CONTRACT
        if self.position:
            skip.add(topics.FOLLOWER_EFFORT_COMMAND)
            specs += topics.POSITION_OUTPUT
        for spec in specs:
            if spec.name in skip:
                continue
            channel[spec.name] = bag.add_topic('/' + spec.name, spec.type_name,
                                               qos_yaml=offered_qos_yaml(spec.qos))
        ref = topics.LEADER_REFERENCE
        channel[ref] = bag.add_topic('/' + ref, 'geometry_msgs/msg/PoseStamped',
                                     qos_yaml=offered_qos_yaml('stream'))
        # what cell_state_publisher publishes: the descriptions and tf_static once, at t = 0
        # (before every tick), /tf for the joint states its throttle lets through
        from cell.viewer_bag import ViewerTopics
        self._viewer = ViewerTopics(bag)
        bag.write_batch(self._viewer.start(0))
        self._channels = tuple(channel[name] for name in (
            topics.CLOCK, topics.FOLLOWER_JOINT_STATES, topics.CAMERA_OBSTACLES,
            topics.LEADER_JOINT_STATES, topics.LEADER_STATE, topics.LEADER_EE_POSE,
            topics.LEADER_EE_TWIST, topics.LEADER_EE_ACCEL, topics.LEADER_REFERENCE,
            topics.FOLLOWER_POSITION_COMMAND if self.position else topics.FOLLOWER_EFFORT_COMMAND,
            topics.CONTROLLER_STATE, topics.PLANT_CLEARANCE))
        self._forward = channel.get(topics.FOLLOWER_POSITION_FORWARD)
        # the per-tick topics through the nodes' CDR codecs (bytes out, as over DDS)
        clearance_fields = CLEARANCE_PREFIX + tuple(parts.monitor.pair_names)
        self._js = cdr.JointStateCodec(JOINTS)
        self._motion = cdr.MotionCodec(JOINTS)
        self._tool_every = parts.leader.config.tool_every()  # the tool topics' display rate
        # the records as named values (JointState: name = fields, position = values)
        self._record = cdr.JointStateCodec(CONTROLLER_STATE_FIELDS)
        self._clearance = cdr.JointStateCodec(clearance_fields)

    def produce(self, k0: int) -> LeaderBlock:
        """Step the camera and the leader over the block from tick k0 (module docstring)."""
        from cell.conversions import obstacles_from_records, observation_record
        from plant_sim.core.camera import newest_per_obstacle

        n = min(BLOCK_TICKS, self.n_steps + 1 - k0)
        rows = np.empty((n, LeaderRow.SIZE))
        marks: dict[int, list] = {}  # the camera's marker records, by row
        observations: dict[int, list] = {}
        camera, leader, obstacles = self.parts.camera, self.parts.leader, self._obstacles
        dt = self.dt_ns * 1e-9
        concatenate = np.concatenate
        i, error = 0, None
        try:
            for i in range(n):
                k = k0 + i
                t = k * self.dt_ns * 1e-9
                released = camera.tick(t)
                if released is not None:
                    # (frames released together: each obstacle once, as the camera node)
                    records = [observation_record(obstacles[o.id], o)
                               for o in newest_per_obstacle(released)[0]]
                    marks[i] = records
                    observations[i] = obstacles_from_records(records)  # (as decoded)
                ls = leader.step(t, dt)
                tool = ls.tool
                row = rows[i]
                concatenate((ls.q, ls.v, ls.effort_nm, ls.qdd, tool.position,
                             matrix_to_quat(tool.rotation), tool.linear_velocity,
                             tool.angular_velocity, tool.linear_acceleration,
                             tool.angular_acceleration), out=row[:LeaderRow.REFERENCE])
                if k % topics.REFERENCE_EVERY == 0:
                    ref = ls.reference
                    row[LeaderRow.REFERENCE:LeaderRow.REFERENCE + 3] = ref.position
                    row[LeaderRow.REFERENCE + 3:] = ref.rotation.reshape(-1)
            i = n
        except Exception as exc:  # noqa: B902 (the loop runs the ticks before, then raises)
            error = exc
            observations.pop(i, None)
        self._produced[k0] = (rows[:i], marks)
        return _new(LeaderBlock, (k0, rows[:i], observations, error))

    def record(self, k0: int, follower: np.ndarray) -> None:
        """Check, encode and write ticks k0, k0 + 1, ... of the loop's rows (publish order)."""
        leader_rows, marks = self._produced.pop(k0)
        (c_clock, c_follower, c_camera, c_leader, c_state, c_pose, c_twist, c_accel,
         c_reference, c_command, c_record, c_clearance) = self._channels
        motion, every = self._motion.encode, self._tool_every
        js, record, clearance = self._js.encode, self._record.encode, self._clearance.encode
        check, write_batch, dt_ns = self.parts.monitor.check, self.bag.write_batch, self.dt_ns
        tf = self._viewer.joint_state
        L, F = LeaderRow, FollowerRow
        for i, row in enumerate(follower):
            k = k0 + i
            t_ns = k * dt_ns
            t = t_ns * 1e-9
            lrow = leader_rows[i]
            q, v = row[F.Q:F.Q + 6], row[F.V:F.V + 6]
            tick = [(c_clock, cdr.encode_clock(t_ns), t_ns),
                    (c_follower, js(t_ns, q, v, row[F.EFFORT:F.EFFORT + 6]), t_ns)]
            records = marks.get(i)
            if records is not None:
                tick.append((c_camera, cdr.encode_marker_array(records), t_ns))
            lq, lv, le = lrow[L.Q:L.Q + 6], lrow[L.V:L.V + 6], lrow[L.EFFORT:L.EFFORT + 6]
            tick += ((c_leader, js(t_ns, lq, lv, le), t_ns),
                     (c_state, motion(t_ns, lq, lv, lrow[L.QDD:L.QDD + 6], le), t_ns))
            if every and k % every == 0:   # the tool topics at their display rate
                tick += ((c_pose, cdr.POSE.encode(t_ns, lrow[L.POSE:L.POSE + 7].tolist()),
                          t_ns),
                         (c_twist, cdr.TWIST.encode(t_ns, lrow[L.TWIST:L.TWIST + 6].tolist()),
                          t_ns),
                         (c_accel, cdr.ACCEL.encode(t_ns, lrow[L.ACCEL:L.ACCEL + 6].tolist()),
                          t_ns))
            for rec in (tf('leader', t_ns, lq, t_ns), tf('follower', t_ns, q, t_ns)):
                if rec is not None:
                    tick.append(rec)
            if k % topics.REFERENCE_EVERY == 0:
                R = L.REFERENCE
                tick.append((c_reference, cdr.encode_pose(
                    t_ns, lrow[R:R + 3], matrix_to_quat(lrow[R + 3:R + 12].reshape(3, 3))),
                    t_ns))
            state = row[F.STATE:F.STATE + N_STATE]
            t_cmd = t_ns + int(state[_SOLVE_TIME] * 1e9)
            if self.position:   # the echo: setpoint, its velocity, the law's torque
                S = F.SETPOINT
                tick.append((c_command, js(t_ns, row[S:S + 6], row[S + 6:S + 12],
                                           row[F.TAU:F.TAU + 6]), t_cmd))
                if row[F.DUE]:
                    tick.append((self._forward, cdr.encode_float64_array(row[S:S + 6]), t_cmd))
            else:
                tick.append((c_command, js(t_ns, q, v, row[F.TAU:F.TAU + 6]), t_cmd))
            tick.append((c_record, record(t_ns, state), t_cmd))
            # ground truth at state k
            rep = check(t, q, lq)
            tick.append((c_clearance, clearance(t_ns, [
                t, rep.min_distance_m, float(rep.collision), rep.capsule_min_distance_m,
                *rep.distances_m.tolist()]), t_cmd))
            write_batch(tick)

    def close(self) -> None:
        """Close the bag (summary, footer, metadata.yaml)."""
        self.bag.close()

    def abort(self) -> None:
        """Close the bag after a failure of this stage (a second error is not raised)."""
        try:
            self.bag.close()
        except Exception:  # noqa: B902 (the caller raises the first error)
            pass

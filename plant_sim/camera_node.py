"""``obstacle_camera``: the simulated obstacle camera node.

Usage::

    python -m plant_sim.camera_node --ros-args --params-file config/obstacle_camera.yaml
        -p scenario:=spheres_full_body_elbow_up -p use_sim_time:=true

A :class:`~plant_sim.core.camera.CameraModel` over the scenario's
:class:`~plant_sim.core.world.World` (rate, latency, noise, dropouts, seed: one parameter per
``CameraConfig`` field, the scenario's ``camera:`` section as defaults). Released frames go out
on ``camera/obstacles`` as a ``visualization_msgs/MarkerArray``, one marker per observed
obstacle in the encoding of docs/obstacle_encoding.md (``cell.conversions``), each stamped
with its capture time.

Every MarkerArray starts with a *tick tag*: a ``DELETE`` marker in namespace ``camera_tick``
stamped with the tick time t_k, its id the array's sequence number (0, 1, 2, ... in the order
published; :func:`tick_record`), so a reader counts the arrays it lost (the controller's
``camera_gaps``). Viewers ignore the deletion of a
marker that does not exist, the obstacle decoder skips DELETE markers, and the controller pairs
the message with its tick by that stamp -- exact, and immune to a repeated message, which
pairing by count is not.

- lockstep (``mode:=lockstep``): one ``camera.tick(t_k)`` per tick, in tick order; a
  MarkerArray goes out only on the ticks that release a frame (30 Hz; a released frame whose
  obstacles all dropped out is an array with the tag only), and its tag also tells the
  controller that the ticks since the previous array released none
  (:class:`cell.lockstep.SparseTicks`). The camera does not depend on the follower, so it
  runs ahead of the clock: on clock k its arrays must cover tick k+1 = t_k + ``dt_s``
  (``dt_s`` must be the plant step), so it runs its next ticks until one releases a frame at
  or after k+1, or for ``QUIET_HORIZON_S`` (50 ms) of ticks, and then publishes a tag-only
  array at the last of them (no frame in the horizon: frame dropouts, a slow camera). The
  controller's lockstep barrier then never waits for this node. The arrays are those
  clock-driven ticks would give (same ticks, same order, same noise) and equal ``cell
  simulate``'s (which records the frames only, untagged); none goes out past
  ``lookahead_until_s`` (the run's end, set by ``cell run``). A clock that is not the
  expected one is logged and counted. A repeated clock (the plant resends a tick nobody
  answered) republishes the newest array.
- realtime: starts at the first ``follower/joint_states`` message (its stamp is the run's
  epoch), then ticks on a steady timer every ``dt_s`` (the plant rate) at t = now - epoch and
  publishes only released frames; capture stamps are epoch + capture time (wall clock).

Diagnostics at 1 Hz: ticks, frames captured/released/lost, dropped observations.
"""

from __future__ import annotations

import math
import sys
from typing import Any, Sequence

from cell import topics
from cell.cdr import encode_marker_array
from cell.conversions import diagnostic_msg, MarkerFields, observation_record, stamp_ns
from cell.lockstep import endpoint_counts, node_time_ns, SparseTicks, StartGate
from cell.node_params import (declare_diagnostics_period, declare_mode, declare_scenario,
                              lookahead_until_ns, NodeStartError)
from cell.node_runtime import run_node, steady_timer, Throttle
from cell.params import declare_config
from cell.qos import qos_for
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from visualization_msgs.msg import Marker, MarkerArray

NODE_NAME = 'obstacle_camera'
TICK_NS = 'camera_tick'
# lockstep: the ticks the camera runs ahead of the clock looking for its next frame before it
# publishes a tag-only array [s]; below the controller's stamp_tolerance_s (0.1 s), which
# rejects stamps further ahead of its clock
QUIET_HORIZON_S = 0.05


def tick_record(t_ns: int, frame_id: str = 'world', seq: int = 0) -> MarkerFields:
    """The tick tag of a camera message: a DELETE marker (ns ``camera_tick``) stamped t_k.

    Deleting a marker that does not exist is a no-op for viewers, and the obstacle decoder
    skips DELETE markers; the controller reads the stamp to pair the message with its tick,
    and the id, the array's sequence number ``seq``, to count lost arrays.
    """
    t_ns = int(t_ns)
    return MarkerFields(t_ns // 1_000_000_000, t_ns % 1_000_000_000, frame_id, TICK_NS,
                        int(seq) & 0x7FFFFFFF,
                        Marker.ARROW, Marker.DELETE, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0),
                        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), '')


def frame_bytes(released: Sequence[Any] | None, obstacles_by_id: dict[int, Any],
                tick_ns: int, epoch_ns: int = 0, seq: int = 0) -> bytes:
    """The serialized MarkerArray of one tick: the tick tag, then the observations released.

    The markers are those of ``cell.conversions.observation_to_marker`` (what ``cell
    simulate`` records), written by :func:`cell.cdr.encode_marker_array` without message
    objects (~40x cheaper than building and serializing Markers).

    Args:
        released: ``CameraModel.tick`` output (observations stamped with capture time [s]).
        obstacles_by_id: the scenario's obstacles by id.
        tick_ns: stamp of the tick [ns] (lockstep: the clock; realtime: epoch + t).
        epoch_ns: added to every capture stamp (realtime: the run's wall-clock epoch) [ns].
        seq: the array's sequence number (the tag's id).

    Raises:
        KeyError: an observation of an unknown obstacle id; ValueError: it cannot be encoded.
    """
    records = [tick_record(tick_ns, seq=seq)]
    for o in released or ():
        rec = observation_record(obstacles_by_id[o.id], o)
        if epoch_ns:
            t = epoch_ns + int(round(o.stamp_s * 1e9))
            rec = rec._replace(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)
        records.append(rec)
    return encode_marker_array(records)


class ObstacleCameraNode(Node):
    """The camera in the graph (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters, build world and camera, create the endpoints.

        Args:
            **kwargs: passed to ``Node`` (``context``, ``parameter_overrides``, ...).

        Raises:
            NodeStartError, ParameterError: a bad parameter (named).
        """
        super().__init__(NODE_NAME, **kwargs)
        from plant_sim.core.camera import CameraModel
        from plant_sim.core.config import CameraConfig
        from plant_sim.core.world import World

        self.exit_code: int | None = None
        self.spin_timeout_s = 0.05
        scenario = declare_scenario(self)
        self.mode = declare_mode(self)
        self.config = declare_config(self, CameraConfig, overrides=dict(scenario.camera))
        self.dt_s = float(self.declare_parameter('dt_s', 0.001).value)
        if not (math.isfinite(self.dt_s) and 0.0 < self.dt_s <= 0.1):
            raise NodeStartError(f'{NODE_NAME}: bad parameter dt_s: must be in (0, 0.1] s, '
                                 f'got {self.dt_s}')
        self.world = World(scenario.obstacles)
        self.camera = CameraModel(self.world, self.config)
        self._by_id = {o.id: o for o in scenario.obstacles}
        self._pub = self.create_publisher(MarkerArray, topics.CAMERA_OBSTACLES,
                                          qos_for(topics.CAMERA_OBSTACLES))
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                               qos_for(topics.DIAGNOSTICS))
        self._gate = StartGate(self, [self._pub])
        self.ticks = 0
        self.published = 0   # (also the sequence number of the next array: its tag's id)
        self.errors = 0
        self.superseded = 0  # observations of frames released together, not the newest
        # lockstep ticks, ahead to the next frame (at least one tick, at most
        # QUIET_HORIZON_S), not past lookahead_until_s (the run's end) [s]
        dt_ns = int(round(self.dt_s * 1e9))
        self._ticks = SparseTicks(
            self, self._gate, self._lockstep_tick, self._lockstep_quiet, self._pub.publish,
            dt_ns, horizon_ns=int(round(QUIET_HORIZON_S * 1e9)), until_ns=lookahead_until_ns(
                self, self.declare_parameter('lookahead_until_s', math.inf).value))
        self._epoch_ns: int | None = None
        self._throttle = Throttle(1.0)
        self._start_sub = None
        if self.mode == 'lockstep':
            self._subs = [self._ticks.subscribe()]
        else:
            self._start_sub = self.create_subscription(
                JointState, topics.FOLLOWER_JOINT_STATES, self._on_first_state,
                qos_for(topics.FOLLOWER_JOINT_STATES))
            self._subs = [self._start_sub]
        steady_timer(self, declare_diagnostics_period(self), self._publish_diagnostics)
        self.get_logger().info(
            f'{scenario.name}: {len(self._by_id)} obstacles, {self.config.rate_hz:g} Hz, '
            f'latency {self.config.latency_s * 1e3:g} ms, {self.mode}')

    # -- lockstep -------------------------------------------------------------------------

    def _lockstep_tick(self, t_ns: int) -> bytes | None:
        """Camera tick at t_ns (`SparseTicks`): the array published, None if no frame."""
        return self._tick(t_ns * 1e-9, t_ns, 0)

    def _lockstep_quiet(self, t_ns: int) -> bytes:
        """The tag-only array of t_ns, published: no frame since the previous array."""
        arr = encode_marker_array([tick_record(t_ns, seq=self.published)])
        self._pub.publish(arr)
        self.published += 1
        return arr

    # -- realtime -------------------------------------------------------------------------

    def _on_first_state(self, msg: JointState) -> None:
        if self._epoch_ns is not None:
            return
        self._epoch_ns = stamp_ns(msg.header.stamp)
        steady_timer(self, self.dt_s, self._on_timer)
        self.get_logger().info('started (first follower state)')

    def _on_timer(self) -> None:
        if self._epoch_ns is None or not self._gate.ready():
            return
        if self._start_sub is not None:
            self._subs.remove(self._start_sub)
            self.destroy_subscription(self._start_sub)
            self._start_sub = None
        now = self.get_clock().now().nanoseconds
        t = max((now - self._epoch_ns) * 1e-9, 0.0)
        self._tick(t, now, self._epoch_ns, split=True)

    # -- both -----------------------------------------------------------------------------

    def _tick(self, t_s: float, tick_ns: int, epoch_ns: int,
              split: bool = False) -> bytes | None:
        """Publish the tick's released frame; the array (None: no frame, or ``split``).

        A tick releases no frame most of the time (30 Hz frames, 1 kHz ticks): nothing is
        published. Lockstep: a frame that cannot be encoded goes out as the tag alone (the
        tick is covered). Realtime (``split``): then nothing, and a late tick that released
        several frames publishes one array per frame (a frame holds each obstacle id once).
        """
        self.ticks += 1
        failed = False
        try:
            released = self.camera.tick(t_s)
            if released is None:
                return None  # no frame released this tick: nothing to build or publish
            if released:
                from plant_sim.core.camera import newest_per_obstacle  # (loaded in __init__)
                released, superseded = newest_per_obstacle(released)
                self.superseded += superseded
            arr = frame_bytes(released, self._by_id, tick_ns, epoch_ns, self.published)
        except (ValueError, KeyError) as exc:
            self.errors += 1
            if self._throttle('error'):
                self.get_logger().error(f'camera frame at t = {t_s:.3f} s not published '
                                        f'as obstacles: {exc}')
            failed, released = True, None
            arr = encode_marker_array([tick_record(tick_ns, seq=self.published)])
        if split and failed:
            return None
        if split and released and len({o.stamp_s for o in released}) > 1:
            for stamp in sorted({o.stamp_s for o in released}):
                frame = [o for o in released if o.stamp_s == stamp]
                self._pub.publish(frame_bytes(frame, self._by_id, tick_ns, epoch_ns,
                                              self.published))
                self.published += 1
            return None
        self._pub.publish(arr)
        self.published += 1
        return arr

    def poll(self) -> None:
        """Open the start gate when the tick of clock 0 is waiting for it."""
        self._ticks.drain()

    def _publish_diagnostics(self) -> None:
        c = self.camera
        values = {'ticks': self.ticks, 'published': self.published,
                  'frames_captured': c.frames_captured, 'frames_released': c.frames_released,
                  'frames_lost': c.frames_lost, 'observations_dropped': c.observations_dropped,
                  'observations_superseded': self.superseded,
                  'errors': self.errors + self._ticks.gaps,
                  'clock_out_of_order': self._ticks.out_of_order,
                  'republished': self._ticks.republished,
                  'quiet_messages': self._ticks.quiet_messages,
                  **endpoint_counts([self._pub], self._subs)}
        level = 1 if self.errors or self._ticks.gaps else 0
        self._diag_pub.publish(diagnostic_msg(
            node_time_ns(self, self._ticks.last_clock_ns), f'{NODE_NAME}: camera',
            self.get_name(), level,
            f'{c.frames_released} frames released', values))

    def close(self) -> None:
        """Nothing to flush."""


def main(args: list[str] | None = None) -> int:
    """Run the camera until stopped."""
    return run_node(ObstacleCameraNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())

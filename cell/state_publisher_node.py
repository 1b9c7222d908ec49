"""``cell_state_publisher``: robot_state_publisher for the cell's two arms.

Usage::

    python -m cell.state_publisher_node --ros-args -p use_sim_time:=true
        -p "frame_prefixes:=[leader/, follower/]" -p publish_frequency_hz:=50.0

What a viewer (Foxglove, RViz) needs to draw both arms, from the package URDF
(``config/robots/kr16.urdf``, meshes as ``package://leader_follower_cell/...``) and the arms'
base placements (``config/cell.yaml``), computed by :mod:`cell.core.robot_state` (Pinocchio):

- ``leader/robot_description``, ``follower/robot_description`` (std_msgs/String, reliable,
  keep-last 1, transient-local: a late subscriber gets it): the URDF with every link name
  prefixed by the arm's frame prefix (``frame_prefixes``: ``leader/``, ``follower/``), so both
  arms coexist in one tf tree;
- ``tf_static`` (tf2_msgs/TFMessage, transient-local, once): ``world_frame`` -> each arm's
  ``<prefix>base_link`` (the cell.yaml placement) and every fixed joint (flange, tool0,
  camera_tool, camera), stamped with the node's clock at start (0 on sim time before the
  first ``clock``);
- ``tf`` (tf2_msgs/TFMessage, reliable, keep-last 100, volatile): per arm, one message with
  the six joint edges (``<prefix>base_link`` -> ``<prefix>link_1`` ...) stamped with the
  joint state's stamp, for the first state of every 1 / ``publish_frequency_hz`` period by
  stamp (robot_state_publisher's ``publish_frequency``; 0 = every state): a lockstep run and
  ``cell simulate`` publish the same states.

Input: ``leader/joint_states`` and ``follower/joint_states`` (raw CDR, the cell's codec). A
state that is malformed, has NaN/inf positions, the wrong size or the wrong joint names is
rejected, logged (1 Hz) and counted per arm and kind in ``diagnostics`` (``rejected_<arm>``,
``rejected_<arm>_<kind>``), as the plant and the controller do.

Time: ``use_sim_time`` as every rclpy node (the ``tf_static`` stamp and the diagnostics
stamp); the ``tf`` stamps are the joint states'. Timers run on the steady clock (they also
fire before the first ``clock``).

tf2_msgs has no PyPI wheel: where ``tf2_msgs`` cannot be imported (this package's PyPI-only
stack) the node still publishes the robot descriptions, validates the joint states and
computes every transform (counted as ``tf_unpublished``), but cannot put a TFMessage on
DDS; it says so once at start and in diagnostics (``tf_on_dds: false``). ``cell run`` then
writes ``tf`` and ``tf_static`` into the bag from the recorded joint states
(:func:`cell.viewer_bag.add_viewer_topics`, the same core and throttle).

Diagnostics (``diagnostics``, every ``diagnostics_period_s`` of steady time): states received,
tf messages computed and published, rejects, the endpoint counts the runner waits for.
"""

from __future__ import annotations

import sys
from typing import Any, Callable

from cell import cdr, topics
from cell.conversions import ConversionError, diagnostic_msg
from cell.core.robot_state import (ARMS, ArmTransforms, cell_arms, JOINTS, RobotStateError,
                                   StatePublisherConfig, TfThrottle)
from cell.lockstep import endpoint_counts
from cell.node_runtime import run_node, steady_timer, Throttle
from cell.params import declare_config
from cell.qos import qos_for, viewer_qos
from cell.tf_messages import encode_string, encode_tf_message
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

NODE_NAME = 'cell_state_publisher'
STATE_TOPICS = {'leader': topics.LEADER_JOINT_STATES, 'follower': topics.FOLLOWER_JOINT_STATES}
DESCRIPTION_TOPICS = {'leader': topics.LEADER_ROBOT_DESCRIPTION,
                      'follower': topics.FOLLOWER_ROBOT_DESCRIPTION}


def tf_message_type() -> Any:
    """``tf2_msgs.msg.TFMessage``, or None where tf2_msgs is not installed."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


class _Arm:
    """One arm's input and output state."""

    def __init__(self, name: str, tree: ArmTransforms, frequency_hz: float) -> None:
        self.name = name
        self.tree = tree
        self.throttle = TfThrottle(frequency_hz)
        self.codec = cdr.JointStateCodec(JOINTS)
        self.received = 0
        self.computed = 0
        self.rejected: dict[str, int] = {'malformed': 0, 'nonfinite': 0, 'size': 0,
                                         'names': 0}
        self.last_stamp_ns: int | None = None


def reject_kind(exc: Exception) -> str:
    """The reject counter of a joint-state error (the messages of cell.cdr / conversions)."""
    text = str(exc)
    if 'non-finite' in text:
        return 'nonfinite'
    if 'joint names' in text:
        return 'names'
    if 'values, expected' in text:
        return 'size'
    return 'malformed'


class StatePublisherNode(Node):
    """The state publisher in the graph (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters, load the arms, publish the descriptions and tf_static.

        Args:
            **kwargs: passed to ``Node`` (``context``, ``parameter_overrides``, ...).

        Raises:
            ParameterError, RobotStateError, CellConfigError: a bad parameter (named).
        """
        super().__init__(NODE_NAME, **kwargs)
        self.exit_code: int | None = None
        self.spin_timeout_s = 0.05
        self.config = declare_config(self, StatePublisherConfig)
        try:
            trees = cell_arms(self.config)
        except (OSError, ValueError) as exc:
            raise RobotStateError(f'{NODE_NAME}: cannot load the arms: {exc}') from exc
        self.arms = {name: _Arm(name, tree, self.config.publish_frequency_hz)
                     for name, tree in zip(ARMS, trees)}
        self._throttle = Throttle(1.0)
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                               qos_for(topics.DIAGNOSTICS))
        self._pubs: list[Any] = []  # (the endpoints the runner checks, as the other nodes)
        for name, arm in self.arms.items():
            pub = self.create_publisher(String, DESCRIPTION_TOPICS[name],
                                        viewer_qos(DESCRIPTION_TOPICS[name]))
            pub.publish(encode_string(arm.tree.description))
            self._pubs.append(pub)
        self.static_bytes = encode_tf_message(
            self.get_clock().now().nanoseconds,
            [e for arm in self.arms.values() for e in arm.tree.static()])
        tf_type = tf_message_type()
        self.tf_on_dds = tf_type is not None
        self._tf_pub = None
        if tf_type is not None:
            static_pub = self.create_publisher(tf_type, topics.TF_STATIC,
                                               viewer_qos(topics.TF_STATIC))
            static_pub.publish(self.static_bytes)
            self._tf_pub = self.create_publisher(tf_type, topics.TF, viewer_qos(topics.TF))
            self._pubs += [static_pub, self._tf_pub]
        else:
            self.get_logger().warning(
                'tf2_msgs is not installed (no PyPI wheel): publishing the robot descriptions '
                'only; tf and tf_static are computed but not put on DDS')
        # the newest tf bytes per arm (what was, or would have been, published)
        self.last_tf: dict[str, bytes] = {}
        self.tf_published = 0
        self.tf_unpublished = 0
        self._subs = [self.create_subscription(
            JointState, STATE_TOPICS[name], self._on_state(arm),
            qos_for(STATE_TOPICS[name]), raw=True) for name, arm in self.arms.items()]
        steady_timer(self, self.config.diagnostics_period_s, self._publish_diagnostics)
        prefixes = ', '.join(a.tree.prefix for a in self.arms.values())
        self.get_logger().info(
            f'{len(ARMS)} arms ({prefixes}) in {self.config.world_frame}, tf at '
            f'{self.config.publish_frequency_hz:g} Hz by stamp'
            f'{"" if self.tf_on_dds else " (not on DDS: no tf2_msgs)"}')

    # -- input ----------------------------------------------------------------------------

    def _on_state(self, arm: _Arm) -> Callable[[bytes], None]:
        decode, due, moving = arm.codec.decode, arm.throttle.due, arm.tree.moving

        def on_bytes(raw: bytes) -> None:
            arm.received += 1
            try:
                js = decode(raw, require=('position',))
            except ConversionError as exc:
                kind = reject_kind(exc)
                arm.rejected[kind] += 1
                if self._throttle(f'reject_{arm.name}'):
                    self.get_logger().warning(
                        f'rejected {STATE_TOPICS[arm.name]} ({kind}): {exc} (rejected so '
                        f'far: {arm.rejected})')
                return
            if not due(js.stamp_ns):
                return
            arm.last_stamp_ns = js.stamp_ns
            data = encode_tf_message(js.stamp_ns, moving(js.position))
            arm.computed += 1
            self.last_tf[arm.name] = data
            if self._tf_pub is not None:
                self._tf_pub.publish(data)
                self.tf_published += 1
            else:
                self.tf_unpublished += 1

        return on_bytes

    # -- diagnostics ----------------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        """Counters: states received, tf computed / published, rejects per arm and kind."""
        out: dict[str, Any] = {'tf_on_dds': self.tf_on_dds, 'tf_published': self.tf_published,
                               'tf_unpublished': self.tf_unpublished}
        for name, arm in self.arms.items():
            out[f'received_{name}'] = arm.received
            out[f'tf_{name}'] = arm.computed
            out[f'rejected_{name}'] = sum(arm.rejected.values())
            out.update({f'rejected_{name}_{k}': v for k, v in arm.rejected.items()})
        return out

    def _publish_diagnostics(self) -> None:
        s = self.summary()
        rejected = sum(s[f'rejected_{n}'] for n in ARMS)
        level = 1 if rejected else 0
        msg = (f'{s["tf_leader"]} + {s["tf_follower"]} tf messages'
               + ('' if self.tf_on_dds else ' (not on DDS: no tf2_msgs)')
               + (f', {rejected} joint states rejected' if rejected else ''))
        self._diag_pub.publish(diagnostic_msg(
            self.get_clock().now().nanoseconds, f'{NODE_NAME}: state publisher',
            self.get_name(), level, msg, {**s, **endpoint_counts(self._pubs, self._subs)}))

    def poll(self) -> None:
        """Nothing to poll: every output follows an input."""

    def close(self) -> None:
        """Nothing to flush."""


def main(args: list[str] | None = None) -> int:
    """Run the state publisher until stopped."""
    return run_node(StatePublisherNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())

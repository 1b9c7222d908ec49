"""The viewer topics of a bag: ``/tf``, ``/tf_static`` and both ``robot_description``s.

What ``cell_state_publisher`` publishes (:mod:`cell.state_publisher_node`), as bag records,
from the same core (:mod:`cell.core.robot_state`), throttle and encoders
(:mod:`cell.tf_messages`):

- :class:`ViewerTopics` registers the four topics on a :class:`cell.bag.BagWriter` and gives
  the records to write: :meth:`ViewerTopics.start` (each arm's description and
  ``/tf_static``, once) and :meth:`ViewerTopics.joint_state` (an arm's ``/tf`` for the
  joint states the throttle lets through, stamped with the state's stamp). ``cell simulate``
  writes them beside its per-tick topics (log time = the sim time of the joint state);
- :func:`add_viewer_topics` adds them to a recorded bag that lacks them (tf2_msgs has no PyPI
  wheel, so on this stack the live node cannot publish TFMessage over DDS): it rewrites the
  bag with every message it had plus the viewer topics, each ``/tf`` logged at its joint
  state's log time, the descriptions and ``/tf_static`` at the bag's first log time. A bag
  that has ``/tf`` already (a stack with tf2_msgs) is left as it is.
"""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import tempfile
import numpy as np

from cell import topics
from cell.bag import BagReader, BagWriter, qos_profiles_to_yaml
from cell.cdr import JointStateCodec
from cell.conversions import ConversionError
from cell.qos import offered_qos_yaml
from cell.core.robot_state import ARMS, cell_arms, JOINTS, StatePublisherConfig, TfThrottle
from cell.tf_messages import encode_string, encode_tf_message

_STATE_TOPICS = {'leader': topics.LEADER_JOINT_STATES, 'follower': topics.FOLLOWER_JOINT_STATES}
_DESCRIPTIONS = {'leader': topics.LEADER_ROBOT_DESCRIPTION,
                 'follower': topics.FOLLOWER_ROBOT_DESCRIPTION}


class ViewerTopics:
    """The viewer topics' channels on one bag, and their records (module docstring).

    Args:
        bag: the writer (topics registered here, as absolute names).
        config: the state publisher's settings (prefixes, world frame, frequency).
    """

    def __init__(self, bag: BagWriter, config: StatePublisherConfig | None = None) -> None:
        self.config = config or StatePublisherConfig()
        self.arms = dict(zip(ARMS, cell_arms(self.config)))
        self.throttles = {name: TfThrottle(self.config.publish_frequency_hz) for name in ARMS}
        spec = {t.name: t for t in topics.VIEWER}
        self.channels = {name: bag.add_topic('/' + name, spec[name].type_name,
                                             qos_yaml=offered_qos_yaml(spec[name].qos))
                         for name in spec}
        self.tf_written = 0

    def start(self, t_ns: int) -> list[tuple[int, bytes, int]]:
        """(channel, bytes, log time) of both descriptions and ``/tf_static``, stamped t_ns."""
        out = [(self.channels[_DESCRIPTIONS[name]], encode_string(arm.description), t_ns)
               for name, arm in self.arms.items()]
        static = [e for arm in self.arms.values() for e in arm.static()]
        out.append((self.channels[topics.TF_STATIC], encode_tf_message(t_ns, static), t_ns))
        return out

    def joint_state(self, arm: str, stamp_ns: int, q: np.ndarray,
                    log_ns: int) -> tuple[int, bytes, int] | None:
        """The ``/tf`` record of an arm's joint state, or None when the throttle skips it."""
        if not self.throttles[arm].due(stamp_ns):
            return None
        self.tf_written += 1
        return (self.channels[topics.TF],
                encode_tf_message(stamp_ns, self.arms[arm].moving(q)), log_ns)


def add_viewer_topics(bag_dir: str | os.PathLike[str],
                      config: StatePublisherConfig | None = None) -> int:
    """Add ``/tf``, ``/tf_static`` and the descriptions to a bag without ``/tf``.

    The bag is rewritten (a new ``.mcap`` and ``metadata.yaml`` replace the old ones, other
    files in the directory stay); descriptions already in it are kept, not doubled. Joint
    states that do not decode (the state publisher would reject them) get no ``/tf``.

    Returns:
        The ``/tf`` messages added (0: the bag had ``/tf`` already, or no joint states).

    Raises:
        BagError: the bag cannot be read or written.
    """
    src = Path(bag_dir)
    with BagReader(src) as reader:
        names = {n.lstrip('/') for n in reader.topics}
        if topics.TF in names:
            return 0
        scratch = Path(tempfile.mkdtemp(prefix='.viewer-', dir=src.parent))
        dst = scratch / src.name
        try:
            with BagWriter(dst, custom_data={'viewer_topics': 'cell.viewer_bag'}) as writer:
                for info in reader.topics.values():
                    writer.add_topic(info.name, info.type_name,
                                     qos_yaml=qos_profiles_to_yaml(info.offered_qos),
                                     type_hash=info.type_hash or None)
                viewer = ViewerTopics(writer, config)
                have = {viewer.channels[t] for t in _DESCRIPTIONS.values() if t in names}
                codec = JointStateCodec(JOINTS)
                arm_of = {'/' + t: arm for arm, t in _STATE_TOPICS.items()}
                started = False
                for msg in reader.messages():
                    if not started:
                        writer.write_batch(r for r in viewer.start(msg.log_time_ns)
                                           if r[0] not in have)
                        started = True
                    writer.write(msg.topic, msg.data, msg.log_time_ns)
                    arm = arm_of.get(msg.topic)
                    if arm is None:
                        continue
                    try:
                        js = codec.decode(msg.data, require=('position',))
                    except ConversionError:
                        continue
                    rec = viewer.joint_state(arm, js.stamp_ns, js.position, msg.log_time_ns)
                    if rec is not None:
                        writer.write_batch([rec])
                added = viewer.tf_written
            _replace_storage(src, dst)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
    return added


def _replace_storage(bag: Path, new: Path) -> None:
    """Move the new bag's ``.mcap`` and ``metadata.yaml`` over the old ones."""
    old = list(bag.glob('*.mcap'))
    names = {f.name for f in new.iterdir()}
    for f in new.iterdir():
        os.replace(f, bag / f.name)
    for f in old:
        if f.name not in names:
            f.unlink()

"""What robot_state_publisher computes, for the cell's two arms: URDF text and transforms.

robot_state_publisher has no PyPI wheel; this is its core, on Pinocchio. For one arm placed in
the world (``config/cell.yaml``) with a frame prefix (``leader/``, ``follower/``):

- :func:`prefixed_urdf`: the URDF with every link name prefixed (and so every joint's parent
  and child), the text published as that arm's ``robot_description``, so that both arms
  coexist in one viewer without clashing frame names;
- :class:`ArmTransforms`: the tf tree of the URDF, one edge per URDF joint, parent link ->
  child link, as robot_state_publisher publishes it: the movable joints' edges at a joint
  configuration (:meth:`ArmTransforms.moving`, for ``/tf``), the fixed joints' edges and the
  world -> base edge (:meth:`ArmTransforms.static`, for ``/tf_static``). Forward kinematics
  by Pinocchio (``framesForwardKinematics`` on the URDF's model, the base at identity; the
  edge parent -> child is ``oMf[parent]^-1 oMf[child]``);
- :class:`TfThrottle`: robot_state_publisher's ``publish_frequency`` by stamp: the first joint
  state of every period (stamps k / f) is published, so a lockstep run and ``cell simulate``
  publish the same states whatever the wall clock did.

Pure core: numpy, pinocchio, xml; no ROS imports.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path
from typing import NamedTuple, Sequence
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin

from cell.core.robot import RobotModel
from cell.core.transforms import matrix_to_quat

# the two arms of the cell (frame prefixes leader/, follower/) and their joints
ARMS = ('leader', 'follower')
JOINTS = RobotModel.JOINT_NAMES

MOVABLE = ('revolute', 'continuous', 'prismatic')


class RobotStateError(ValueError):
    """A URDF, prefix or joint configuration the state publisher cannot use (named)."""


class Edge(NamedTuple):
    """One transform of the tf tree: parent frame -> child frame.

    translation (3,) [m] and rotation quaternion (x, y, z, w) of the child frame in the parent
    frame (geometry_msgs/Transform).
    """

    parent: str
    child: str
    translation: np.ndarray
    quaternion: np.ndarray


class UrdfJoint(NamedTuple):
    """A URDF joint as the tf tree needs it: name, type, parent and child link names."""

    name: str
    type: str
    parent: str
    child: str


def _root(urdf_text: str) -> ET.Element:
    try:
        root = ET.fromstring(urdf_text)
    except ET.ParseError as exc:
        raise RobotStateError(f'robot_description is not XML: {exc}') from None
    if root.tag != 'robot':
        raise RobotStateError(f'robot_description: root element is <{root.tag}>, not <robot>')
    return root


def urdf_joints(urdf_text: str) -> list[UrdfJoint]:
    """The joints of a URDF in file order (name, type, parent link, child link).

    Raises:
        RobotStateError: not a URDF, or a joint without its name, type, parent or child.
    """
    out = []
    for i, j in enumerate(_root(urdf_text).findall('joint')):
        parent, child = j.find('parent'), j.find('child')
        name, kind = j.get('name'), j.get('type')
        if (not name or not kind or parent is None or child is None
                or not parent.get('link') or not child.get('link')):
            raise RobotStateError(f'robot_description: joint[{i}] ({name!r}) needs a name, a '
                                  'type, <parent link=...> and <child link=...>')
        out.append(UrdfJoint(name, kind, parent.get('link', ''), child.get('link', '')))
    return out


def check_prefix(prefix: str, field: str = 'frame_prefix') -> str:
    """A tf frame prefix: '' or names joined by '/', ending in '/' (``leader/``).

    Raises:
        RobotStateError: a prefix with spaces, a leading '/', or not ending in '/'.
    """
    if prefix and (not prefix.endswith('/') or prefix.startswith('/') or '//' in prefix
                   or any(c.isspace() for c in prefix)):
        raise RobotStateError(f'{field} {prefix!r} must be empty or like "leader/" (no leading '
                              'or double "/", no spaces, ending in "/")')
    return prefix


def prefixed_urdf(urdf_text: str, prefix: str) -> str:
    """The URDF with every link name (link, joint parent and child) prefixed by ``prefix``.

    Meshes, origins and the rest are unchanged (mesh URIs stay ``package://...``).
    """
    check_prefix(prefix)
    root = _root(urdf_text)
    if not prefix:
        return urdf_text
    for link in root.findall('link'):
        link.set('name', prefix + link.get('name', ''))
    for joint in root.findall('joint'):
        for tag in ('parent', 'child'):
            el = joint.find(tag)
            if el is not None and el.get('link') is not None:
                el.set('link', prefix + el.get('link', ''))
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding='unicode') + '\n'


def _edge(parent: str, child: str, M: pin.SE3) -> Edge:
    return Edge(parent, child, np.array(M.translation), matrix_to_quat(np.array(M.rotation)))


class ArmTransforms:
    """The tf tree of one arm (module docstring).

    Args:
        urdf_path: the arm's URDF (``config/robots/kr16.urdf``).
        base_pose: 4x4 pose of the URDF's root link in ``world_frame``.
        prefix: tf frame prefix of every link (``leader/``).
        world_frame: the fixed frame the base is placed in (not prefixed).
        joint_names: the joint order of the configurations given to :meth:`moving`.

    Raises:
        RobotStateError: a bad prefix, a URDF whose movable joints are not ``joint_names``, or
            a base pose that is not a rigid transform.
    """

    def __init__(self, urdf_path: str | Path, *, base_pose: np.ndarray, prefix: str,
                 world_frame: str = 'world',
                 joint_names: Sequence[str] = ('joint_a1', 'joint_a2', 'joint_a3', 'joint_a4',
                                               'joint_a5', 'joint_a6')) -> None:
        self.prefix = check_prefix(prefix)
        self.world_frame = world_frame
        self.urdf_text = Path(urdf_path).read_text(encoding='utf-8')
        self.description = prefixed_urdf(self.urdf_text, prefix)
        self.joints = urdf_joints(self.urdf_text)
        self.model = pin.buildModelFromXML(self.urdf_text)
        self.data = self.model.createData()
        self.joint_names = tuple(joint_names)
        movable = tuple(j.name for j in self.joints if j.type in MOVABLE)
        if tuple(sorted(movable)) != tuple(sorted(self.joint_names)):
            raise RobotStateError(f'{urdf_path}: movable joints {list(movable)} are not '
                                  f'{list(self.joint_names)}')
        # q index of each joint name (Pinocchio's order is the tree's)
        self._q_index = np.array([self.model.idx_qs[self.model.getJointId(n)]
                                  for n in self.joint_names])
        T = np.asarray(base_pose, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not np.allclose(
                T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9):
            raise RobotStateError('base_pose must be a finite 4x4 rigid transform')
        self.base_pose = T
        roots = ({j.parent for j in self.joints} - {j.child for j in self.joints})
        if len(roots) != 1:
            raise RobotStateError(f'{urdf_path}: the links form no single tree (roots {roots})')
        self.root_link = roots.pop()
        self._frame = {}
        for j in self.joints:
            for link in (j.parent, j.child):
                if not self.model.existFrame(link, pin.FrameType.BODY):
                    raise RobotStateError(f'{urdf_path}: link {link!r} has no Pinocchio frame')
                self._frame[link] = self.model.getFrameId(link, pin.FrameType.BODY)
        self._moving = [j for j in self.joints if j.type in MOVABLE]
        self._fixed = [j for j in self.joints if j.type not in MOVABLE]
        self._q = pin.neutral(self.model)

    def frame(self, link: str) -> str:
        """The tf frame name of a URDF link (prefixed)."""
        return self.prefix + link

    def _edges(self, joints: Sequence[UrdfJoint], q: np.ndarray) -> list[Edge]:
        pin.framesForwardKinematics(self.model, self.data, q)
        oMf = self.data.oMf
        out = []
        for j in joints:
            M = oMf[self._frame[j.parent]].actInv(oMf[self._frame[j.child]])
            out.append(_edge(self.prefix + j.parent, self.prefix + j.child, M))
        return out

    def static(self) -> list[Edge]:
        """The edge world -> root link, then one per fixed joint (for ``/tf_static``)."""
        base = pin.SE3(self.base_pose[:3, :3].copy(), self.base_pose[:3, 3].copy())
        return [_edge(self.world_frame, self.prefix + self.root_link, base),
                *self._edges(self._fixed, pin.neutral(self.model))]

    def moving(self, q: np.ndarray) -> list[Edge]:
        """One edge per movable joint at ``q`` (``joint_names`` order) [rad] (for ``/tf``).

        Raises:
            RobotStateError: q is not one finite value per joint.
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (len(self.joint_names),) or not np.all(np.isfinite(q)):
            raise RobotStateError(f'q must be {len(self.joint_names)} finite numbers, got '
                                  f'{q!r}')
        self._q[self._q_index] = q
        return self._edges(self._moving, self._q)


@dataclass(frozen=True)
class StatePublisherConfig:
    """Settings of the state publisher (one ROS parameter per field).

    Attributes:
        cell_config: the cell layout file (arms' URDFs and base poses), relative to config/.
        frame_prefixes: tf frame prefix of the leader's and of the follower's links.
        world_frame: the fixed frame both bases are placed in.
        publish_frequency_hz: highest rate of an arm's ``/tf`` [Hz] (robot_state_publisher's
            ``publish_frequency``), by joint-state stamp; 0 = every joint state.
        diagnostics_period_s: period of the ``diagnostics`` message [s].
    """

    cell_config: str = 'cell.yaml'
    frame_prefixes: tuple[str, ...] = ('leader/', 'follower/')
    world_frame: str = 'world'
    publish_frequency_hz: float = 50.0
    diagnostics_period_s: float = 1.0

    def __post_init__(self) -> None:
        """Raise :class:`RobotStateError` naming the first bad field."""
        if len(self.frame_prefixes) != 2:
            raise RobotStateError(f'frame_prefixes must be two prefixes (leader, follower), '
                                  f'got {list(self.frame_prefixes)}')
        for p in self.frame_prefixes:
            check_prefix(p, 'frame_prefixes')
        if self.frame_prefixes[0] == self.frame_prefixes[1]:
            raise RobotStateError(f'frame_prefixes must differ, got {list(self.frame_prefixes)}')
        if not self.world_frame or self.world_frame.startswith('/') or any(
                c.isspace() for c in self.world_frame):
            raise RobotStateError(f'world_frame {self.world_frame!r} must be a frame name')
        if self.world_frame in self.frame_prefixes or any(
                self.world_frame.startswith(p) for p in self.frame_prefixes if p):
            raise RobotStateError(f'world_frame {self.world_frame!r} clashes with a prefix')
        if not (math.isfinite(self.publish_frequency_hz)
                and 0.0 <= self.publish_frequency_hz <= 10_000.0):
            raise RobotStateError(f'publish_frequency_hz must be in [0, 10000] Hz, got '
                                  f'{self.publish_frequency_hz}')
        if not 0.0 < self.diagnostics_period_s <= 3600.0:
            raise RobotStateError(f'diagnostics_period_s must be in (0, 3600] s, got '
                                  f'{self.diagnostics_period_s}')


class TfThrottle:
    """Which joint states go out on ``/tf``: the first of each period, by stamp.

    Args:
        frequency_hz: publish frequency [Hz]; 0 = every state newer than the last.
    """

    def __init__(self, frequency_hz: float) -> None:
        self.period_ns = int(round(1e9 / frequency_hz)) if frequency_hz > 0.0 else 0
        self._last: int | None = None  # last published bucket (or stamp when period is 0)

    def due(self, stamp_ns: int) -> bool:
        """True when the state stamped ``stamp_ns`` is to be published (then remembered).

        A state of a period already published, or older than the last published, is not
        (a repeated lockstep state, a late one).
        """
        key = stamp_ns // self.period_ns if self.period_ns else stamp_ns
        if self._last is not None and key <= self._last:
            return False
        self._last = key
        return True


def cell_arms(config: StatePublisherConfig) -> tuple[ArmTransforms, ArmTransforms]:
    """The leader's and the follower's tf trees from the cell layout (``config/cell.yaml``)."""
    from cell.core.cell_config import load_cell_config

    cell = load_cell_config(config.cell_config)
    return tuple(  # type: ignore[return-value]
        ArmTransforms(p.urdf, base_pose=p.base_pose, prefix=prefix,
                      world_frame=config.world_frame)
        for p, prefix in zip((cell.leader, cell.follower), config.frame_prefixes))

"""QoS profiles of the topic contract (keys used in cell.topics.CONTRACT).

| key | reliability | history | durability | why |
|---|---|---|---|---|
| stream | reliable | keep last 1000 | volatile | 1 kHz streams (and the camera's per-tick arrays in lockstep): a reliable keep-last writer drops what a slow reader has not acknowledged once its history is full, so the depth is how long a reader -- the recorder on a loaded machine -- may stall without loss: 1 s (depth 100 lost ticks in CI-like load; 10 loses on > 10 ms stalls, NOTES.md). Readers that must not queue (the realtime controller, the plant's commands) keep only the newest sample |
| latest | reliable | keep last 10 | volatile | markers, teleop, diagnostics: only recent samples matter |
| clock | reliable | keep last 1000 | volatile | /clock (1 kHz in lockstep, recorded: as stream); a reliable writer also matches rclpy's best-effort TimeSource reader |
| tf | reliable | keep last 100 | volatile | /tf (cell.topics.VIEWER): tf2_ros TransformBroadcaster's profile |
| latched | reliable | keep last 1 | transient local | /tf_static and the robot_descriptions: StaticTransformBroadcaster's and robot_state_publisher's, so a late reader gets them |
"""  # noqa: E501

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from cell.topics import BY_NAME, VIEWER

PROFILES: dict[str, QoSProfile] = {
    'stream': QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE),
    'latest': QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE),
    'clock': QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE),
    'tf': QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE),
    'latched': QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL),
}
_VIEWER = {t.name: t for t in VIEWER}


def qos_for(topic: str) -> QoSProfile:
    """The QoS profile of a contract topic (relative name)."""
    return PROFILES[BY_NAME[topic].qos]


def viewer_qos(topic: str) -> QoSProfile:
    """The QoS profile of a viewer topic (``cell.topics.VIEWER``: tf, descriptions)."""
    return PROFILES[_VIEWER[topic].qos]


def latest_only_qos(topic: str) -> QoSProfile:
    """The contract QoS of ``topic`` with keep-last depth 1 (a realtime reader of a stream).

    A realtime consumer that falls behind must answer the newest sample, not work through a
    backlog (depth 100 would queue up to 100 ms of stale states at 1 kHz). Reliable and
    volatile as the contract, so it matches the same writers.
    """
    base = qos_for(topic)
    return QoSProfile(depth=1, history=base.history, reliability=base.reliability,
                      durability=base.durability)


def offered_qos_yaml(key: str) -> str:
    """The rosbag2 `offered_qos_profiles` YAML of a profile key (for bags we write)."""
    from cell.bag import QosProfile, qos_profiles_to_yaml

    p = PROFILES[key]
    return qos_profiles_to_yaml([QosProfile(
        history='keep_last', depth=int(p.depth),
        reliability='reliable' if p.reliability == ReliabilityPolicy.RELIABLE else 'best_effort',
        durability='volatile' if p.durability == DurabilityPolicy.VOLATILE
        else 'transient_local')])

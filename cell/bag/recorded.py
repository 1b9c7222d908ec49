"""What a bag holds, as :class:`cell.bag.BagReader` gives it: messages and topics."""

from __future__ import annotations

from typing import NamedTuple

from cell.bag.rosbag2_yaml import QosProfile


class BagMessage(NamedTuple):
    """One recorded message."""

    topic: str
    type_name: str
    log_time_ns: int
    data: bytes


class TopicInfo(NamedTuple):
    """One recorded topic."""

    name: str
    type_name: str
    message_count: int
    offered_qos: tuple[QosProfile, ...]
    type_hash: str


def match_topic(name: str, wanted: set[str] | None) -> bool:
    return wanted is None or name.lstrip('/') in wanted

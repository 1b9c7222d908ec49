"""rosbag2's YAML: ``metadata.yaml``'s name and version, and the offered QoS profiles.

rosbag2 stores each topic's offered QoS profiles as YAML (metadata version 9: enum names,
durations sec/nsec), in ``metadata.yaml`` and in every MCAP channel's metadata;
:class:`QosProfile` is one such profile. :func:`dump_yaml` and :func:`load_yaml` are the
emitter and loader that ``metadata.yaml`` is written and read with.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping, NamedTuple, Sequence

import yaml

ROS_DISTRO = 'jazzy'
METADATA_VERSION = 9
METADATA_FILE = 'metadata.yaml'
INFINITE_NS = 2**63 - 1  # rclpy's and rmw's infinite duration (RMW_DURATION_INFINITE) [ns]
# libyaml's emitter and parser when present: the same text and data as PyYAML's safe ones
# (test_bag.py), ~5x faster (metadata.yaml is rewritten at every flush, and every topic's QoS
# YAML is parsed when it is added).
_YAML_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)
_YAML_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)

_HISTORY = ('system_default', 'keep_last', 'keep_all', 'unknown')
_RELIABILITY = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
_DURABILITY = ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available')
_LIVELINESS = ('system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
               'best_available')


class QosProfile(NamedTuple):
    """One offered QoS profile as rosbag2 stores it (durations in [ns])."""

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    def to_yaml_dict(self) -> dict[str, Any]:
        """Return the mapping rosbag2 writes (``yaml.hpp``, version 9)."""
        def dur(ns: int) -> dict[str, int]:
            return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}

        return {
            'history': self.history,
            'depth': self.depth,
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': dur(self.deadline_ns),
            'lifespan': dur(self.lifespan_ns),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': dur(self.liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_yaml_dict(cls, item: Mapping[str, Any]) -> QosProfile:
        """Parse one profile written by rosbag2 version 9 (names) or 4-8 (integers)."""
        def enum(key: str, names: tuple[str, ...]) -> str:
            value = item.get(key, 'unknown')
            if isinstance(value, int):
                return names[value] if 0 <= value < len(names) else 'unknown'
            value = str(value).lower()
            return value if value in names else 'unknown'

        def dur(key: str) -> int:
            value = item.get(key) or {}
            ns = int(value.get('sec', 0)) * 1_000_000_000 + int(value.get('nsec', 0))
            return min(ns, INFINITE_NS)

        return cls(
            history=enum('history', _HISTORY),
            depth=int(item.get('depth', 0)),
            reliability=enum('reliability', _RELIABILITY),
            durability=enum('durability', _DURABILITY),
            deadline_ns=dur('deadline'),
            lifespan_ns=dur('lifespan'),
            liveliness=enum('liveliness', _LIVELINESS),
            liveliness_lease_duration_ns=dur('liveliness_lease_duration'),
            avoid_ros_namespace_conventions=bool(
                item.get('avoid_ros_namespace_conventions', False)),
        )


def dump_yaml(data: Any) -> str:
    """Block-style YAML of plain data, keys in insertion order (as ``yaml.safe_dump``)."""
    return yaml.dump(data, Dumper=_YAML_DUMPER, sort_keys=False, default_flow_style=False)


def load_yaml(text: str) -> Any:
    """Plain data of a YAML document (as ``yaml.safe_load``)."""
    return yaml.load(text, Loader=_YAML_LOADER)


def qos_profiles_to_yaml(profiles: Iterable[QosProfile]) -> str:
    """Serialize offered profiles as the YAML string rosbag2 stores in MCAP channel metadata."""
    items = [p.to_yaml_dict() for p in profiles]
    if not items:
        return ''
    return dump_yaml(items).rstrip('\n')


def parse_qos_profiles(value: str | Sequence[Mapping[str, Any]] | None) -> list[QosProfile]:
    """Parse ``offered_qos_profiles``: a YAML string (MCAP, metadata <= 8) or a list (v9).

    Raises:
        ValueError: the value is not YAML or not a list of profile mappings.
    """
    if not value:
        return []
    items = load_yaml(value) if isinstance(value, str) else value
    if not items:
        return []
    if not isinstance(items, list) or not all(isinstance(i, Mapping) for i in items):
        raise ValueError(f'offered_qos_profiles is not a list of mappings: {value!r}')
    return [QosProfile.from_yaml_dict(i) for i in items]

"""Message definitions of the types a bag records, from rosbags' Jazzy typestore."""

from __future__ import annotations

from typing import Any, NamedTuple

from cell.bag.errors import BagError

_TYPESTORE: Any = None


def jazzy_typestore() -> Any:
    """Return the shared rosbags ``Stores.ROS2_JAZZY`` typestore (created on first use)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import get_typestore, Stores
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


class MessageDefinition(NamedTuple):
    """Schema text (``ros2msg``, nested definitions appended) and RIHS01 hash of a type."""

    type_name: str
    encoding: str
    text: str
    type_hash: str


def message_definition(type_name: str) -> MessageDefinition:
    """Look a type (``pkg/msg/Name``) up in the Jazzy typestore.

    Raises:
        BagError: the type is unknown to the typestore.
    """
    store = jazzy_typestore()
    if type_name not in store.fielddefs:
        raise BagError(type_name, 'message type not in the rosbags ROS2_JAZZY typestore; pass '
                                  'msgdef= and type_hash= to add_topic()')
    text, _md5 = store.generate_msgdef(type_name, ros_version=2)
    encoding = 'ros2idl' if text.startswith('=' * 80 + '\nIDL: ') else 'ros2msg'
    return MessageDefinition(type_name, encoding, text, store.hash_rihs01(type_name))

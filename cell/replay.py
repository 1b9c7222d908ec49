"""Replay scheduling, ``ros2 bag play``-style (pure: no rclpy, no messages).

:func:`schedule` turns the messages of a bag into :class:`ReplayEvent` s, each with the wall-clock
offset from the start of the replay at which it is due. The node shell
(:mod:`leader_sim.replay_node`) sleeps until each offset and publishes.

Time mapping: with ``t_ref = bag start + start_offset`` a message logged at ``t`` is due at
``(t - t_ref) / rate`` after the replay starts; messages before ``t_ref`` are skipped. With
``loop`` the bag restarts right after its last message (each pass lasts
``(t_last - t_ref) / rate``, at least 1 ms) and plays again from ``t_ref``.

Clock: with ``clock`` an event on :data:`CLOCK_TOPIC` carries the bag time, either before each
message whose time differs from the previous clock (``clock_rate_hz == 0``) or every
``1 / clock_rate_hz`` of wall time (``bag time = t_ref + elapsed * rate``). A ``/clock`` topic in
the bag is then not replayed (there would be two clocks).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Callable, Iterable, Iterator, NamedTuple

CLOCK_TOPIC = '/clock'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
MIN_LOOP_NS = 1_000_000


class ReplayError(Exception):
    """A replay setting is invalid; ``field`` names it."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        """Keep the offending field and value."""
        super().__init__(f'{field}={value!r}: {reason}')
        self.field = field
        self.value = value


def _norm(name: str) -> str:
    return name.strip('/')


def parse_remap(rule: str) -> tuple[str, str]:
    """Parse ``old:=new`` into ``(old, new)``.

    Raises:
        ReplayError: not of that form.
    """
    old, sep, new = rule.partition(':=')
    if not sep or not _norm(old) or not _norm(new):
        raise ReplayError('remap', rule, 'expected old_topic:=new_topic')
    return old, new


@dataclass(frozen=True)
class ReplayConfig:
    """Replay settings (ROS parameters and ``ros2 bag play``-style flags).

    Attributes:
        bag: rosbag2 directory, bare ``.mcap`` or ``.db3``.
        rate: playback speed factor [-].
        loop: restart at the end.
        start_offset_s: skip this much of the bag's beginning [s].
        topics: replay only these (bag names, leading ``/`` optional); empty = all.
        remap: ``old:=new`` rules applied to the bag's names.
        clock: publish ``/clock`` from the bag's time.
        clock_rate_hz: ``/clock`` rate [Hz]; 0 = one before each message.
        wait_for_subscribers: before starting, wait until each publisher has this many
            subscribers (at most ``wait_timeout_s``).
        wait_timeout_s: longest wait for subscribers [s].
        startup_delay_s: extra wait before the first message, after publishers exist [s].
        qos_depth: keep-last depth of the publishers [messages].
        allow_truncated: replay the complete chunks of a truncated bag instead of refusing.
    """

    bag: str = ''
    rate: float = 1.0
    loop: bool = False
    start_offset_s: float = 0.0
    topics: tuple[str, ...] = ()
    remap: tuple[str, ...] = ()
    clock: bool = False
    clock_rate_hz: float = 0.0
    wait_for_subscribers: int = 0
    wait_timeout_s: float = 10.0
    startup_delay_s: float = 0.0
    qos_depth: int = 1000
    allow_truncated: bool = False

    def __post_init__(self) -> None:
        """Raise :class:`ReplayError` naming the first bad field."""
        if not self.bag:
            raise ReplayError('bag', self.bag, 'no bag given')
        if not (math.isfinite(self.rate) and self.rate > 0.0):
            raise ReplayError('rate', self.rate, 'must be a finite number > 0')
        if not (math.isfinite(self.start_offset_s) and self.start_offset_s >= 0.0):
            raise ReplayError('start_offset_s', self.start_offset_s, 'must be >= 0 s')
        if not (math.isfinite(self.clock_rate_hz) and 0.0 <= self.clock_rate_hz <= 10_000.0):
            raise ReplayError('clock_rate_hz', self.clock_rate_hz, 'must be in [0, 10000] Hz')
        if self.wait_for_subscribers < 0:
            raise ReplayError('wait_for_subscribers', self.wait_for_subscribers, 'must be >= 0')
        for name in ('wait_timeout_s', 'startup_delay_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 3600.0):
                raise ReplayError(name, value, 'must be in [0, 3600] s')
        if not 1 <= self.qos_depth <= 100_000:
            raise ReplayError('qos_depth', self.qos_depth, 'must be in [1, 100000]')
        for rule in self.remap:
            parse_remap(rule)
        if any(not _norm(t) for t in self.topics):
            raise ReplayError('topics', self.topics, 'empty topic name')

    @property
    def remaps(self) -> dict[str, str]:
        """Bag name (no leading ``/``) -> published name."""
        return {_norm(old): new for old, new in map(parse_remap, self.remap)}

    def selects(self, bag_topic: str) -> bool:
        """Whether ``bag_topic`` is replayed.

        It is when ``topics`` is empty or lists it, unless it is the bag's ``/clock`` and
        ``clock`` is set (the replay then publishes its own).
        """
        if self.clock and _norm(bag_topic) == _norm(CLOCK_TOPIC):
            return False
        return not self.topics or _norm(bag_topic) in {_norm(t) for t in self.topics}

    def output_name(self, bag_topic: str) -> str:
        """Name to publish ``bag_topic`` under (remapped, else unchanged)."""
        return self.remaps.get(_norm(bag_topic), bag_topic)


class SourceMessage(NamedTuple):
    """What the scheduler needs from a bag message (``cell.bag.BagMessage`` fits)."""

    topic: str
    type_name: str
    log_time_ns: int
    data: bytes


class ReplayEvent(NamedTuple):
    """One publication: when (relative to the replay start), where and what."""

    offset_ns: int
    bag_time_ns: int
    topic: str
    type_name: str
    data: bytes

    @property
    def is_clock(self) -> bool:
        """True for a ``/clock`` event (``data`` empty; publish ``bag_time_ns``)."""
        return self.topic == CLOCK_TOPIC and not self.data


def schedule(source: Callable[[], Iterable[SourceMessage]], config: ReplayConfig, *,
             bag_start_ns: int) -> Iterator[ReplayEvent]:
    """Yield the replay's events in due order.

    Args:
        source: returns a fresh iterator over the bag's messages in log-time order (called
            once per pass: more than once with ``loop``).
        config: rate, offset, loop, topic filter, remaps, clock.
        bag_start_ns: log time of the bag's first message (all topics) [ns].
    """
    ref = bag_start_ns + int(round(config.start_offset_s * 1e9))
    rate = config.rate
    clock_period = int(round(1e9 / config.clock_rate_hz)) if config.clock_rate_hz else 0
    names: dict[str, str | None] = {}

    def output(topic: str) -> str | None:
        if topic not in names:
            names[topic] = config.output_name(topic) if config.selects(topic) else None
        return names[topic]

    base = 0
    next_clock = 0
    while True:
        last_clock_time: int | None = None
        last_offset = base
        played = 0
        for msg in source():
            if msg.log_time_ns < ref:
                continue
            topic = output(msg.topic)
            if topic is None:
                continue
            offset = base + int((msg.log_time_ns - ref) / rate)
            if clock_period:
                while next_clock <= offset:
                    yield ReplayEvent(next_clock, ref + int((next_clock - base) * rate),
                                      CLOCK_TOPIC, CLOCK_TYPE, b'')
                    next_clock += clock_period
            elif config.clock and msg.log_time_ns != last_clock_time:
                yield ReplayEvent(offset, msg.log_time_ns, CLOCK_TOPIC, CLOCK_TYPE, b'')
                last_clock_time = msg.log_time_ns
            yield ReplayEvent(offset, msg.log_time_ns, topic, msg.type_name, msg.data)
            last_offset = offset
            played += 1
        if not config.loop or played == 0:
            return
        base = max(last_offset, base + MIN_LOOP_NS)
        next_clock = max(next_clock, base)

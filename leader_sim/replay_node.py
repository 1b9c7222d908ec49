"""``leader_replay``: publish the topics of a recorded bag again, ``ros2 bag play``-style.

Usage::

    python -m leader_sim.replay_node BAG [--rate R] [--loop] [--start-offset S]
        [--topics T [T ...]] [--remap OLD:=NEW [OLD:=NEW ...]] [--clock [HZ]]
        [--wait-for-subscribers N] [--wait-timeout S] [--delay S] [--allow-truncated]
        [--ros-args -p bag:=... -p rate:=2.0 ...]

Every flag is also a ROS parameter (``bag``, ``rate``, ``loop``, ``start_offset_s``,
``topics``, ``remap``, ``clock``, ``clock_rate_hz``, ``wait_for_subscribers``,
``wait_timeout_s``, ``startup_delay_s``, ``qos_depth``, ``allow_truncated``); a flag given on the
command line wins over the parameter. ``BAG`` is a rosbag2 directory, a bare ``.mcap`` or a
sqlite3 ``.db3``.

Each message is published once, as the recorded CDR bytes (``Publisher.publish(bytes)``), on a
publisher of the recorded type (``import <pkg>.msg``) with the recorded reliability and
durability, in log-time order, at ``start + (t - t_ref) / rate`` on the monotonic clock (see
:mod:`cell.replay`). The loop sleeps (spinning the executor while more than 3 ms remain) and
busy-waits the last 0.25 ms (``time.sleep`` overshoots by ~70 us here); a background thread
decodes the bag ahead into a bounded queue (the GIL switch interval is lowered to 0.5 ms
meanwhile), so that decompressing a chunk does not delay a deadline. The achieved lateness
(p50/p99/max) is logged at the end. On a shared machine, run it niced (``nice -n -10``) for the
best timing: at normal priority next to a CPU-bound process, preemptions of 5-30 ms happen.

Exit codes: 0 done (or interrupted), 1 the bag turned out corrupt while replaying,
2 it cannot start (missing, corrupt or truncated bag, bad option).
"""

from __future__ import annotations

import argparse
from collections import deque
from dataclasses import fields
from itertools import chain
import queue
import sys
import threading
import time
from typing import Any, Iterable, Iterator, Mapping

from builtin_interfaces.msg import Time
from cell.bag import BagError, BagReader
from cell.params import watch_config
from cell.record_node import import_message_type
from cell.replay import CLOCK_TOPIC, ReplayConfig, ReplayError, ReplayEvent, schedule
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

NODE_NAME = 'leader_replay'
SPIN_ABOVE_NS = 3_000_000
BUSY_BELOW_NS = 250_000
PREFETCH = 20_000


class ReplayStartError(Exception):
    """The replay cannot start (bag or topics unusable)."""


def build_parser() -> argparse.ArgumentParser:
    """Command-line flags, named like ``ros2 bag play``'s."""
    p = argparse.ArgumentParser(prog=NODE_NAME, description='Replay a rosbag2 bag.')
    p.add_argument('bag', nargs='?', help='bag directory, .mcap or .db3')
    p.add_argument('-r', '--rate', type=float, help='playback speed factor')
    p.add_argument('-l', '--loop', action='store_true', default=None, help='loop forever')
    p.add_argument('--start-offset', type=float, dest='start_offset_s', metavar='S',
                   help='start this many seconds into the bag')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='replay only these topics')
    p.add_argument('-m', '--remap', nargs='+', action='extend', metavar='OLD:=NEW',
                   help='publish OLD under NEW')
    p.add_argument('--clock', nargs='?', const=0.0, type=float, metavar='HZ',
                   help='publish /clock from the bag time, at HZ or before each message')
    p.add_argument('--wait-for-subscribers', type=int, metavar='N',
                   help='wait until every topic has N subscribers')
    p.add_argument('--wait-timeout', type=float, dest='wait_timeout_s', metavar='S')
    p.add_argument('-d', '--delay', type=float, dest='startup_delay_s', metavar='S',
                   help='sleep S before the first message')
    p.add_argument('--qos-depth', type=int, dest='qos_depth', metavar='N')
    p.add_argument('--allow-truncated', action='store_true', default=None,
                   help='replay the complete chunks of a truncated bag')
    return p


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """Split ``argv`` (program name first) into (own flags, ``--ros-args ... [--]`` parts).

    ``rclpy.utilities.remove_ros_args`` is not used: it also swallows ``old:=new`` outside
    ``--ros-args`` (rcl's deprecated remap syntax), which is what ``--remap`` takes.
    """
    own: list[str] = []
    ros: list[str] = []
    inside = False
    for arg in argv[1:]:
        if arg == '--ros-args':
            inside = True
            ros.append(arg)
        elif inside and arg == '--':
            inside = False
            ros.append(arg)
        elif inside:
            ros.append(arg)
        else:
            own.append(arg)
    return own, ros


def parse_cli(argv: list[str]) -> dict[str, Any]:
    """Flags given on the command line (program name first) as config overrides."""
    ns = build_parser().parse_args(split_ros_args(argv)[0])
    out = {k: v for k, v in vars(ns).items() if v is not None}
    if 'clock' in out:
        out['clock_rate_hz'] = out.pop('clock')
        out['clock'] = True
    for key in ('topics', 'remap'):
        if key in out:
            out[key] = tuple(out[key])
    return out


class _Prefetcher:
    """Run an iterator in a daemon thread into a bounded queue; re-raise its errors."""

    _END = object()

    def __init__(self, items: Iterable[ReplayEvent], maxsize: int = PREFETCH) -> None:
        self._queue: queue.Queue[Any] = queue.Queue(maxsize)
        self._stop = threading.Event()
        self._items = items
        self._thread = threading.Thread(target=self._run, name='replay_prefetch', daemon=True)
        self._thread.start()

    def _put(self, item: Any) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _run(self) -> None:
        try:
            for item in self._items:
                if not self._put(item):
                    return
        except BaseException as err:  # noqa: B902 - handed to the consumer
            self._put(err)
            return
        self._put(self._END)

    def warm_up(self, timeout_s: float) -> None:
        """Wait until the queue is full, the source ended, or ``timeout_s`` passed."""
        deadline = time.monotonic() + timeout_s
        while (not self._queue.full() and self._thread.is_alive()
               and time.monotonic() < deadline):
            time.sleep(0.005)

    def __iter__(self) -> Iterator[ReplayEvent]:
        while True:
            item = self._queue.get()
            if item is self._END:
                return
            if isinstance(item, BaseException):
                raise item
            yield item

    def close(self) -> None:
        self._stop.set()


def _publisher_qos(offers: Iterable[Any], depth: int) -> QoSProfile:
    offers = list(offers)
    best_effort = bool(offers) and all(o.reliability == 'best_effort' for o in offers)
    latched = bool(offers) and all(o.durability == 'transient_local' for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _percentile(values: Iterable[int], q: float) -> int:
    ordered = sorted(values)
    if not ordered:
        return 0
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


class LeaderReplayNode(Node):
    """Open a bag, create one publisher per replayed topic, publish on schedule."""

    def __init__(self, overrides: Mapping[str, Any] | None = None, **kwargs: Any) -> None:
        """Declare the parameters, open the bag and create the publishers.

        Args:
            overrides: settings from the command line; they win over the parameters.
            **kwargs: passed to ``Node`` (``context``, ``parameter_overrides``, ...).

        Raises:
            ReplayError: a bad setting.
            ReplayStartError: the bag or its topics cannot be replayed.
            BagError: the bag cannot be opened.
        """
        super().__init__(NODE_NAME, **kwargs)
        self.config = self._declare_config(dict(overrides or {}))
        watch_config(self, ReplayConfig, self.config)  # changes at run time: refused, named
        self.reader = BagReader(self.config.bag)
        try:
            self._setup()
        except BaseException:
            self.reader.close()
            raise
        self.published = 0
        self.lateness_ns: deque[int] = deque(maxlen=100_000)  # the latest, for the stats

    def _declare_config(self, overrides: dict[str, Any]) -> ReplayConfig:
        values: dict[str, Any] = {}
        defaults = {f.name: f.default for f in fields(ReplayConfig)}
        for name, default in defaults.items():
            if isinstance(default, tuple):
                param = self.declare_parameter(name, Parameter.Type.STRING_ARRAY).value
                values[name] = tuple(param or ())
            else:
                values[name] = self.declare_parameter(name, default).value
        values.update(overrides)
        return ReplayConfig(**values)

    def _setup(self) -> None:
        reader, config = self.reader, self.config
        for note in reader.warnings:
            self.get_logger().warning(note)
        if reader.truncated and not config.allow_truncated:
            raise ReplayStartError(
                f'{config.bag}: bag is truncated ({reader.message_count} messages in complete '
                'chunks are readable); refusing to replay it, pass --allow-truncated '
                '(parameter allow_truncated) to replay them')
        self._selected = [name for name in reader.topics if config.selects(name)]
        if config.topics:
            known = {t.strip('/') for t in reader.topics}
            missing = [t for t in config.topics if t.strip('/') not in known]
            if missing:
                raise ReplayStartError(f'{config.bag}: topics not in the bag: {missing}; '
                                       f'it has {sorted(reader.topics)}')
        types: dict[str, Any] = {}
        for name in self._selected:
            info = reader.topics[name]
            try:
                types[name] = import_message_type(info.type_name)
            except ImportError as err:
                if config.topics:   # asked for by name: the user must hear why not
                    raise ReplayStartError(f'{config.bag}: topic {name}: cannot import '
                                           f'{info.type_name}: {err}') from err
                # a whole run bag holds types this install may lack (tf2_msgs has no PyPI
                # wheel, but cell run writes /tf into its bags): skipped, and said so
                self.get_logger().warning(
                    f'{config.bag}: skipping topic {name} ({info.message_count} messages): '
                    f'cannot import {info.type_name} ({err}); --topics names it to insist')
        self._selected = [name for name in self._selected if name in types]
        if not self._selected:
            raise ReplayStartError(f'{config.bag}: no topic to replay (bag has '
                                   f'{sorted(reader.topics)})')
        self._replay_pubs: dict[str, Any] = {}
        for name in self._selected:
            info = reader.topics[name]
            msg_type = types[name]
            out = config.output_name(name)
            self._replay_pubs[out] = self.create_publisher(
                msg_type, out, _publisher_qos(info.offered_qos, config.qos_depth))
        self._clock_pub = (self.create_publisher(Clock, CLOCK_TOPIC, 10)
                           if config.clock else None)
        self.get_logger().info(
            f'replaying {config.bag}: {len(self._selected)} topics, '
            f'{sum(reader.topics[n].message_count for n in self._selected)} messages, '
            f'{reader.duration_ns / 1e9:.3f} s at rate {config.rate}'
            f'{", loop" if config.loop else ""}{", clock" if config.clock else ""}')

    # -- run ------------------------------------------------------------------------------

    def _wait_for_subscribers(self, executor: Any) -> None:
        n = self.config.wait_for_subscribers
        if n <= 0:
            return
        deadline = time.monotonic() + self.config.wait_timeout_s
        while self.context.ok() and time.monotonic() < deadline:
            if all(p.get_subscription_count() >= n for p in self._replay_pubs.values()):
                return
            executor.spin_once(timeout_sec=0.02)
        short = [t for t, p in self._replay_pubs.items() if p.get_subscription_count() < n]
        if short:
            self.get_logger().warning(
                f'starting although {short} have fewer than {n} subscribers after '
                f'{self.config.wait_timeout_s} s')

    def _wait_until(self, deadline_ns: int, executor: Any) -> None:
        while True:
            remaining = deadline_ns - time.monotonic_ns()
            if remaining <= 0:
                return
            if remaining > SPIN_ABOVE_NS:
                try:
                    executor.spin_once(timeout_sec=min(remaining - 2_000_000,
                                                       50_000_000) / 1e9)
                except Exception:  # noqa: B902 (rclpy raises its RCLError, not public)
                    # a SIGINT that shut the context down while the wait set was being
                    # built ("failed to create timer: the given context is not valid",
                    # seen under load): the stop, not an error
                    if self.context.ok():
                        raise
                    return
                if not self.context.ok():
                    return
            elif remaining > BUSY_BELOW_NS:
                time.sleep((remaining - BUSY_BELOW_NS) / 1e9)

    def run(self, executor: Any) -> int:
        """Replay the bag (forever with ``loop``); the exit code."""
        self._wait_for_subscribers(executor)
        delay_end = time.monotonic() + self.config.startup_delay_s
        while self.context.ok() and time.monotonic() < delay_end:
            executor.spin_once(timeout_sec=min(0.02, max(0.0, delay_end - time.monotonic())))
        selected = self._selected
        events = _Prefetcher(schedule(lambda: self.reader.messages(topics=selected),
                                      self.config, bag_start_ns=self.reader.start_time_ns))
        old_interval = sys.getswitchinterval()
        sys.setswitchinterval(0.0005)  # bound the GIL hand-off from the prefetch thread
        try:
            events.warm_up(timeout_s=2.0)
            return self._play(iter(events), executor)
        except BagError as err:
            self.get_logger().error(f'replay stopped: {err}')
            return 1
        finally:
            events.close()
            sys.setswitchinterval(old_interval)

    def _play(self, events: Iterator[ReplayEvent], executor: Any) -> int:
        first = next(events, None)
        if first is None:
            self.get_logger().warning('nothing to replay')
            return 0
        publishers, clock_pub = self._replay_pubs, self._clock_pub
        lateness = self.lateness_ns
        ok = self.context.ok
        start = time.monotonic_ns()
        for ev in chain((first,), events):
            deadline = start + ev.offset_ns
            self._wait_until(deadline, executor)
            if not ok():
                break
            lateness.append(time.monotonic_ns() - deadline)
            if ev.is_clock:
                if clock_pub is not None:
                    clock_pub.publish(Clock(clock=Time(sec=ev.bag_time_ns // 1_000_000_000,
                                                       nanosec=ev.bag_time_ns % 1_000_000_000)))
                continue
            publishers[ev.topic].publish(ev.data)
            self.published += 1
        elapsed = (time.monotonic_ns() - start) / 1e9
        self.get_logger().info(
            f'published {self.published} messages in {elapsed:.3f} s; lateness p50 '
            f'{_percentile(lateness, 0.5) / 1e3:.0f} us, p99 '
            f'{_percentile(lateness, 0.99) / 1e3:.0f} us, max '
            f'{max(lateness, default=0) / 1e3:.0f} us')
        return 0

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        self.reader.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Replay; returns the exit code (0 done, 1 corrupt while replaying, 2 cannot start)."""
    argv = list(sys.argv if args is None else [NODE_NAME, *args])
    overrides = parse_cli(argv)
    rclpy.init(args=[argv[0], *split_ros_args(argv)[1]])
    node: LeaderReplayNode | None = None
    code = 0
    try:
        node = LeaderReplayNode(overrides)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        code = node.run(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    except (ReplayError, ReplayStartError, BagError) as err:
        print(f'{NODE_NAME}: error: {err}', file=sys.stderr, flush=True)
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())

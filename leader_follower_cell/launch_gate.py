"""``cell_launch_gate``: the runner's start step as a node, for launch/cell.launch.py.

``cell run`` starts the plant only once the graph is ready (:mod:`leader_follower_cell.runner`,
step 4); a launch file has no such step, so this node does it, in the namespace it runs in: it
waits until every node of the graph (:data:`leader_follower_cell.runner.NODES` and the recorder) is
on the graph, each has subscribed its inputs
(:func:`leader_follower_cell.runner.expected_subscriptions`), and the recorder has subscribed every
contract topic one of them publishes (:func:`leader_follower_cell.runner.recorded_topics`), then
sets the plant's ``start`` parameter and exits 0 (1 after ``timeout_s``, naming what is missing).
The nodes' own start gates then match each publisher with those subscriptions before the first
message, so the bag holds every tick, as with ``cell run``.

Parameters: ``mode`` (lockstep | realtime: which topic the leader and camera tick on),
``timeout_s`` (120).
"""

from __future__ import annotations

import sys
import time
from typing import Any

from rclpy.node import Node

NODE_NAME = 'cell_launch_gate'


def _resolve(topic: str, namespace: str) -> str:
    return topic if topic.startswith('/') else f'{namespace.rstrip("/")}/{topic}'


def missing(node: Any, mode: str) -> list[str]:
    """What the graph in ``node``'s namespace still lacks before the plant may start."""
    from cell import topics as tp
    from leader_follower_cell.runner import (expected_subscriptions, NODES, recorded_topics,
                                             RECORDER)

    ns = node.get_namespace()
    present = {n for n, s in node.get_node_names_and_namespaces() if s == ns}
    out = [f'node {n}' for n in (*NODES, RECORDER) if n not in present]
    if out:
        return out

    def subscribed(who: str, topic: str) -> bool:
        return any(i.node_name == who and i.node_namespace == ns
                   for i in node.get_subscriptions_info_by_topic(topic))

    for who, tops in expected_subscriptions(mode).items():
        for t in tops:
            topic = tp.CLOCK_ABSOLUTE if t == tp.CLOCK else _resolve(t, ns)
            if not subscribed(who, topic):
                out.append(f'{who} subscription {topic}')
    published = {name for n in NODES
                 for name, _ in node.get_publisher_names_and_types_by_node(n, ns)}
    for t in recorded_topics():
        topic = tp.CLOCK_ABSOLUTE if t == tp.CLOCK else _resolve(t, ns)
        if topic in published and not subscribed(RECORDER, topic):
            out.append(f'{RECORDER} subscription {topic}')
    return out


class LaunchGateNode(Node):
    """The gate: its parameters (``mode``, ``timeout_s``) and what the graph lacks."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare ``mode`` and ``timeout_s``; ``kwargs`` go to ``Node`` (tests: context)."""
        super().__init__(NODE_NAME, **kwargs)
        self.mode = str(self.declare_parameter('mode', 'lockstep').value)
        self.timeout_s = float(self.declare_parameter('timeout_s', 120.0).value)

    def missing(self) -> list[str]:
        """What the graph still lacks (:func:`missing`); empty: ready."""
        return missing(self, self.mode)


def main(args: list[str] | None = None) -> int:
    """Wait for the graph, set plant_sim's ``start``; exit code 0, or 1 on timeout."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from cell.node_runtime import help_requested, print_node_help

    if help_requested(args):
        print_node_help(NODE_NAME, __doc__)
        return 0
    rclpy.init(args=args)
    node = LaunchGateNode()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        deadline = time.monotonic() + node.timeout_s
        lacking = node.missing()
        while lacking:
            if time.monotonic() > deadline:
                node.get_logger().error(f'graph not ready after {node.timeout_s:g} s, missing: '
                                        f'{lacking}')
                return 1
            executor.spin_once(timeout_sec=0.1)
            lacking = node.missing()
        client = AsyncParameterClient(node, 'plant_sim')
        while not client.services_are_ready():
            if time.monotonic() > deadline:
                node.get_logger().error('plant_sim parameter service not available')
                return 1
            executor.spin_once(timeout_sec=0.1)
        fut = client.set_parameters([Parameter('start', value=True)])
        while not fut.done():
            if time.monotonic() > deadline:
                node.get_logger().error('plant_sim did not answer the start call')
                return 1
            executor.spin_once(timeout_sec=0.1)
        result = fut.result().results[0]
        if not result.successful:
            node.get_logger().error(f'plant_sim refused start: {result.reason}')
            return 1
        node.get_logger().info('graph ready: plant_sim started')
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())

"""When the graph of a run is ready for the plant to start: the runner's gate checks.

What every node must have subscribed (:func:`expected_subscriptions`), what the recorder must
record (:func:`recorded_topics`), the nodes' diagnostics kept per node
(:func:`keep_diagnostics`), and what the graph still lacks (:func:`graph_missing`). Used by
the runner's own node (:class:`leader_follower_cell.run_watcher.RunWatcher`) and by the
launch's gate node (:mod:`leader_follower_cell.launch_gate`).
"""

from __future__ import annotations

from typing import Any

from leader_follower_cell.run_plan import NODES, RECORDER


def expected_subscriptions(mode: str, output: str = 'effort') -> dict[str, tuple[str, ...]]:
    """The topics each node must have subscribed before the plant starts."""
    from cell import topics as tp

    ticks = tp.CLOCK if mode == 'lockstep' else tp.FOLLOWER_JOINT_STATES
    command = tp.FOLLOWER_POSITION_COMMAND if output == 'position' else tp.FOLLOWER_EFFORT_COMMAND
    return {
        'follower_controller': (tp.FOLLOWER_JOINT_STATES, tp.LEADER_STATE,
                                tp.CAMERA_OBSTACLES),
        'plant_sim': (command, tp.LEADER_JOINT_STATES),
        'leader_teleop': (ticks,),
        'obstacle_camera': (ticks,),
        'cell_state_publisher': (tp.LEADER_JOINT_STATES, tp.FOLLOWER_JOINT_STATES),
    }


def recorded_topics() -> tuple[str, ...]:
    """Topics the recorder must have subscribed (when they have a publisher)."""
    from cell import topics as tp

    return (tuple(t.name for t in tp.CONTRACT + tp.POSITION_OUTPUT) + (tp.LEADER_REFERENCE,)
            + tuple(t.name for t in tp.VIEWER))


def keep_diagnostics(msg: Any, into: dict[str, dict[str, str]]) -> list[tuple[str, dict]]:
    """Keep each status of a DiagnosticArray as ``into[node] = {key: value}``; return them.

    The node is the status name before its first ``:`` (``'plant_sim: running'``).
    """
    out = []
    for st in msg.status:
        values = {kv.key: kv.value for kv in st.values}
        node = st.name.split(':')[0].strip()
        into[node] = values
        out.append((node, values))
    return out


def graph_missing(node: Any, mode: str, diagnostics: dict[str, dict[str, str]],
                  namespace: str, output: str = 'effort') -> list[str]:
    """What the cell graph in ``namespace`` still lacks before the plant may start.

    ``node`` is the caller's own rclpy node (its graph view), ``diagnostics`` the latest
    diagnostics values per cell node (:func:`keep_diagnostics`). Ready (empty list) when every
    node and the recorder are on the graph, every node has its input subscriptions, the recorder
    has subscribed every contract topic that has a publisher, and every node reports
    (:func:`cell.lockstep.endpoint_counts`) each of its publishers and subscriptions matched with
    every peer *this* node's graph view shows. The last check closes a race a node's own start
    gate cannot see: a node whose graph view has not yet shown a subscriber (the recorder) counts
    itself matched, and the first ticks it publishes are lost to that subscriber.
    """
    from cell import topics as tp

    def resolve(topic: str) -> str:
        if topic == tp.CLOCK:
            return tp.CLOCK_ABSOLUTE
        return topic if topic.startswith('/') else f'{namespace.rstrip("/")}/{topic}'

    present = {n for n, s in node.get_node_names_and_namespaces() if s == namespace}
    out = [f'node {n}' for n in (*NODES, RECORDER) if n not in present]
    if out:
        return out

    def subscribed(who: str, topic: str) -> bool:
        return any(i.node_name == who and i.node_namespace == namespace
                   for i in node.get_subscriptions_info_by_topic(topic))

    for name in NODES:
        counts = diagnostics.get(name)
        if counts is None:
            out.append(f'diagnostics of {name}')
            continue
        for key, value in counts.items():
            kind, _, topic = key.partition(' ')
            if kind == 'pub':
                need = len(node.get_subscriptions_info_by_topic(topic))
            elif kind == 'sub':
                need = len(node.get_publishers_info_by_topic(topic))
            else:
                continue
            if int(value) < need:
                out.append(f'{name} {key} matched {value} of {need}')
    for who, tops in expected_subscriptions(mode, output).items():
        for t in tops:
            if not subscribed(who, resolve(t)):
                out.append(f'{who} subscription {resolve(t)}')
    # a topic the nodes say they publish counts even before this node has discovered the
    # publisher (else a topic only the recorder reads, leader/reference_pose, could start
    # unrecorded: its first messages lost to the recorder's late subscription)
    published = {key.partition(' ')[2] for counts in diagnostics.values()
                 for key in counts if key.startswith('pub ')}
    for t in recorded_topics():
        topic = resolve(t)
        if topic not in published and not node.get_publishers_info_by_topic(topic):
            continue
        if not subscribed(RECORDER, topic):
            out.append(f'{RECORDER} subscription {topic}')
    return out

"""Benchmark: per-tick message (de)serialization, rclpy messages vs the CDR codecs.

Run: ``.venv/bin/python bench/bench_cdr.py [--n 20000]``. Side by side in one run, interleaved,
median and p99 per call [us]: what a node does per tick with the follower/leader joint
states, the leader tool state (pose + twist + accel), the controller's per-step record, and
a camera frame (MarkerArray: built and serialized by the camera, decoded by the controller).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from cell import cdr  # noqa: E402
from cell.conversions import (  # noqa: E402
    accel_msg, joint_state_arrays, joint_state_msg, markers_to_obstacles,
    obstacles_from_records, observation_record, observation_to_marker, pose_msg,
    tool_state_from_msgs, twist_msg)
from cell.core.observation import ObstacleObservation  # noqa: E402
from cell.core.records import CONTROLLER_STATE_FIELDS  # noqa: E402
from cell.core.scenario import load_scenario  # noqa: E402
from cell.core.transforms import matrix_to_quat  # noqa: E402

JOINTS = [f'joint_a{i}' for i in range(1, 7)]


def main() -> None:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--n', type=int, default=20000)
    n = ap.parse_args().n
    q, v, tau = np.linspace(-1, 1, 6), np.linspace(0, 1, 6), np.linspace(5, 9, 6)
    p, R = np.array([1.0, 0.2, 0.9]), np.eye(3)
    js = serialize_message(joint_state_msg(123, JOINTS, q, v, tau))
    tool = [serialize_message(pose_msg(1, p, R)), serialize_message(twist_msg(1, v[:3], v[3:])),
            serialize_message(accel_msg(1, v[:3], v[3:]))]
    codec = cdr.JointStateCodec(JOINTS)
    rec = cdr.JointStateCodec(CONTROLLER_STATE_FIELDS)  # the record: named values
    vals = np.arange(len(CONTROLLER_STATE_FIELDS), dtype=float)
    quat = matrix_to_quat(R)
    # one camera frame of the 8-obstacle full-body scenario (its obstacles at their poses)
    sc = load_scenario('spheres_full_body_elbow_up')
    frame = [ObstacleObservation(o.id, o.shape, np.eye(4), 1.25) for o in sc.obstacles]
    by_id = {o.id: o for o in sc.obstacles}
    cam = serialize_message(MarkerArray(
        markers=[observation_to_marker(by_id[o.id], o) for o in frame]))
    cases = {
        f'camera frame out, {len(frame)} obstacles (Markers + serialize)':
            lambda: serialize_message(MarkerArray(
                markers=[observation_to_marker(by_id[o.id], o) for o in frame])),
        'camera frame out (observation_record + cdr.encode_marker_array)':
            lambda: cdr.encode_marker_array([observation_record(by_id[o.id], o)
                                             for o in frame]),
        'camera frame in (deserialize + markers_to_obstacles)':
            lambda: markers_to_obstacles(deserialize_message(cam, MarkerArray)),
        'camera frame in (cdr.decode_marker_array + obstacles_from_records)':
            lambda: obstacles_from_records(cdr.decode_marker_array(cam)),
        'JointState in (deserialize + joint_state_arrays)':
            lambda: joint_state_arrays(deserialize_message(js, JointState), JOINTS),
        'JointState in (cdr.JointStateCodec.decode)': lambda: codec.decode(js),
        'JointState out (joint_state_msg + serialize)':
            lambda: serialize_message(joint_state_msg(5, JOINTS, q, v, tau)),
        'JointState out (cdr.JointStateCodec.encode)': lambda: codec.encode(5, q, v, tau),
        'leader tool state in (3 x deserialize + tool_state_from_msgs)':
            lambda: tool_state_from_msgs(deserialize_message(tool[0], PoseStamped),
                                         deserialize_message(tool[1], TwistStamped),
                                         deserialize_message(tool[2], AccelStamped)),
        'leader tool state in (cdr.tool_state_from_bytes)':
            lambda: cdr.tool_state_from_bytes(*tool),
        'leader tool state out (3 msgs + serialize)':
            lambda: [serialize_message(pose_msg(1, p, R)),
                     serialize_message(twist_msg(1, v[:3], v[3:])),
                     serialize_message(accel_msg(1, v[:3], v[3:]))],
        'leader tool state out (cdr encoders)':
            lambda: [cdr.encode_pose(1, p, quat), cdr.encode_vectors(cdr.TWIST, 1, v[:3], v[3:]),
                     cdr.encode_vectors(cdr.ACCEL, 1, v[:3], v[3:])],
        'controller record out (joint_state_msg + serialize)':
            lambda: serialize_message(joint_state_msg(5, CONTROLLER_STATE_FIELDS, vals)),
        'controller record out (cdr.JointStateCodec.encode)': lambda: rec.encode(5, vals),
    }
    times = {k: np.empty(n) for k in cases}
    for i in range(n):
        for k, f in cases.items():
            t0 = time.perf_counter()
            f()
            times[k][i] = time.perf_counter() - t0
    print(f'{n} calls each, interleaved; us per call')
    print(f'{"case":66s} {"median":>8s} {"p99":>8s}')
    for k, t in times.items():
        print(f'{k:66s} {np.median(t) * 1e6:8.2f} {np.percentile(t, 99) * 1e6:8.2f}')


if __name__ == '__main__':
    main()

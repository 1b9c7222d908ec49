#!/usr/bin/env python3
"""Write the Foxglove layout of a cell bag: ``config/foxglove/cell.json``.

Usage::

    .venv/bin/python scripts/foxglove_layout.py            # (re)write the layout
    .venv/bin/python scripts/foxglove_layout.py --check    # exit 1 if the file is stale

The layout (Foxglove's layout JSON: ``configById``, ``layout``, ``globalVariables``,
``userNodes``, ``playbackConfig``) has a 3D panel in the ``world`` frame with both arms
(URDF layers from ``/leader/robot_description`` and ``/follower/robot_description``, whose
link names carry the ``leader/`` and ``follower/`` prefixes, so the layers' own
``framePrefix`` is empty), the camera's obstacles (``/camera/obstacles``) and the
controller's capsules and contact lines (``/follower/controller/markers``), and two plots:
the synchronization error and the clearance.

The plotted values are elements of the named-value records (sensor_msgs/JointState: the
field names in ``name``, their values in ``position``, docs/records.md) whose field order is
defined once, in ``cell/core/records.py`` (``CONTROLLER_STATE_FIELDS``, ``CLEARANCE_PREFIX``).
Foxglove's message paths cannot select an element of ``position`` by the matching ``name``, so
the paths here are built from those tuples by name (``.position[i]``, i = the field's index),
so after a layout change rerun this script; ``test/test_tf_bag.py`` fails while the
committed file differs from what it writes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from cell import topics  # noqa: E402
from cell.core.records import CLEARANCE_PREFIX, CONTROLLER_STATE_FIELDS  # noqa: E402

OUT = REPO / 'config' / 'foxglove' / 'cell.json'
# (topic, field, label) of each plot's series
SYNC_SERIES = (
    (topics.CONTROLLER_STATE, 'sync_error_m', 'sync error |e| [m]'),
    (topics.CONTROLLER_STATE, 'projected_error_m', 'projected error (free directions) [m]'),
    (topics.CONTROLLER_STATE, 'orientation_error_rad', 'orientation error [rad]'),
)
CLEARANCE_SERIES = (
    (topics.PLANT_CLEARANCE, 'min_clearance_m', 'min clearance, meshes (ground truth) [m]'),
    (topics.PLANT_CLEARANCE, 'capsule_min_clearance_m', 'min clearance, capsules [m]'),
    (topics.CONTROLLER_STATE, 'min_clearance_m', 'min clearance, controller view [m]'),
)
FIELDS = {topics.CONTROLLER_STATE: CONTROLLER_STATE_FIELDS,
          topics.PLANT_CLEARANCE: CLEARANCE_PREFIX}
COLORS = ('#4e98e2', '#f5774d', '#a0d468')


def field_path(topic: str, field: str) -> str:
    """Foxglove message path of a named field of a record: ``/topic.position[i]``."""
    return f'/{topic}.position[{FIELDS[topic].index(field)}]'


def plot(title: str, series: tuple[tuple[str, str, str], ...]) -> dict:
    """A Plot panel over log time (the bag's sim time) of the given series."""
    return {
        'foxglovePanelTitle': title,
        'paths': [{'value': field_path(topic, field), 'enabled': True,
                   'timestampMethod': 'receiveTime', 'label': label, 'color': COLORS[i]}
                  for i, (topic, field, label) in enumerate(series)],
        'showXAxisLabels': True, 'showYAxisLabels': True, 'showLegend': True,
        'legendDisplay': 'floating', 'showPlotValuesInLegend': True, 'isSynced': True,
        'xAxisVal': 'timestamp', 'sidebarDimension': 240,
    }


def urdf_layer(arm: str, topic: str, order: int, color: str) -> dict:
    """A URDF layer of the 3D panel, the model from a robot_description topic."""
    return {
        'layerId': 'foxglove.Urdf', 'instanceId': f'urdf-{arm}', 'label': f'{arm} (KR 16-2)',
        'visible': True, 'frameLocked': True, 'sourceType': 'topic', 'topic': '/' + topic,
        'url': '', 'filePath': '', 'parameter': '', 'framePrefix': '',
        'displayMode': 'visual', 'fallbackColor': color, 'showAxis': False,
        'showOutlines': True, 'opacity': 1, 'order': order,
    }


def layout() -> dict:
    """The whole layout."""
    scene = {
        'cameraState': {'perspective': True, 'distance': 6.5, 'phi': 60, 'thetaOffset': 225,
                        'targetOffset': [1.25, 0, 0.6], 'target': [0, 0, 0],
                        'targetOrientation': [0, 0, 0, 1], 'fovy': 45, 'near': 0.01,
                        'far': 100},
        'followMode': 'follow-none', 'followTf': 'world',
        'scene': {'transforms': {'showLabel': False, 'axisScale': 0.3}},
        'transforms': {},
        'topics': {'/' + topics.CAMERA_OBSTACLES: {'visible': True},
                   '/' + topics.CONTROLLER_MARKERS: {'visible': True}},
        'layers': {
            'grid': {'layerId': 'foxglove.Grid', 'instanceId': 'grid', 'label': 'floor',
                     'visible': True, 'frameLocked': True, 'frameId': 'world', 'size': 6,
                     'divisions': 12, 'lineWidth': 1, 'color': '#80808060',
                     'position': [1.25, 0, 0], 'rotation': [0, 0, 0], 'order': 1},
            'urdf-leader': urdf_layer('leader', topics.LEADER_ROBOT_DESCRIPTION, 2, '#f57800'),
            'urdf-follower': urdf_layer('follower', topics.FOLLOWER_ROBOT_DESCRIPTION, 3,
                                        '#f5a000'),
        },
        'publish': {'type': 'point', 'poseTopic': '/move_base_simple/goal',
                    'pointTopic': '/clicked_point', 'poseEstimateTopic': '/initialpose',
                    'poseEstimateXDeviation': 0.5, 'poseEstimateYDeviation': 0.5,
                    'poseEstimateThetaDeviation': 0.26179939},
        'imageMode': {},
        'foxglovePanelTitle': 'cell (world)',
    }
    return {
        'configById': {
            '3D!cell': scene,
            'Plot!sync': plot('synchronization error', SYNC_SERIES),
            'Plot!clearance': plot('clearance', CLEARANCE_SERIES),
        },
        'globalVariables': {},
        'userNodes': {},
        'playbackConfig': {'speed': 1},
        'layout': {'direction': 'row', 'first': '3D!cell', 'splitPercentage': 62,
                   'second': {'direction': 'column', 'first': 'Plot!sync',
                              'second': 'Plot!clearance', 'splitPercentage': 50}},
    }


def text() -> str:
    """The file's text."""
    return json.dumps(layout(), indent=2) + '\n'


def main(argv: list[str] | None = None) -> int:
    """Write the layout, or with --check compare it with the committed file."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--check', action='store_true', help='exit 1 if the file is stale')
    args = parser.parse_args(argv)
    if args.check:
        ok = OUT.exists() and OUT.read_text() == text()
        print(f'{OUT}: {"up to date" if ok else "stale: rerun scripts/foxglove_layout.py"}')
        return 0 if ok else 1
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(text())
    print(f'wrote {OUT}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

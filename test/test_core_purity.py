"""Every */core/**/*.py is pure: no rclpy, no message packages (STYLE.md)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = ('rclpy', 'rosidl', 'builtin_interfaces', 'rosgraph_msgs')


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.append(node.module)
    return names


def _is_ros(name: str) -> bool:
    top = name.split('.')[0]
    return top in FORBIDDEN or top.endswith('_msgs') or top.endswith('_srvs')


def test_core_modules_import_no_ros():
    files = sorted(ROOT.glob('*/core/**/*.py'))  # (subpackages too: core/obstacles/)
    assert len(files) >= 5
    bad = {str(f.relative_to(ROOT)): [n for n in _imports(f) if _is_ros(n)] for f in files}
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, bad


def test_purity_check_detects_a_ros_import(tmp_path):
    """The checker itself fails on a ROS import (a test that can fail)."""
    f = tmp_path / 'x.py'
    f.write_text('import rclpy\nfrom sensor_msgs.msg import JointState\nimport numpy\n')
    assert [n for n in _imports(f) if _is_ros(n)] == ['rclpy', 'sensor_msgs.msg']

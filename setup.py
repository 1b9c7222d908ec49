"""Setup for the leader_follower_cell ROS 2 (ament_python) package."""

from glob import glob
import os

from setuptools import find_packages, setup

PACKAGE = 'leader_follower_cell'


def _tree(src: str, dst_root: str) -> list[tuple[str, list[str]]]:
    """Map every file below `src` to `share/<pkg>/<src>/...` for data_files."""
    out = []
    for dirpath, _dirs, files in os.walk(src):
        paths = [os.path.join(dirpath, f) for f in files]
        if paths:
            out.append((os.path.join(dst_root, dirpath), paths))
    return out


CONSOLE_SCRIPTS: list[str] = [
    'cell = cell.cli:main',
    'cell_record = cell.record_node:main',
    'leader_replay = leader_sim.replay_node:main',
    'leader_teleop = leader_sim.teleop_node:main',
    'keyboard_teleop = leader_sim.keyboard_teleop:main',
    'obstacle_camera = plant_sim.camera_node:main',
    'plant_sim = plant_sim.plant_node:main',
    'follower_controller = follower_controller.controller_node:main',
]

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=['cell*', 'follower_controller*', 'leader_sim*', 'plant_sim*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        *_tree('config', 'share/' + PACKAGE),
        ('share/' + PACKAGE + '/bags', glob('bags/*.md')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='leader_follower_cell developers',
    maintainer_email='cell@example.com',
    description='Leader-follower KR16 cell: synchronization with obstacle avoidance.',
    license='Apache-2.0',
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
    python_requires='>=3.11',
)

"""Setup for the leader_follower_cell ROS 2 (ament_python) package."""

from glob import glob
import os
import re
import shlex
import subprocess
import sysconfig

from setuptools import Extension, find_packages, setup

PACKAGE = 'leader_follower_cell'


def _tree(src: str, dst_root: str) -> list[tuple[str, list[str]]]:
    """Map every file below `src` to `share/<pkg>/<src>/...` for data_files."""
    out = []
    for dirpath, _dirs, files in os.walk(src):
        paths = [os.path.join(dirpath, f) for f in files]
        if paths:
            out.append((os.path.join(dst_root, dirpath), paths))
    return out


def _coal_flags() -> tuple[list[str], list[str], list[str]]:
    """(include dirs, library dirs, compile definitions) of coal and Eigen.

    From the PyPI wheels (cmeel prefix in site-packages: `coal`, `cmeel-eigen`), else from
    pkg-config (a ROS / system install of coal).
    """
    prefix = os.path.join(sysconfig.get_paths()['purelib'], 'cmeel.prefix')
    if os.path.isfile(os.path.join(prefix, 'include', 'coal', 'distance.h')):
        inc = [os.path.join(prefix, 'include'), os.path.join(prefix, 'include', 'eigen3')]
        # the compile definitions coal's CMake config exports to its users
        with open(os.path.join(prefix, 'lib', 'cmake', 'coal', 'coalTargets.cmake')) as f:
            found = re.search(r'INTERFACE_COMPILE_DEFINITIONS "([^"]*)"', f.read())
        defs = found.group(1).split(';') if found else []
        return inc, [os.path.join(prefix, 'lib')], defs
    try:
        cflags = subprocess.run(['pkg-config', '--cflags', 'coal'], check=True,
                                capture_output=True, text=True).stdout
        libs = subprocess.run(['pkg-config', '--libs-only-L', 'coal'], check=True,
                              capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        raise SystemExit('leader_follower_cell: the coal headers were not found (pip install '
                         'coal cmeel-eigen, or a system coal with pkg-config)') from exc
    flags = shlex.split(cflags)
    return ([f[2:] for f in flags if f.startswith('-I')],
            [f[2:] for f in shlex.split(libs) if f.startswith('-L')],
            [f[2:] for f in flags if f.startswith('-D')])


def _extensions() -> list[Extension]:
    """The compiled coal pair batch (follower_controller/core/_coal_pairs.cpp)."""
    import pybind11  # a build requirement (requirements.txt)
    inc, lib, defs = _coal_flags()
    return [Extension(
        'follower_controller.core._coal_pairs',
        sources=['follower_controller/core/_coal_pairs.cpp'],
        include_dirs=[pybind11.get_include(), *inc],
        library_dirs=lib, runtime_library_dirs=lib, libraries=['coal'],
        define_macros=[tuple(d.split('=', 1)) if '=' in d else (d, None) for d in defs],
        # no -march=native: Eigen's alignment must match the prebuilt libcoal; NDEBUG: no
        # Eigen bounds asserts in the hot loop (4 us of 37 per tick when they were on)
        extra_compile_args=['-std=c++17', '-O2', '-DNDEBUG', '-fvisibility=hidden'],
        language='c++')]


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
    ext_modules=_extensions(),
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='leader_follower_cell developers',
    maintainer_email='cell@example.com',
    description='Leader-follower KR16 cell: synchronization with obstacle avoidance.',
    license='Apache-2.0',
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
    python_requires='>=3.11',
)

"""Setup for the leader_follower_cell ROS 2 (ament_python) package."""

from glob import glob
import os
import re
import shlex
import subprocess
import sys
import sysconfig

from setuptools import Extension, find_packages, setup

PACKAGE = 'leader_follower_cell'


def _tree(src: str, dst_root: str, skip: tuple[str, ...] = ()) -> list[tuple[str, list[str]]]:
    """Map every file below `src` to `<dst_root>/<src>/...` for data_files.

    Directories named in `skip` (paths as walked, e.g. 'bags/runs') and __pycache__ are left
    out, so run outputs and byte code are never installed.
    """
    out = []
    for dirpath, dirs, files in os.walk(src):
        dirs[:] = sorted(d for d in dirs
                         if d != '__pycache__' and os.path.join(dirpath, d) not in skip)
        paths = sorted(os.path.join(dirpath, f) for f in files if not f.endswith('.pyc'))
        if paths:
            out.append((os.path.join(dst_root, dirpath), paths))
    return out


def data_files() -> list[tuple[str, list[str]]]:
    """What a colcon / pip install puts into `share/` (cell.core.cell_config.share_dir).

    The ament resource marker (`ros2 pkg` and `get_package_share_directory` find the package
    by it), package.xml, config/ (cell layout, node parameter files, robots with their
    meshes, scenarios, the Fast DDS profile), the committed leader bags (not bags/runs/, the
    run outputs) and launch/.
    """
    share = 'share/' + PACKAGE
    return [
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        (share, ['package.xml']),
        *_tree('config', share),
        *_tree('bags', share, skip=('bags/runs',)),
        (share + '/launch', sorted(glob('launch/*.launch.py'))),
    ]


def _cmeel_prefix() -> str:
    """The cmeel prefix of the coal / pin / cmeel-eigen wheels (`<site-packages>/cmeel.prefix`).

    Looked up on sys.path, not at sysconfig's purelib: colcon runs setup.py with sys.prefix
    overridden to the install base (its prefix_override sitecustomize), so purelib would
    name the install space, where no wheel is.
    """
    for entry in [sysconfig.get_paths()['purelib'], *sys.path]:
        cand = os.path.join(entry or '.', 'cmeel.prefix')
        if os.path.isdir(os.path.join(cand, 'include')):
            return cand
    return os.path.join(sysconfig.get_paths()['purelib'], 'cmeel.prefix')


_PREFIX = _cmeel_prefix()
# The generator expression by which a CMake target exports another one's definitions.
_TARGET_DEFS = re.compile(r'\\?\$<TARGET_PROPERTY:([^,>]+),INTERFACE_COMPILE_DEFINITIONS>')


def _cmake_targets(package: str) -> dict[str, dict[str, str]]:
    """Properties of the imported targets in a package's CMake config, by target name.

    Read from `<prefix>/lib/cmake/<package>/<package>Targets.cmake` of the cmeel prefix;
    empty when the package has no such file there.
    """
    path = os.path.join(_PREFIX, 'lib', 'cmake', package, f'{package}Targets.cmake')
    if not os.path.isfile(path):
        return {}
    with open(path) as f:
        text = f.read()
    blocks = re.findall(r'set_target_properties\((\S+) PROPERTIES\n(.*?)\n\)', text, re.S)
    return {name: dict(re.findall(r'(\w+) "([^"]*)"', body)) for name, body in blocks}


def _cmake_definitions(target: str, seen: set[str] | None = None) -> list[str]:
    """INTERFACE_COMPILE_DEFINITIONS a CMake target exports to its users, transitively.

    Follows the `$<TARGET_PROPERTY:t,INTERFACE_COMPILE_DEFINITIONS>` expressions and the
    `ns::name` targets of INTERFACE_LINK_LIBRARIES, each in `<ns>Targets.cmake` of the
    cmeel prefix. Targets without such a file (Eigen3::Eigen, Boost::*) are left out: on
    Linux they export no definitions that change the compiled code (Boost's are MSVC
    auto-link switches).
    """
    seen = set() if seen is None else seen
    if target in seen:
        return []
    seen.add(target)
    props = _cmake_targets(target.split('::')[0]).get(target)
    if props is None:
        return []
    out: list[str] = []
    for item in filter(None, props.get('INTERFACE_COMPILE_DEFINITIONS', '').split(';')):
        found = _TARGET_DEFS.fullmatch(item)
        if found:
            out += _cmake_definitions(found.group(1), seen)
        elif item.startswith(('$<', '\\$<')):
            raise SystemExit(f'leader_follower_cell: {target} exports a generator expression '
                             f'this setup.py does not read: {item}')
        else:
            out.append(item)
    for dep in props.get('INTERFACE_LINK_LIBRARIES', '').split(';'):
        if '::' in dep:
            out += _cmake_definitions(dep, seen)
    return list(dict.fromkeys(out))  # first occurrence of each, in order


def _cpp_flags(package: str, target: str, header: str) -> tuple[list[str], list[str], list[str]]:
    """(include dirs, library dirs, compile definitions) of a C++ library and Eigen.

    From the PyPI wheels (cmeel prefix in site-packages: `coal`, `pin`, `cmeel-eigen`), the
    definitions read from the library's CMake config; else from pkg-config (a ROS / system
    install of the library).
    """
    if os.path.isfile(os.path.join(_PREFIX, 'include', header)):
        inc = [os.path.join(_PREFIX, 'include'), os.path.join(_PREFIX, 'include', 'eigen3')]
        return inc, [os.path.join(_PREFIX, 'lib')], _cmake_definitions(target)
    try:
        cflags = subprocess.run(['pkg-config', '--cflags', package], check=True,
                                capture_output=True, text=True).stdout
        libs = subprocess.run(['pkg-config', '--libs-only-L', package], check=True,
                              capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        raise SystemExit(f'leader_follower_cell: the {package} headers were not found (pip '
                         f'install -r requirements.txt, or a system {package} with '
                         f'pkg-config)') from exc
    flags = shlex.split(cflags)
    return ([f[2:] for f in flags if f.startswith('-I')],
            [f[2:] for f in shlex.split(libs) if f.startswith('-L')],
            [f[2:] for f in flags if f.startswith('-D')])


# the headers the extensions share (absolute: colcon may run setup.py from elsewhere)
_SHARED_INCLUDE = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'cell', 'include')


def _extension(name: str, source: str, flags: tuple[list[str], list[str], list[str]],
               libraries: list[str], extra: tuple[str, ...] = (),
               headers: tuple[str, ...] = ()) -> Extension:
    """A pybind11 extension built with the library flags of `_cpp_flags`.

    ``headers``: its own headers (beside the source), which a rebuild depends on.
    """
    import pybind11  # a build requirement (requirements.txt)
    inc, lib, defs = flags
    return Extension(
        # cell/include: the headers the extensions share (lfc/*.hpp)
        name, sources=[source],
        depends=[*sorted(glob(os.path.join(_SHARED_INCLUDE, 'lfc', '*.hpp'))), *headers],
        include_dirs=[pybind11.get_include(), _SHARED_INCLUDE, *inc],
        library_dirs=lib, runtime_library_dirs=lib, libraries=libraries,
        define_macros=[tuple(d.split('=', 1)) if '=' in d else (d, None) for d in defs],
        # no -march=native: Eigen's alignment must match the prebuilt libraries; NDEBUG: no
        # Eigen bounds asserts in the hot loop (4 us of 37 per tick when they were on); -g0:
        # no debug info (Python's CFLAGS have -g: 40 MB for _pin_dynamics with it)
        extra_compile_args=['-std=c++17', '-O2', '-DNDEBUG', '-fvisibility=hidden', '-g0',
                            *extra],
        language='c++')


def _extensions() -> list[Extension]:
    """The compiled parts: coal pairs, estimator, Pinocchio, motions, leader paths, monitor."""
    return [
        _extension('follower_controller.core._coal_pairs',
                   'follower_controller/core/_coal_pairs.cpp',
                   _cpp_flags('coal', 'coal::coal', 'coal/distance.h'), ['coal']),
        # the steepest-descent distance estimator (thesis 4.10-4.17; Eigen's fixed-size
        # types, no library)
        _extension('follower_controller.core._sd_estimator',
                   'follower_controller/core/_sd_estimator.cpp',
                   _cpp_flags('eigen3', 'Eigen3::Eigen', 'eigen3/Eigen/Core'), [],
                   headers=('follower_controller/core/sd_shapes.hpp',)),
        # -ffp-contract=off: no fused multiply-adds (where the CPU has them) but the explicit
        # std::fma of leader_step's emulation of numpy's BLAS order (_pin_dynamics.cpp)
        _extension('cell.core._pin_dynamics', 'cell/core/_pin_dynamics.cpp',
                   _cpp_flags('pinocchio', 'pinocchio::pinocchio_default',
                              'pinocchio/algorithm/aba.hpp'),
                   ['pinocchio_default', 'boost_serialization'], ('-ffp-contract=off',)),
        # the obstacle motions of a World at one time and the camera's noise on their poses
        # (no library: pybind11 and libm; -ffp-contract=off: the noise's explicit std::fma in
        # numpy's BLAS order, lfc/blas_order.hpp, and no other)
        _extension('cell.core._motions', 'cell/core/_motions.cpp', ([], [], []), [],
                   ('-ffp-contract=off',)),
        # the leader's operator paths and twist teleop (Eigen's fixed-size types, no library;
        # -ffp-contract=off: no fma but the explicit ones of numpy's BLAS order,
        # lfc/blas_order.hpp)
        _extension('leader_sim.core._paths', 'leader_sim/core/_paths.cpp',
                   _cpp_flags('eigen3', 'Eigen3::Eigen', 'eigen3/Eigen/Core'), [],
                   ('-ffp-contract=off',)),
        # the ground-truth monitor's tick: both arms' kinematics and the shapes' distances
        # (the Pinocchio flags: they carry coal's, Pinocchio is built with it)
        _extension('plant_sim.core._mesh_clearance', 'plant_sim/core/_mesh_clearance.cpp',
                   _cpp_flags('pinocchio', 'pinocchio::pinocchio_default',
                              'pinocchio/algorithm/kinematics.hpp'),
                   ['pinocchio_default', 'boost_serialization', 'coal']),
    ]


CONSOLE_SCRIPTS: list[str] = [
    'cell = leader_follower_cell.cli:main',
    'cell_record = cell.record_node:main',
    'cell_state_publisher = cell.state_publisher_node:main',
    'leader_replay = leader_sim.replay_node:main',
    'leader_teleop = leader_sim.teleop_node:main',
    'keyboard_teleop = leader_sim.keyboard_teleop:main',
    'obstacle_camera = plant_sim.camera_node:main',
    'plant_sim = plant_sim.plant_node:main',
    'follower_controller = follower_controller.controller_node:main',
    'cell_launch_gate = leader_follower_cell.launch_gate:main',
]

# pip, colcon and setuptools run this file as __main__; test/test_install.py imports it for
# data_files() and CONSOLE_SCRIPTS without building anything.
if __name__ == '__main__':
    setup(
        name=PACKAGE,
        version='0.1.0',
        packages=find_packages(include=['cell*', 'follower_controller*', 'leader_sim*',
                                        'plant_sim*', 'leader_follower_cell*']),
        data_files=data_files(),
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

"""The package installs like an ament_python package (colcon build, no --symlink-install).

- setup.py's data_files install every file of config/ (robots with their meshes, scenarios,
  node parameter files), the committed bags and launch/ into share/leader_follower_cell, with
  the ament resource marker and package.xml; every console entry point names a function;
- a real install of the package's Python code and data (setup.py build_py + install_data into
  a temp prefix; the C++ extensions are not needed for this) is found from outside both trees
  through the ament index (AMENT_PREFIX_PATH, what install/setup.bash sets): config_dir() is the
  install's share, and the cell layout, the URDF's meshes, every scenario and the bags load;
- package.xml declares every module the package's code imports.

The full colcon build (compiling the three C++ extensions, ~5 min here) is
scripts/colcon_install_check.sh; test_colcon_build runs it when LFC_COLCON_CHECK=1.
"""

from __future__ import annotations

import ast
import importlib
import os
from pathlib import Path
import runpy
import subprocess
import sys
import textwrap
from xml.etree import ElementTree

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'leader_follower_cell'
SHARE = f'share/{PACKAGE}'
PY_PACKAGES = ('cell', 'follower_controller', 'leader_sim', 'plant_sim', 'leader_follower_cell')


@pytest.fixture(scope='module')
def setup_py() -> dict:
    """setup.py's globals (data_files(), CONSOLE_SCRIPTS) without running setup()."""
    cwd = os.getcwd()
    os.chdir(ROOT)  # data_files() walks relative paths, as pip and colcon run it
    try:
        return runpy.run_path(str(ROOT / 'setup.py'), run_name='setup_py_under_test')
    finally:
        os.chdir(cwd)


def _tracked(*dirs: str) -> set[str]:
    out = subprocess.run(['git', 'ls-files', '-co', '--exclude-standard', *dirs], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout.split()
    return {p for p in out if not p.startswith('bags/runs/') and (ROOT / p).is_file()}


def test_data_files_install_config_bags_launch_marker_and_manifest(setup_py):
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        entries = setup_py['data_files']()
    finally:
        os.chdir(cwd)
    installed = {str(Path(dst) / Path(src).name): src for dst, srcs in entries for src in srcs}
    for dst, src in installed.items():
        assert (ROOT / src).is_file(), src
    want = _tracked('config', 'bags', 'launch')
    assert want, 'no files found (git ls-files)'
    # every file config_dir(), the meshes' package:// URIs, the bag paths and ros2 launch can
    # ask for, at the same relative path under share/
    missing = sorted(p for p in want if installed.get(f'{SHARE}/{p}') != p)
    assert not missing, missing
    assert installed[f'share/ament_index/resource_index/packages/{PACKAGE}'] == \
        f'resource/{PACKAGE}'
    assert installed[f'{SHARE}/package.xml'] == 'package.xml'
    # the pieces the checks below rely on are among them
    for p in ('config/cell.yaml', 'config/robots/kr16.urdf', 'config/scenarios/room_ee.yaml',
              'bags/leader_figure_eight/metadata.yaml', 'launch/cell.launch.py',
              'config/fastdds_profiles.xml'):
        assert f'{SHARE}/{p}' in installed, p
    assert not any('/runs/' in d or '__pycache__' in d for d in installed)


def test_every_console_entry_point_names_a_function(setup_py):
    names = set()
    for spec in setup_py['CONSOLE_SCRIPTS']:
        name, target = (s.strip() for s in spec.split('='))
        module, func = target.split(':')
        assert callable(getattr(importlib.import_module(module), func)), spec
        names.add(name)
    from leader_follower_cell.runner import NODES, RECORDER
    assert set(NODES) | {RECORDER, 'leader_replay', 'cell'} <= names


def test_an_installed_copy_finds_its_data_through_the_ament_index(tmp_path):
    lib, prefix = tmp_path / 'lib', tmp_path / 'prefix'
    r = subprocess.run([sys.executable, 'setup.py', '-q', 'build_py', '--build-lib', str(lib),
                        'install_data', '--install-dir', str(prefix)], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    share = prefix / SHARE
    assert (share / 'config' / 'cell.yaml').is_file()
    elsewhere = tmp_path / 'elsewhere'
    elsewhere.mkdir()
    probe = textwrap.dedent(f'''
        from pathlib import Path
        import cell
        assert Path(cell.__file__).is_relative_to({str(lib)!r}), cell.__file__
        from cell.core.cell_config import config_dir, load_cell_config, share_dir
        from cell.core.robot_shape import load_robot_shape
        from cell.core.scenario import list_scenarios, load_scenario
        print('config', config_dir())
        c = load_cell_config()
        print('urdf', c.follower.urdf)
        print('bodies', len(load_robot_shape(c.follower.urdf)))
        names = list_scenarios()
        print('scenarios', len(names), *(load_scenario(n).name for n in names))
        print('bag', *(p.name for p in sorted((share_dir() / 'bags').glob('*/*.mcap'))))
    ''')
    env = {k: v for k, v in os.environ.items() if k != 'LFC_CONFIG_DIR'}
    env.update(PYTHONPATH=str(lib), AMENT_PREFIX_PATH=str(prefix))
    r = subprocess.run([sys.executable, '-c', probe], cwd=elsewhere, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    out = dict(line.split(' ', 1) for line in r.stdout.splitlines())
    assert out['config'] == str(share / 'config')
    assert out['urdf'] == str(share / 'config' / 'robots' / 'kr16.urdf')
    assert int(out['bodies']) >= 7  # base, links 1-6 (+ the camera tool): every mesh loaded
    n, *names = out['scenarios'].split()
    assert int(n) == len(list((ROOT / 'config' / 'scenarios').glob('*.yaml'))) == len(names)
    assert out['bag'].split() == ['leader_figure_eight_0.mcap', 'leader_through_floor_0.mcap']
    # without the ament index entry (setup.bash not sourced, or AMENT_PREFIX_PATH unset): the
    # error says what to do
    for prefix_path in (str(tmp_path / 'nothing'), None):
        env.pop('AMENT_PREFIX_PATH', None)
        if prefix_path:
            env['AMENT_PREFIX_PATH'] = prefix_path
        r = subprocess.run([sys.executable, '-c', 'from cell.core.cell_config import '
                            'config_dir\nconfig_dir()'], cwd=elsewhere, env=env,
                           capture_output=True, text=True, timeout=120)
        assert r.returncode != 0
        assert 'CellConfigError' in r.stderr, r.stderr
        assert 'source the colcon install (install/setup.bash) or set LFC_CONFIG_DIR' in r.stderr


def test_lfc_config_dir_wins(tmp_path, monkeypatch):
    from cell.core.cell_config import config_dir, share_dir

    assert config_dir() == ROOT / 'config' and share_dir() == ROOT  # the source tree
    monkeypatch.setenv('LFC_CONFIG_DIR', str(tmp_path / 'cfg'))
    assert config_dir() == tmp_path / 'cfg' and share_dir() == tmp_path


# third-party modules the code imports -> the package.xml key that provides them
IMPORT_KEYS = {
    'rclpy': 'rclpy', 'rcl_interfaces': 'rcl_interfaces', 'builtin_interfaces':
    'builtin_interfaces', 'std_msgs': 'std_msgs', 'sensor_msgs': 'sensor_msgs',
    'geometry_msgs': 'geometry_msgs', 'visualization_msgs': 'visualization_msgs',
    'trajectory_msgs': 'trajectory_msgs',
    'diagnostic_msgs': 'diagnostic_msgs', 'rosgraph_msgs': 'rosgraph_msgs',
    'ament_index_python': 'ament_index_python', 'domain_coordinator': 'domain_coordinator',
    'numpy': 'python3-numpy', 'numba': 'python3-numba', 'llvmlite': 'python3-numba',
    'yaml': 'python3-yaml', 'matplotlib': 'python3-matplotlib',
    'zstandard': 'python3-zstandard', 'mcap': 'python3-mcap', 'rosbags': 'python3-rosbags-pip',
    'pinocchio': 'pinocchio', 'coal': 'coal',
    'launch': 'launch', 'launch_ros': 'launch_ros',
    # cell_state_publisher puts /tf on DDS where tf2_msgs imports (no PyPI wheel: not here)
    'tf2_msgs': 'tf2_msgs',
}
# imported inside a try / only by an optional command: not run-time dependencies
OPTIONAL = {'lz4': 'lz4 chunks of bags written elsewhere', 'distributed': 'cell stress --dask'}


def _imports(paths) -> set[str]:
    out = set()
    for f in paths:
        for n in ast.walk(ast.parse(f.read_text())):
            if isinstance(n, ast.Import):
                out |= {a.name.split('.')[0] for a in n.names}
            elif isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
                out.add(n.module.split('.')[0])
    return out - set(sys.stdlib_module_names) - set(PY_PACKAGES) - {'__future__'}


def test_package_xml_declares_every_imported_module():
    root = ElementTree.parse(ROOT / 'package.xml').getroot()
    assert root.get('format') == '3' and root.findtext('name') == PACKAGE
    assert root.find('export/build_type').text == 'ament_python'
    deps = {e.tag: set() for e in root}
    for e in root:
        deps[e.tag].add((e.text or '').strip())
    run = deps.get('exec_depend', set()) | deps.get('depend', set())
    build = deps.get('build_depend', set()) | deps.get('depend', set())
    code = [p for d in PY_PACKAGES for p in (ROOT / d).rglob('*.py')]
    used = _imports(code + list((ROOT / 'launch').glob('*.py')))
    unknown = sorted(used - set(IMPORT_KEYS) - set(OPTIONAL))
    assert not unknown, f'map these imports to a rosdep key here and in package.xml: {unknown}'
    missing = sorted({IMPORT_KEYS[m] for m in used if m in IMPORT_KEYS} - run)
    assert not missing, missing
    # setup.py builds the extensions with the Python pybind11 (python3-pybind11, not
    # pybind11-dev's headers alone), Eigen and Boost.Serialization (linked)
    assert 'pybind11' in _imports([ROOT / 'setup.py'])
    assert {'python3-pybind11', 'eigen', 'libboost-serialization-dev', 'pinocchio',
            'coal'} <= build
    # the keys rosdistro lacks are defined in rosdep.yaml, each for Debian and Ubuntu
    local = yaml.safe_load((ROOT / 'rosdep.yaml').read_text())
    all_keys = set().union(*deps.values())
    assert set(local) <= all_keys
    assert {'python3-pybind11', 'python3-zstandard', 'python3-mcap'} <= set(local)
    for key, rule in local.items():
        assert {'debian', 'ubuntu'} <= set(rule), key


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get('LFC_COLCON_CHECK') != '1',
                    reason='a full colcon build (~5 min, compiles the C++ extensions): set '
                           'LFC_COLCON_CHECK=1')
def test_colcon_build(tmp_path):
    r = subprocess.run(['bash', str(ROOT / 'scripts' / 'colcon_install_check.sh'),
                        str(tmp_path)], capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    assert 'colcon install check: ' in r.stdout and ' 0 failed' in r.stdout

#!/usr/bin/env bash
# A real colcon build of this package, as a ROS user makes it, and a check of the install.
#
#   scripts/colcon_install_check.sh [--symlink-install] [--reuse] [WORKDIR]
#
# 1. colcon (colcon-core, colcon-ros, colcon-python-setup-py from PyPI, via pip's cache) goes
#    into WORKDIR/colcon (pip --target), run by the project's .venv python so that setup.py
#    finds pybind11 and the coal / pin / cmeel-eigen headers there;
# 2. the package's tracked files (with their working-tree contents) are copied into
#    WORKDIR/ws/src/leader_follower_cell and `colcon build` builds it into WORKDIR/ws/install
#    (a copying install unless --symlink-install): the three C++ extensions compile here;
#    (--reuse: keep an install already in WORKDIR, only check it);
# 3. with install/setup.sh sourced (what setup.bash runs; colcon-bash is not installed here), from a directory outside both trees, it checks that the
#    package is imported from the install, that config_dir() is the install's share/ (through
#    ament_index_python), that the cell layout, every robot mesh, every scenario and the
#    committed bags are found there, that launch/cell.launch.py is installed, and that a node
#    entry point of install/lib/leader_follower_cell starts and exits (--help), that the three
#    compiled extensions are the install's, and that `cell simulate` runs room_ee from it.
#
# Prints one line per check and 'colcon install check: N passed, 0 failed' (exit 0) or the
# failures (exit 1). WORKDIR defaults to a new directory under /tmp and is left for a look.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SYMLINK=()
REUSE=0
if [[ "${1:-}" == "--symlink-install" ]]; then SYMLINK=(--symlink-install); shift; fi
if [[ "${1:-}" == "--reuse" ]]; then REUSE=1; shift; fi
WORK="${1:-$(mktemp -d /tmp/lfc-colcon-XXXXXX)}"
PY="$REPO/.venv/bin/python"
[[ -x "$PY" ]] || { echo "colcon install check: no $PY (run scripts/bootstrap.sh)"; exit 1; }
mkdir -p "$WORK"

if [[ ! -d "$WORK/colcon/colcon_core" ]]; then
  # --no-deps with colcon's own dependency closure minus what the venv has (setuptools, pytest,
  # packaging, empy, ...): the venv's copies stay the only ones on the path
  "$PY" -m pip install -q --disable-pip-version-check --no-deps --target "$WORK/colcon" \
    colcon-core colcon-ros colcon-python-setup-py colcon-package-selection colcon-cmake \
    colcon-library-path colcon-pkg-config colcon-recursive-crawl colcon-test-result \
    catkin-pkg distlib docutils coverage pytest-cov pytest-repeat pytest-rerunfailures
fi
export PYTHONPATH="$WORK/colcon${PYTHONPATH:+:$PYTHONPATH}"
colcon() { "$PY" -m colcon "$@"; }

SRC="$WORK/ws/src/leader_follower_cell"
if [[ $REUSE == 0 || ! -f "$WORK/ws/install/setup.sh" ]]; then
  rm -rf "$WORK/ws"
  mkdir -p "$SRC"
  (cd "$REPO" && git ls-files -co --exclude-standard -z | xargs -0 cp --parents -t "$SRC")
  cd "$WORK/ws"
  t0=$(date +%s)
  colcon build --base-paths src --build-base build --install-base install \
    --event-handlers console_direct- "${SYMLINK[@]}" > "$WORK/colcon_build.log" 2>&1 || {
    tail -40 "$WORK/colcon_build.log"; echo "colcon install check: colcon build failed"; exit 1; }
  echo "colcon build: $(( $(date +%s) - t0 )) s (log $WORK/colcon_build.log)"
fi

mkdir -p "$WORK/elsewhere"
cd "$WORK/elsewhere"
set +u
# shellcheck disable=SC1091
source "$WORK/ws/install/setup.sh"
set -u
unset LFC_CONFIG_DIR
INSTALL="$WORK/ws/install/leader_follower_cell"
# a --symlink-install that colcon makes with `setup.py develop` imports the package from the
# workspace's source tree, whose config/ then wins (cell_config.share_dir); with setuptools'
# develop lacking --editable, colcon falls back to a copying install (seen here)
DATA="$INSTALL/share/leader_follower_cell"
CODE="$INSTALL"
ALT=""
if [[ ${#SYMLINK[@]} -gt 0 ]]; then ALT="$SRC"; fi
export INSTALL WORK DATA CODE ALT
"$PY" - <<'EOF'
import os
from pathlib import Path
import shutil
import subprocess
import sys

install = Path(os.environ['INSTALL'])
share = install / 'share' / 'leader_follower_cell'  # what the ament index names
data = Path(os.environ['DATA'])                     # where the package reads its data
code = Path(os.environ['CODE'])                     # where it is imported from
alt = os.environ['ALT']                             # (a develop install: the source tree)
if alt and Path(__import__('cell').__file__).is_relative_to(alt):
    data = code = Path(alt)
failed = []
passed = 0


def check(what, ok, detail=''):
    global passed
    print(('ok   ' if ok else 'FAIL ') + what + (f': {detail}' if detail else ''))
    if ok:
        passed += 1
    else:
        failed.append(what)


import cell  # noqa: E402
check(f'cell is imported from {code}', Path(cell.__file__).is_relative_to(code), cell.__file__)
import leader_follower_cell  # noqa: E402
check(f'leader_follower_cell is imported from {code}',
      Path(leader_follower_cell.__file__).is_relative_to(code), leader_follower_cell.__file__)
from ament_index_python.packages import get_package_share_directory  # noqa: E402
check('ament index finds the package', Path(get_package_share_directory(
    'leader_follower_cell')) == share)
from cell.core.cell_config import config_dir, load_cell_config  # noqa: E402
check(f'config_dir() is {data}/config', config_dir() == data / 'config', str(config_dir()))
cellcfg = load_cell_config()
check('cell.yaml and the URDF are found', cellcfg.follower.urdf.is_file(),
      str(cellcfg.follower.urdf))
from cell.core.robot_shape import load_robot_shape  # noqa: E402
try:
    shape = load_robot_shape(cellcfg.follower.urdf)
    check('every collision mesh of the URDF loads from the share', len(shape) >= 7,
          f'{len(shape)} bodies')
except Exception as exc:  # noqa: BLE001
    check('every collision mesh of the URDF loads from the share', False, repr(exc))
from cell.core.scenario import list_scenarios, load_scenario  # noqa: E402
names = list_scenarios()
check('the ten scenarios are installed', len(names) == 10, ', '.join(names))
for n in names:
    load_scenario(n)
check('every scenario loads', True)
for bag in ('leader_figure_eight', 'leader_through_floor'):
    d = data / 'bags' / bag
    check(f'bag {bag} is installed', (d / 'metadata.yaml').is_file()
          and any(d.glob('*.mcap')))
check('launch/cell.launch.py is installed', (share / 'launch' / 'cell.launch.py').is_file())
for node in ('follower_controller', 'plant_sim', 'cell_record', 'cell_launch_gate'):
    exe = install / 'lib' / 'leader_follower_cell' / node
    r = subprocess.run([str(exe), '--help'], capture_output=True, text=True, timeout=300)
    check(f'{node} --help starts and exits 0', r.returncode == 0 and node in r.stdout,
          r.stdout.splitlines()[0] if r.stdout else r.stderr[-300:])
r = subprocess.run([str(install / 'lib' / 'leader_follower_cell' / 'cell'), 'scenarios'],
                   capture_output=True, text=True, timeout=300)
check('cell scenarios runs from the install', r.returncode == 0 and 'room_ee' in r.stdout,
      r.stderr[-300:])
import importlib  # noqa: E402
for ext in ('cell.core._pin_dynamics', 'follower_controller.core._coal_pairs',
            'follower_controller.core._sd_estimator', 'plant_sim.core._mesh_clearance'):
    mod = importlib.import_module(ext)
    check(f'compiled extension {ext} is built', Path(mod.__file__).is_relative_to(code),
          Path(mod.__file__).name)
out = Path(os.environ['WORK']) / 'sim_bag'
shutil.rmtree(out, ignore_errors=True)
r = subprocess.run([str(install / 'lib' / 'leader_follower_cell' / 'cell'), 'simulate',
                    '--scenario', 'room_ee', '--duration', '0.5', '--out', str(out)],
                   capture_output=True, text=True, timeout=900)
check('cell simulate runs room_ee from the install into a bag',
      r.returncode == 0 and (out / 'metadata.yaml').is_file(), r.stderr[-500:])
print(f'colcon install check: {passed} passed, {len(failed)} failed')
sys.exit(1 if failed else 0)
EOF

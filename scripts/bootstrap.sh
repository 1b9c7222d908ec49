#!/usr/bin/env bash
# Create or refresh .venv from PyPI with the pinned versions, then install the package
# in editable mode. Idempotent: when requirements/constraints/setup.py are unchanged since
# the last successful run, it only checks a stamp and exits in well under a second.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
VENV=.venv
STAMP=$VENV/.bootstrap-stamp
# the C++ extensions (setup.py): the coal pair batch, the steepest-descent estimator, the
# Pinocchio step and kinematics, the obstacle motions, the leader paths, the monitor
EXT=(follower_controller/core/_coal_pairs.cpp follower_controller/core/_sd_estimator.cpp
     cell/core/_pin_dynamics.cpp cell/core/_motions.cpp leader_sim/core/_paths.cpp
     plant_sim/core/_mesh_clearance.cpp)
want=$(cat requirements.txt constraints.txt setup.py setup.cfg package.xml "${EXT[@]}" \
  cell/include/lfc/*.hpp follower_controller/core/sd_shapes.hpp \
  | sha256sum | cut -d' ' -f1)
# each is built in place (next to its source) by the editable install
built=yes
for src in "${EXT[@]}"; do
  compgen -G "${src%.cpp}.*.so" >/dev/null || built=
done
if [[ -x $VENV/bin/python && -f $STAMP && "$(cat "$STAMP")" == "$want" && -n $built ]]; then
  exit 0
fi
echo "bootstrap: creating/refreshing $VENV (pinned versions from PyPI)" >&2
[[ -x $VENV/bin/python ]] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade 'pip>=24'
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
  -r requirements.txt -c constraints.txt
# builds the C++ extensions (${EXT[*]}) against the coal, pin and Eigen wheels, one after
# the other: ~2 min (_coal_pairs ~30 s; _pin_dynamics ~75 s, ~30 s of it instantiating
# Pinocchio's model deserialization)
# (the warning silenced is setuptools' generic note that editable installs import from here)
PYTHONWARNINGS='ignore:Editable installation' \
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps \
  --no-build-isolation -e .
"$VENV/bin/python" -c 'import rclpy, pinocchio, coal, rosbags, mcap
from follower_controller.core import _coal_pairs, _sd_estimator
from cell.core import _motions, _pin_dynamics
from leader_sim.core import _paths' >/dev/null
# compile the numba kernels once (~40 s) so that nodes starting together only load them
"$VENV/bin/cell" warmup >&2
echo "$want" > "$STAMP"
echo "bootstrap: done" >&2

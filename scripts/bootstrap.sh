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
EXT=follower_controller/core/_coal_pairs.cpp
want=$(cat requirements.txt constraints.txt setup.py setup.cfg package.xml $EXT | sha256sum | cut -d' ' -f1)
# the compiled coal pair batch is built in place by the editable install
built=$(ls follower_controller/core/_coal_pairs.*.so 2>/dev/null | head -1 || true)
if [[ -x $VENV/bin/python && -f $STAMP && "$(cat "$STAMP")" == "$want" && -n $built ]]; then
  exit 0
fi
echo "bootstrap: creating/refreshing $VENV (pinned versions from PyPI)" >&2
[[ -x $VENV/bin/python ]] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade 'pip>=24'
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
  -r requirements.txt -c constraints.txt
# builds the C++ coal pair batch ($EXT, ~30 s) against the coal and Eigen wheels
# (the warning silenced is setuptools' generic note that editable installs import from here)
PYTHONWARNINGS='ignore:Editable installation' \
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps \
  --no-build-isolation -e .
"$VENV/bin/python" -c 'import rclpy, pinocchio, coal, rosbags, mcap
from follower_controller.core import _coal_pairs' >/dev/null
# compile the numba kernels once (~40 s) so that nodes starting together only load them
"$VENV/bin/cell" warmup >&2
echo "$want" > "$STAMP"
echo "bootstrap: done" >&2

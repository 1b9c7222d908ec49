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
want=$(cat requirements.txt constraints.txt setup.py setup.cfg package.xml | sha256sum | cut -d' ' -f1)
if [[ -x $VENV/bin/python && -f $STAMP && "$(cat "$STAMP")" == "$want" ]]; then
  exit 0
fi
echo "bootstrap: creating/refreshing $VENV (pinned versions from PyPI)" >&2
[[ -x $VENV/bin/python ]] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade 'pip>=24'
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
  -r requirements.txt -c constraints.txt
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
"$VENV/bin/python" -c 'import rclpy, pinocchio, coal, rosbags, mcap' >/dev/null
# compile the numba kernels once (~40 s) so that nodes starting together only load them
"$VENV/bin/cell" warmup >&2
echo "$want" > "$STAMP"
echo "bootstrap: done" >&2

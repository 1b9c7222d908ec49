#!/usr/bin/env bash
# Run the test suite; fail on any failure and also when no test ran (pytest exit 5).
set -uo pipefail
cd "$(dirname "$0")/.."
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
export PYTHONHASHSEED=0
.venv/bin/python -m pytest -q -ra --hypothesis-profile=ci "$@"
rc=$?
if [[ $rc -eq 5 ]]; then
  echo 'run_tests: pytest collected no tests: failing' >&2
  exit 1
fi
exit $rc

"""Test-session settings.

- Hypothesis profiles: ``ci`` (used by scripts/run_tests.sh) draws the same examples every
  run. A property that fails in CI then fails the same way on every re-run and on a
  developer's machine; fresh random exploration happens with the default profile (``pytest``
  directly, or ``--hypothesis-seed``).
- Fast DDS: the cell's XML defaults (config/fastdds_profiles.xml, a 50 ms heartbeat), as the
  runner gives its nodes (`cell.procs.ros_env`), for this process's own participants and
  every node a test starts, set before any participant exists.
"""

import os

from hypothesis import settings

from cell.procs import FASTDDS_PROFILES_ENV, fastdds_profiles

settings.register_profile('ci', derandomize=True, database=None, print_blob=True)
os.environ.setdefault(FASTDDS_PROFILES_ENV, str(fastdds_profiles()))

"""Hypothesis profiles: ``ci`` (used by scripts/run_tests.sh) draws the same examples every run.

A property that fails in CI then fails the same way on every re-run and on a developer's
machine; fresh random exploration happens with the default profile (``pytest`` directly, or
``--hypothesis-seed``).
"""

from hypothesis import settings

settings.register_profile('ci', derandomize=True, database=None, print_blob=True)

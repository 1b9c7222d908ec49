"""The kernel cache is keyed by the kernel sources' content (cell/core/numba_cache.py)."""

from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys

from cell.core import numba_cache

ROOT = Path(__file__).resolve().parents[1]


def _cache_dir(env: dict[str, str]) -> str:
    code = ('from cell.core import numba_cache; import numba; '
            'print(numba.config.CACHE_DIR)')
    return subprocess.run([sys.executable, '-c', code], cwd=ROOT, env=env, check=True,
                          capture_output=True, text=True).stdout.strip()


def test_kernels_cache_under_the_digest_of_their_sources():
    env = {k: v for k, v in os.environ.items() if k != 'NUMBA_CACHE_DIR'}
    got = _cache_dir(env)
    assert Path(got) == numba_cache.CACHE_ROOT / numba_cache.sources_digest()
    assert Path(got).is_dir()


def test_digest_follows_every_core_source(tmp_path):
    for pkg in ('cell', 'follower_controller'):
        (tmp_path / pkg / 'core').mkdir(parents=True)
        (tmp_path / pkg / 'core' / 'a.py').write_text('x = 1\n')
    before = numba_cache.sources_digest(tmp_path)
    (tmp_path / 'follower_controller' / 'core' / 'a.py').write_text('x = 2\n')
    assert numba_cache.sources_digest(tmp_path) != before
    (tmp_path / 'follower_controller' / 'core' / 'a.py').write_text('x = 1\n')
    assert numba_cache.sources_digest(tmp_path) == before
    (tmp_path / 'cell' / 'core' / 'b.py').write_text('')
    assert numba_cache.sources_digest(tmp_path) != before


def test_a_user_cache_dir_is_left_alone(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    assert _cache_dir(env) == str(tmp_path)

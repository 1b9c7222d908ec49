"""Compiled-kernel caches keyed by the kernel sources' content (numba tracks only its own file).

numba's on-disk cache (``cache=True``) keys a function by the modification stamp of the file
that defines it, not of the files whose functions it calls and compiles in: after an edit of
``joint_limits.py`` the cached ``fast_kernels.torque`` still ran the old
``shape_acceleration``. Deleting the caches when the sources change is not enough either: a
process that compiled the old sources and is still running (a test session, a stress
worker) saves its machine code later, under a file stamp that is still valid, and every
later process loads the old kernel (seen: a reverted edit of ``joint_limits.py`` kept
running for the next runs).

So the cache lives in a directory named by a hash of the kernel packages' ``core`` sources,
``.numba_cache/<digest>/`` at the repository root: a process compiled from other sources
writes into its own digest's directory, which no process with these sources reads. Other
digests' directories untouched for a day are removed when the sources change. Set here, at
the first kernel import and before any kernel is declared (``numba.config.CACHE_DIR``); a
``NUMBA_CACHE_DIR`` the user set is left alone, and so is a read-only install (numba's
default locations).
Costs ~1 ms per process.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
import shutil
import time

_ROOT = Path(__file__).resolve().parents[2]
# the packages whose core has numba kernels (leader_sim's and plant_sim's are C++ now: an
# edit of their sources need not recompile the controller's kernels)
_PACKAGES = ('cell', 'follower_controller')
CACHE_ROOT = _ROOT / '.numba_cache'
STALE_AFTER_S = 86400.0
_done = False


def _sources(root: Path) -> list[Path]:
    return sorted(p for pkg in _PACKAGES for p in (root / pkg / 'core').glob('*.py'))


def sources_digest(root: Path = _ROOT) -> str:
    """A hash of the kernel sources (the ``core`` modules of the kernel packages under root)."""
    h = hashlib.sha256()
    for p in _sources(root):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:20]


def _drop_legacy_caches() -> None:
    # caches written beside the modules before the cache moved (their stamps may be valid)
    for pkg in _PACKAGES:
        for pattern in ('*.nbi', '*.nbc'):
            for f in (_ROOT / pkg).rglob(pattern):
                try:
                    f.unlink()
                except OSError:   # (another process removed it first)
                    pass


def refresh() -> Path | None:
    """Point numba's cache at this digest's directory, once per process; returns it.

    None when the user chose NUMBA_CACHE_DIR or the repository is not writable.
    """
    global _done
    if _done:
        return None
    _done = True
    if os.environ.get('NUMBA_CACHE_DIR'):
        return None
    here = CACHE_ROOT / sources_digest()
    try:
        fresh = not here.is_dir()
        here.mkdir(parents=True, exist_ok=True)
    except OSError:   # a read-only install: its caches were built with it
        return None
    if fresh:
        # other digests' directories untouched for a day (a process of other sources that
        # still runs keeps writing into its own)
        now = time.time()
        for old in CACHE_ROOT.iterdir():
            if old != here and now - old.stat().st_mtime > STALE_AFTER_S:
                shutil.rmtree(old, ignore_errors=True)
        _drop_legacy_caches()
    import numba   # (after the directory is chosen: kernels are declared after this import)
    numba.config.CACHE_DIR = str(here)
    return here


refresh()

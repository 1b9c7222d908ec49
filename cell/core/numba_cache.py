"""Drop the compiled-kernel caches when any kernel source changed (numba tracks only its own).

numba's on-disk cache (``cache=True``) keys a function by the modification stamp of the file
that defines it, not of the files whose functions it calls and compiles in: after an edit of
``joint_limits.py`` the cached ``fast_kernels.torque`` still ran the old
``shape_acceleration``. Here the sources of every package's ``core`` modules are hashed at
the first kernel import; when the hash differs from the one stored beside the caches, every
cache file (``*.nbi``, ``*.nbc``) of the package is removed, so each kernel compiles afresh
once (``cell warmup``). Costs ~1 ms per process.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[2]
_PACKAGES = ('cell', 'follower_controller', 'plant_sim', 'leader_sim')
_STAMP = Path(__file__).resolve().parent / '__pycache__' / 'numba_sources.sha256'
_done = False


def _sources() -> list[Path]:
    return sorted(p for pkg in _PACKAGES for p in (_ROOT / pkg / 'core').glob('*.py'))


def refresh() -> bool:
    """Remove stale kernel caches once per process; True if they were removed."""
    global _done
    if _done:
        return False
    _done = True
    h = hashlib.sha256()
    for p in _sources():
        h.update(p.name.encode())
        h.update(p.read_bytes())
    digest = h.hexdigest()
    try:
        if _STAMP.read_text().strip() == digest:
            return False
    except OSError:
        pass
    for pkg in _PACKAGES:
        for pattern in ('*.nbi', '*.nbc'):
            for f in (_ROOT / pkg).rglob(pattern):
                try:
                    f.unlink()
                except OSError:   # (another process removed it first)
                    pass
    try:
        _STAMP.parent.mkdir(exist_ok=True)
        _STAMP.write_text(digest + '\n')
    except OSError:   # a read-only install: its caches were built with it
        pass
    return True


refresh()

"""Lint as tests: flake8 (99 columns, single quotes) and pep257 (google convention)."""

from __future__ import annotations

from pathlib import Path
import subprocess
import sys

ROOT = Path(__file__).resolve().parents[1]
TARGETS = ['cell', 'follower_controller', 'leader_sim', 'plant_sim', 'leader_follower_cell',
           'test', 'bench', 'launch', 'setup.py']
# ament_pep257's default ignore list (missing docstrings are not an error for it).
PEP257_IGNORE = 'D100,D101,D102,D103,D104,D105,D106,D107,D203,D212,D404'


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)


def test_flake8():
    r = _run(['flake8', *[t for t in TARGETS if (ROOT / t).exists()]])
    assert r.returncode == 0, r.stdout + r.stderr


def test_pep257():
    r = _run(['pydocstyle', '--convention=google', f'--add-ignore={PEP257_IGNORE}',
              *[t for t in TARGETS if (ROOT / t).exists()]])
    assert r.returncode == 0, r.stdout + r.stderr

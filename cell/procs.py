"""Child processes of the launch-free runner: start, watch, stop by PID, log tails.

Each process runs in its own session (process group) so that a signal reaches it and
anything it started; stopping sends SIGINT, waits a grace period, then SIGKILL.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Sequence


@dataclass
class Proc:
    """One started child: its name, Popen handle and log file."""

    name: str
    popen: subprocess.Popen
    log_path: Path
    started_s: float = field(default_factory=time.monotonic)

    @property
    def pid(self) -> int:
        """Process id."""
        return self.popen.pid

    def alive(self) -> bool:
        """True while the process runs."""
        return self.popen.poll() is None

    def tail(self, n: int = 30) -> str:
        """The last n lines of its log."""
        try:
            lines = self.log_path.read_text(errors='replace').splitlines()
        except OSError:
            return '(no log)'
        return '\n'.join(lines[-n:])


FASTDDS_PROFILES_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'


def fastdds_profiles() -> Path:
    """The cell's Fast DDS XML defaults (config/fastdds_profiles.xml: a 50 ms heartbeat)."""
    from cell.core.cell_config import config_dir

    return config_dir() / 'fastdds_profiles.xml'


def ros_env(domain_id: int, extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a child ROS process on its own domain, localhost discovery only.

    Fast DDS gets the cell's XML defaults (config/fastdds_profiles.xml: a 50 ms heartbeat, so
    that a sample lost on the transport is repaired within the run) unless the caller's
    environment names its own profiles file.
    """
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env.setdefault(FASTDDS_PROFILES_ENV, str(fastdds_profiles()))
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_LOGGING_BUFFERED_STREAM'] = '0'
    env.update(extra or {})
    return env


def start(name: str, module: str, args: Sequence[str], *, env: dict[str, str],
          log_dir: Path) -> Proc:
    """Start `python -m module args...` with stdout/stderr to log_dir/name.log."""
    log_dir.mkdir(parents=True, exist_ok=True)
    log_path = log_dir / f'{name}.log'
    log = open(log_path, 'wb')
    popen = subprocess.Popen([sys.executable, '-m', module, *args], stdout=log,
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                             start_new_session=True)
    log.close()
    return Proc(name, popen, log_path)


def stop(procs: Sequence[Proc], *, grace_s: float = 5.0) -> dict[str, int]:
    """SIGINT every live process (by PID), then SIGKILL the ones still alive after grace_s.

    Returns:
        name -> exit code (negative: killed by that signal).
    """
    for p in procs:
        if p.alive():
            try:
                os.kill(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + grace_s
    for p in procs:
        left = max(0.0, deadline - time.monotonic())
        try:
            p.popen.wait(timeout=left)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.popen.wait(timeout=5.0)
    return {p.name: p.popen.returncode for p in procs}

"""Launch-free ROS 2 test helpers: an isolated context, a checked spin loop, processes by PID.

- :func:`ros_env` gives each test its own ``rclpy.Context`` on its own DDS domain (reserved with
  ``domain_coordinator.domain_id()``), discovery limited to this machine
  (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), and the environment to hand to subprocesses so
  they join the same domain.
- :func:`spin_until` spins an executor until a predicate holds or a deadline passes, and returns
  whether the predicate held: it really evaluates the predicate (a well-known helper in rosbag2's
  tests returns True without checking); :func:`spin_nodes_until` also calls the graph nodes'
  ``poll`` (their start gate and watchdogs), :func:`parameter_list` builds their overrides.
- :class:`ManagedProcess` starts a subprocess with its output in a log file and ends it by PID:
  SIGINT, then SIGKILL after a grace period.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Callable, Iterator, Sequence

import domain_coordinator
import rclpy
from rclpy.context import Context
from rclpy.executors import Executor
from rclpy.node import Node

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable


class RosEnv:
    """One test's ROS world: context, domain id, subprocess environment, nodes to clean up."""

    def __init__(self, context: Context, domain_id: int, env: dict[str, str]) -> None:
        """Keep the pieces; use :func:`ros_env` to make one."""
        self.context = context
        self.domain_id = domain_id
        self.env = env
        self._nodes: list[Node] = []

    def node(self, name: str, **kwargs: object) -> Node:
        """Create a node in this context; it is destroyed when the environment closes."""
        node = Node(name, context=self.context, **kwargs)
        self._nodes.append(node)
        return node

    def adopt(self, node: Node) -> Node:
        """Destroy ``node`` (made elsewhere in this context) when the environment closes."""
        self._nodes.append(node)
        return node

    def close(self) -> None:
        """Destroy the nodes and shut the context down."""
        for node in reversed(self._nodes):
            with contextlib.suppress(Exception):
                node.destroy_node()
        self._nodes.clear()
        self.context.try_shutdown()


@contextlib.contextmanager
def ros_env() -> Iterator[RosEnv]:
    """Yield a fresh :class:`RosEnv` on a reserved domain id; release everything after."""
    reservation = domain_coordinator.domain_id()
    domain_id = reservation.__enter__()
    try:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1',
                   RCUTILS_COLORIZED_OUTPUT='0')
        context = Context()
        rclpy.init(context=context, domain_id=domain_id)
        ros = RosEnv(context, domain_id, env)
        try:
            yield ros
        finally:
            ros.close()
    finally:
        # Never hand the test's exception to domain_coordinator's generator: it swallows
        # OSError and then fails with "generator didn't stop after throw()".
        reservation.__exit__(None, None, None)


def spin_until(executor: Executor, predicate: Callable[[], bool], timeout_s: float, *,
               step_s: float = 0.01) -> bool:
    """Spin ``executor`` until ``predicate()`` is true or ``timeout_s`` passes.

    The predicate is checked before the first spin and after every ``spin_once``; every
    ``spin_once`` gets a timeout (an EventsExecutor spun without one never returns).

    Returns:
        True as soon as the predicate holds, False when the deadline passed first.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        remaining = deadline - time.monotonic()
        if remaining <= 0.0:
            return False
        executor.spin_once(timeout_sec=min(step_s, remaining))


def spin_for(executor: Executor, duration_s: float, *, step_s: float = 0.01) -> None:
    """Spin ``executor`` for ``duration_s`` [s]."""
    spin_until(executor, lambda: False, duration_s, step_s=step_s)


def spin_nodes_until(executor: Executor, nodes: Sequence[object],
                     predicate: Callable[[], bool], timeout_s: float) -> bool:
    """:func:`spin_until`, calling each graph node's ``poll()`` first (as ``run_node`` does)."""
    def check() -> bool:
        for n in nodes:
            n.poll()
        return predicate()
    return spin_until(executor, check, timeout_s, step_s=0.005)


def parameter_list(params: dict[str, object], **extra: object) -> list:
    """``parameter_overrides`` for a node: ``params`` (e.g. ``node_parameters``) + ``extra``."""
    from rclpy.parameter import Parameter

    return [Parameter(k, value=v) for k, v in {**params, **extra}.items()]


class ManagedProcess:
    """A subprocess whose stdout and stderr go to ``log_path``; ended by its PID.

    Use as a context manager: the process is stopped (SIGINT, then SIGKILL) on exit.
    """

    def __init__(self, args: Sequence[str], *, env: dict[str, str], log_path: Path,
                 cwd: Path | None = None, nice: int | None = None) -> None:
        """Start ``args``; ``nice`` sets its scheduling priority where permitted."""
        self.args = list(args)
        self.log_path = log_path
        self._log = open(log_path, 'wb')

        def set_priority() -> None:
            if nice is not None:
                with contextlib.suppress(OSError):
                    os.setpriority(os.PRIO_PROCESS, 0, nice)

        self._popen = subprocess.Popen(self.args, env=env, cwd=cwd or REPO,
                                       stdin=subprocess.DEVNULL, stdout=self._log,
                                       stderr=subprocess.STDOUT, preexec_fn=set_priority)
        self.pid = self._popen.pid

    @property
    def returncode(self) -> int | None:
        """Exit code once the process ended (negative: killed by that signal), else None."""
        return self._popen.poll()

    def output(self) -> str:
        """Everything the process printed so far (also after `stop` closed the log)."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def wait_for_output(self, text: str, timeout_s: float) -> bool:
        """Wait until ``text`` appears in the output; False on timeout or early exit."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if self.returncode is not None:
                return text in self.output()
            time.sleep(0.02)
        return False

    def wait(self, timeout_s: float) -> int | None:
        """Wait up to ``timeout_s`` for the process to end; its exit code or None."""
        try:
            return self._popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def send(self, sig: int) -> None:
        """Send ``sig`` to the process by PID (nothing if it already ended)."""
        if self._popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def stop(self, grace_s: float = 5.0) -> int:
        """SIGINT, wait ``grace_s``, then SIGKILL; returns the exit code."""
        self.send(signal.SIGINT)
        code = self.wait(grace_s)
        if code is None:
            self.send(signal.SIGKILL)
            code = self._popen.wait()
        self._log.close()
        return code

    def __enter__(self) -> ManagedProcess:
        """Return self."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Stop the process if it still runs."""
        if self._popen.poll() is None:
            self.stop(grace_s=3.0)
        else:
            self._log.close()


def python_module(module: str, *args: str) -> list[str]:
    """Command line running ``python -m module args...`` with this interpreter."""
    return [PYTHON, '-m', module, *args]

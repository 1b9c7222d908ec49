"""How every node of the graph runs: its main loop, signals, exit codes, timers, logging.

- :class:`StopFlag`: SIGINT/SIGTERM set a flag (a second signal interrupts for real), so the
  spin loop ends where it is safe and the node closes cleanly;
- :func:`run_node`: ``rclpy.init`` without rclpy's signal handlers, build the node (a bad
  parameter prints a message naming it and returns exit code 2), spin an
  ``rclpy.experimental.EventsExecutor`` with ``spin_once(timeout_sec=...)`` calling the node's
  ``poll()`` between events, and return the node's exit code; with ``$CELL_RT_PRIORITY`` set
  the process runs SCHED_FIFO (:func:`_realtime_priority`);
- :func:`steady_timer`, :class:`Throttle`, :func:`percentiles_ms`: a wall-clock timer in a
  sim-time node, throttled log lines, latency percentiles for the diagnostics.

Exit codes of the nodes: 0 done or interrupted, 1 unexpected error, 2 bad parameter (cannot
start), 3 persistent fault (the plant: no command for ``max_consecutive_timeouts`` states).
"""

from __future__ import annotations

import gc
import math
import os
import signal
import sys
import time
from typing import Any, Callable, Sequence

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_BAD_PARAMETER = 2
EXIT_FAULT = 3
RT_PRIORITY_ENV = 'CELL_RT_PRIORITY'


class StopFlag:
    """SIGINT/SIGTERM handler that only sets a flag (a second signal interrupts for real)."""

    def __init__(self) -> None:
        """Install the handlers for SIGINT and SIGTERM."""
        self.signal: int | None = None
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, _frame: Any) -> None:
        if self.signal is not None:
            raise KeyboardInterrupt
        self.signal = signum


def steady_timer(node: Any, period_s: float, callback: Callable[[], None]) -> Any:
    """A timer on the steady (wall) clock, also in a node that uses sim time."""
    from rclpy.clock import Clock, ClockType

    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


class Throttle:
    """At most one log line per key and period."""

    def __init__(self, period_s: float = 1.0) -> None:
        """Remember the period [s]."""
        self.period_s = period_s
        self._last: dict[str, float] = {}

    def __call__(self, key: str) -> bool:
        """True if a line for ``key`` may be logged now."""
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) >= self.period_s:
            self._last[key] = now
            return True
        return False


def percentiles_ms(samples_s: Sequence[float]) -> dict[str, float]:
    """{'p50': .., 'p99': .., 'max': ..} of samples [s] in [ms] (NaN when empty)."""
    import numpy as np

    if len(samples_s) == 0:
        return {'p50': math.nan, 'p99': math.nan, 'max': math.nan}
    a = np.asarray(samples_s, dtype=float) * 1e3
    return {'p50': float(np.percentile(a, 50)), 'p99': float(np.percentile(a, 99)),
            'max': float(a.max())}


def _realtime_priority(name: str) -> None:
    """SCHED_FIFO at priority ``$CELL_RT_PRIORITY`` (1-99) for this process, if set.

    Set before rclpy starts its DDS threads, which inherit it (as ros2_control's controller
    manager does for its loop). Without the privilege (CAP_SYS_NICE / an rtprio limit) the
    node says so once and runs at normal priority.
    """
    value = os.environ.get(RT_PRIORITY_ENV, '')
    if not value:
        return
    try:
        prio = int(value)
        if not 1 <= prio <= 99:
            raise ValueError(value)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except ValueError:
        print(f'{name}: ignoring {RT_PRIORITY_ENV}={value!r} (want 1-99)', file=sys.stderr,
              flush=True)
    except OSError as exc:
        print(f'{name}: no realtime priority ({exc.strerror}); running at normal priority',
              file=sys.stderr, flush=True)


def help_requested(args: Sequence[str] | None) -> bool:
    """True when ``-h`` / ``--help`` comes before ``--ros-args`` (default: ``sys.argv``)."""
    argv = list(sys.argv[1:] if args is None else args)
    if '--ros-args' in argv:
        argv = argv[:argv.index('--ros-args')]
    return '-h' in argv or '--help' in argv


def print_node_help(name: str, doc: str | None) -> None:
    """Print a node's usage (its module docstring): help never starts a node."""
    print(f'{name}: ROS 2 node; every setting is a ROS parameter (--ros-args -p NAME:=VALUE, '
          f'--params-file FILE).\n\n{(doc or "").strip()}')


def run_node(factory: Callable[[], Any], name: str, args: list[str] | None = None) -> int:
    """Init rclpy, build the node, spin an EventsExecutor until stopped; the exit code.

    The node provides ``poll()`` (called after every ``spin_once``), ``spin_timeout_s``,
    ``exit_code`` (None while running) and ``close()`` (called before ``destroy_node``).
    ``-h`` / ``--help`` prints the node module's docstring and returns 0 without starting.
    """
    if help_requested(args):
        print_node_help(name, sys.modules[factory.__module__].__doc__)
        return EXIT_OK
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    _realtime_priority(name)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopFlag()
    node = None
    code = EXIT_OK
    try:
        try:
            node = factory()
        except (ValueError, ParameterException) as exc:
            print(f'{name}: cannot start: {exc}', file=sys.stderr, flush=True)
            return EXIT_BAD_PARAMETER
        executor = EventsExecutor()
        executor.add_node(node)
        # Everything built so far (modules, models, kernels) lives as long as the process:
        # move it out of the collector's reach, so that a full collection in the loop scans
        # only what the loop allocates (ms-long pauses otherwise, late realtime commands).
        gc.collect()
        gc.freeze()
        timeout = node.spin_timeout_s
        while stop.signal is None and node.exit_code is None and rclpy.ok():
            executor.spin_once(timeout_sec=timeout)
            node.poll()
        code = node.exit_code or EXIT_OK
    except (KeyboardInterrupt, ExternalShutdownException):
        code = node.exit_code or EXIT_OK if node is not None else EXIT_OK
    finally:
        if node is not None:
            try:
                node.close()
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
    return int(code)

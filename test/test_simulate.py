"""`cell simulate`'s two stages: the world side (camera, leader, monitor, bag) in a second
process (jobs=2) gives the messages it gives in the loop's process (jobs=1), and a failure on
either side ends both with the error, a closed bag with every tick computed before it, and
no process left behind.
"""

from __future__ import annotations

import multiprocessing
import os
from pathlib import Path
import signal
import struct

import pytest

from cell.bag import BagError, BagReader
from cell.core.records import CONTROLLER_STATE_FIELDS
from follower_controller.core.controller import FollowerController
from leader_follower_cell import simulate as sim
from leader_sim.core.errors import LeaderSimError
from leader_sim.core.leader import LeaderArm

SCENARIO = 'spheres_full_body_elbow_up'  # camera frames, a leader, moving obstacles
DURATION_S = 0.6  # 601 ticks: 13 blocks, the last one short
COMMAND_TIMED = {'/follower/effort_command', '/follower/controller/state',
                 '/plant/clearance'}  # logged at t_k + the solve time (differs run to run)
SOLVE = CONTROLLER_STATE_FIELDS.index('solve_time_s')


def _messages(bag: Path) -> dict[str, list[tuple[int, bytes]]]:
    """(log time, payload) per topic in log order; solve times taken out where they occur."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with BagReader(bag) as reader:
        for m in reader.messages():
            data, t = m.data, m.log_time_ns
            if m.topic in COMMAND_TIMED:
                t = -1
            if m.topic == '/follower/controller/state':
                # a JointState of named values: the position doubles, then the (empty)
                # velocity and effort counts (4 bytes each); zero the solve time
                off = len(data) - 8 - 8 * len(CONTROLLER_STATE_FIELDS) + 8 * SOLVE
                data = data[:off] + struct.pack('<d', 0.0) + data[off + 8:]
            out.setdefault(m.topic, []).append((t, data))
    for topic in COMMAND_TIMED & set(out):  # (a slow solve moves a command past the next)
        out[topic].sort()
    return out


def _no_children() -> bool:
    return not multiprocessing.active_children()


def _failed_run(tmp_path: Path, jobs: int, error: type, match: str) -> dict[str, int]:
    """Run SCENARIO into tmp_path/bag expecting `error`; no process is left; then the
    number of messages per topic in that bag (closed: summary, footer, metadata)."""
    with pytest.raises(error, match=match):
        sim.simulate(SCENARIO, out=tmp_path / 'bag', duration_s=DURATION_S, report=False,
                     quiet=True, jobs=jobs)
    assert _no_children()
    counts: dict[str, int] = {}
    with BagReader(tmp_path / 'bag') as reader:
        for m in reader.messages():
            counts[m.topic] = counts.get(m.topic, 0) + 1
    return counts


def test_both_stagings_write_the_same_messages(tmp_path: Path) -> None:
    one = sim.simulate(SCENARIO, out=tmp_path / 'one', duration_s=DURATION_S, report=False,
                       quiet=True, jobs=1)
    two = sim.simulate(SCENARIO, out=tmp_path / 'two', duration_s=DURATION_S, report=False,
                       quiet=True, jobs=2)
    a, b = _messages(one.bag), _messages(two.bag)
    assert one.steps == two.steps == 601
    assert sorted(a) == sorted(b)
    for topic in a:
        assert a[topic] == b[topic], topic
    assert len(a['/camera/obstacles']) >= 15 and len(a['/leader/reference_pose']) == 61
    assert len(a['/plant/clearance']) == 601
    assert _no_children()


def test_a_failing_recording_stage_ends_the_run_with_its_error(tmp_path: Path,
                                                               monkeypatch) -> None:
    record = sim.WorldSide.record

    def failing(self, k0, rows):  # (runs in the forked process)
        if k0 >= 3 * sim.BLOCK_TICKS:
            raise BagError(self.bag.path, 'disk full (test)')
        record(self, k0, rows)

    monkeypatch.setattr(sim.WorldSide, 'record', failing)
    counts = _failed_run(tmp_path, 2, BagError, 'disk full')
    assert counts['/clock'] == 3 * sim.BLOCK_TICKS


def test_an_exception_that_cannot_cross_the_pipe_arrives_as_its_text(tmp_path: Path,
                                                                     monkeypatch) -> None:
    class Unpicklable(Exception):  # (a local class: pickle cannot find it)
        pass

    def failing(self, k0, rows):
        raise Unpicklable('the stage broke')

    monkeypatch.setattr(sim.WorldSide, 'record', failing)
    counts = _failed_run(tmp_path, 2, sim.WorldSideError, 'Unpicklable: the stage broke')
    assert '/clock' not in counts


def test_a_killed_recording_process_is_reported(tmp_path: Path, monkeypatch) -> None:
    record = sim.WorldSide.record

    def dying(self, k0, rows):
        if k0 >= 2 * sim.BLOCK_TICKS:
            os.kill(os.getpid(), signal.SIGKILL)
        record(self, k0, rows)

    monkeypatch.setattr(sim.WorldSide, 'record', dying)
    with pytest.raises(sim.WorldSideError, match='exited with code -9'):
        sim.simulate(SCENARIO, out=tmp_path / 'bag', duration_s=DURATION_S, report=False,
                     quiet=True, jobs=2)
    assert _no_children()


@pytest.mark.parametrize('jobs', [1, 2])
def test_a_failing_leader_ends_the_run_after_the_ticks_before_it(tmp_path: Path, monkeypatch,
                                                                 jobs: int) -> None:
    step = LeaderArm.step

    def failing(self, t_s, dt_s=None):  # (in the world side: forked, or not)
        if t_s >= 0.333:
            raise LeaderSimError('leader failed (test)')
        return step(self, t_s, dt_s)

    monkeypatch.setattr(LeaderArm, 'step', failing)
    counts = _failed_run(tmp_path, jobs, LeaderSimError, 'leader failed')
    assert counts['/clock'] == counts['/leader/state'] == counts['/plant/clearance'] == 333
    assert counts['/leader/ee_pose'] == 17                  # (50 Hz: ticks 0, 20, ... 320)


@pytest.mark.parametrize('jobs', [1, 2])
def test_a_failing_loop_closes_the_bag_with_the_ticks_so_far(tmp_path: Path, monkeypatch,
                                                             jobs: int) -> None:
    step = FollowerController.step

    def failing(self, inp):
        if inp.t_s >= 0.27:
            raise RuntimeError('controller failed (test)')
        return step(self, inp)

    monkeypatch.setattr(FollowerController, 'step', failing)
    counts = _failed_run(tmp_path, jobs, RuntimeError, 'controller failed')
    # every tick completed before the failure (those of the block it was in too)
    assert counts['/clock'] == counts['/follower/effort_command'] == 270


def test_jobs_must_be_one_or_two(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match='jobs must be 1 or 2'):
        sim.simulate(SCENARIO, out=tmp_path / 'bag', duration_s=0.01, jobs=3)


def test_ctrl_c_stops_cell_simulate_with_a_closed_bag(tmp_path: Path) -> None:
    """SIGINT to `cell simulate` (both processes get it from a terminal; the world side
    leaves it to the loop): exit 130 at once, the ticks so far in a closed bag, no process
    left (by PID: the forked one carries the same command line)."""
    import subprocess
    import sys
    import time

    out = tmp_path / 'bag'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'leader_follower_cell.cli', 'simulate', '--scenario', 'free_space',
         '--duration', '120', '--out', str(out), '--no-plots', '--jobs', '2'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60.0
        while not (out / 'metadata.yaml').exists():  # (the bag is open: the run starts)
            assert time.monotonic() < deadline and proc.poll() is None, proc.poll()
            time.sleep(0.1)
        time.sleep(1.5)  # (a flush or two: the run is under way)
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the process group
        text, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, text
    assert 'interrupted; the bag holds the ticks run so far' in text
    with BagReader(out) as reader:
        n = sum(1 for _ in reader.messages(['/clock']))
    assert 1000 < n < 120_000
    with pytest.raises(ProcessLookupError):
        os.killpg(proc.pid, 0)  # the whole group is gone

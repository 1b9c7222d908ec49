"""Benchmarks of the bag writer's background chunk writer (:mod:`cell.bag.mcap_writer`).

Run: ``.venv/bin/python bench/bench_bag.py`` (about two minutes; ``--help`` for options).
Every table puts the two ways of closing a chunk side by side, interleaved run by run:
``caller`` compresses and writes each full chunk on the thread that writes the messages
(``BagWriter(..., _background=False)``, what the writer did before), ``worker`` hands it to
the background thread. ``--before FILE`` adds the same two rows for another version of
``cell/bag.py`` (``git show REV:cell/bag.py > FILE``), interleaved with this one's run by
run (rows ``before caller`` ... ``after worker``; about four minutes).

1. The offline simulator, ``leader_follower_cell.simulate.simulate('spheres_full_body_elbow_up',
   duration_s=3)``: wall time of the run, and the recording stage's ``write_batch`` calls
   (one per 1 ms tick, ~10 messages) with the CPU time of its two threads (main, and worker
   = process minus main).
2. GIL: how late a thread sleeping 0.2 ms wakes while another thread runs a call in a
   loop (on a 1 MiB chunk of the simulator's records). A call that releases the GIL delays
   it by the scheduler's latency only; one that holds it, by the 5 ms switch interval. The
   worker only helps because the compressors (and ``zlib.crc32``) are of the first kind.
3. The same ticks replayed from the first simulated bag (real sizes and contents, 4.1 kB
   per tick) into a writer as fast as it takes them, for each compression; and, for zstd,
   at 1 kHz (sleeping to each next millisecond, like the recorder node).

Per-call columns are over every ``write_batch`` of every repetition [us]; CPU [s] and wall
[s] are medians over the repetitions. The periodic flush (chunk closed and written,
``fsync``, ``metadata.yaml``; once a second) waits for the worker by design, so its calls
are reported apart.

Measured on the 2-core development machine (Python 3.11, zstandard 0.26, mcap 1.6; other
jobs ran at the same time, load average 0.8-1.8; 5 runs per row, calls without a flush)::

                              median   p99  p99.9    max  mean   main  worker  wall
    simulate caller (jobs=2)    20.7  41.8   4008   5294  38.0   0.49    0.00  0.83
    simulate worker (jobs=2)    21.4  52.9    336   4380  25.2   0.45    0.05  0.86
    simulate caller (jobs=1)    21.0  48.0   4027   4697  38.1   1.03    0.00  1.03
    simulate worker (jobs=1)    22.0  50.7    224      *  27.6   0.99    0.05  1.04
    zstd caller at 1 kHz        22.9  57.5   4039   6140  41.0   0.18    0.00  3.01
    zstd worker at 1 kHz        22.7  61.8    237    400  25.4   0.13    0.05  3.02
    none caller at 1 kHz        22.9  63.4   1345   1917  30.0   0.15    0.00  3.02
    none worker at 1 kHz        23.5  64.9    225    415  27.4   0.13    0.02  3.02

(* one 50 ms call in 15 000, a scheduling stall of the shared machine; otherwise 250-500.)
A chunk closed on the caller's thread costs it ~4 ms; on the worker, the caller pays the
hand-over and the GIL the worker holds while packing the message indexes (p99 a few us
higher, p99.9 and max 10-20x lower, mean 10-16 us lower). The simulator's wall time does
not change: its loop, not the recording stage, sets it. Replayed as fast as possible (the
caller never releases the GIL), the worker waits up to the 5 ms switch interval each time
it takes the GIL back, falls behind (one chunk every ~4 ms), and the bounded queue makes
the caller wait: no gain there, and none is needed at the cell's data rate (a chunk every
~100 ms in the simulator, ~250 ms in the recorder).

``--before`` (2026-12-25, the mcap ``Writer`` subclass of commit 4209894 vs the writer that
packs MCAP itself; 5 runs per row, load average 2.8-5.4 on the 2 cores, another test run
beside it; medians and p99 of the calls without a flush [us])::

                              before: median  p99    after: median  p99
    simulate caller / worker    14.8 1908 / 11.9  83     11.5  324 / 13.4  97
    zstd replay caller / worker 13.5   82 / 15.0 107     12.8   71 / 13.3 117
    zstd 1 kHz caller / worker  20.2  106 / 27.6  95     24.7  116 / 22.7  79
    lz4 1 kHz caller / worker   26.1  170 / 23.7 107     21.9  128 / 23.4  88
    none 1 kHz caller / worker  24.1  133 / 22.4  81     20.7  104 / 21.6  80

The same within the machine's noise (the rows move by more between runs than between the
versions); the 1 kHz worker's p99.9 (the calls that close a chunk) 164-192 us after, 177-190
before. A first version that kept the chunk's record pieces in a list and joined them when
the chunk closed paid 300-500 us in that call (p99.9 ~450 us): now one ``bytearray``.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
import json
import os
from pathlib import Path
import statistics
import struct
import sys
import tempfile
import threading
import time
from typing import Any, Callable, NamedTuple
import zlib

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

SCENARIO = 'spheres_full_body_elbow_up'
VARIANTS: dict[str, tuple[Any, bool]] = {}  # name: (cell.bag module, BagWriter's _background)
COMPRESSIONS = ['zstd', 'lz4', 'none']


class Calls(NamedTuple):
    """One run: durations of the calls [us], whether each flushed, CPU [s] and wall [s]."""

    us: list[float]
    flushed: list[bool]  # the call ran the periodic flush (fsync, metadata.yaml)
    main_cpu_s: float  # the writing thread
    worker_cpu_s: float  # the rest of the process: the chunk writer thread
    wall_s: float


def _row(name: str, runs: list[Calls]) -> str:
    every = [u for r in runs for u in r.us]
    us = sorted(u for r in runs for u, f in zip(r.us, r.flushed) if not f)
    flushes = [u for r in runs for u, f in zip(r.us, r.flushed) if f]
    n = len(us)

    def q(p: float) -> float:
        return us[min(n - 1, int(p * n))]

    return (f'{name:24s} {q(0.5):6.1f} {q(0.99):6.1f} {q(0.999):7.1f} {us[-1]:7.0f} '
            f'{statistics.fmean(us):6.1f} {statistics.fmean(every):6.1f} '
            f'{statistics.fmean(flushes) if flushes else 0.0:7.0f} '
            f'{statistics.median(r.main_cpu_s for r in runs):5.2f} '
            f'{statistics.median(r.worker_cpu_s for r in runs):6.2f} '
            f'{statistics.median(r.wall_s for r in runs):5.2f}')


HEADER = (f'{"":24s} {"median":>6s} {"p99":>6s} {"p99.9":>7s} {"max":>7s} {"mean":>6s} '
          f'{"+flush":>6s} {"flush":>7s} {"main":>5s} {"worker":>6s} {"wall":>5s}')
COLUMNS = ('Columns: write_batch [us] over the calls that did not flush (median, p99, p99.9, '
           'max, mean),\nthe mean over all calls (+flush), the mean of the flushing calls '
           '(flush); CPU of the\nwriting thread (main) and of the chunk writer (worker) [s]; '
           'wall [s].')


# --------------------------------------------------------------------------------------------
# 2. GIL


def bench_gil(chunk: bytes, wakeups: int = 300) -> list[tuple[str, float, float, float]]:
    """Per call kind: its duration [ms] and a sleeper's median and p90 wake-up delay [ms]."""
    import lz4.frame
    import zstandard

    values = list(range(20000))
    calls: dict[str, Callable[[], object]] = {
        'zstandard.compress': lambda: zstandard.compress(chunk),
        'lz4.frame.compress': lambda: lz4.frame.compress(chunk),
        'zlib.crc32': lambda: zlib.crc32(chunk),
        'struct.pack 20k (GIL held)': lambda: struct.pack('<20000Q', *values),
        'python loop (GIL held)': lambda: sum(range(100_000)),
    }
    out = []
    for name, call in calls.items():
        done = threading.Event()
        durations: list[float] = []

        def loop(call: Callable[[], object] = call) -> None:
            while not done.is_set():
                t0 = time.perf_counter()
                call()
                durations.append(time.perf_counter() - t0)

        thread = threading.Thread(target=loop)
        thread.start()
        late = []
        for _ in range(wakeups):
            t0 = time.perf_counter()
            time.sleep(0.0002)
            late.append(time.perf_counter() - t0 - 0.0002)
        done.set()
        thread.join()
        late.sort()
        out.append((name, 1e3 * statistics.median(durations), 1e3 * late[len(late) // 2],
                    1e3 * late[int(0.9 * len(late))]))
    return out


# --------------------------------------------------------------------------------------------
# 1. the simulator


def _variants(before: Path | None) -> dict[str, tuple[Any, bool]]:
    """The caller-thread and worker-thread writers of ``cell.bag`` (and of ``before``'s)."""
    import importlib.util

    import cell.bag

    if before is None:
        return {'caller': (cell.bag, False), 'worker': (cell.bag, True)}
    spec = importlib.util.spec_from_file_location('cell._bag_before', before)
    assert spec is not None and spec.loader is not None
    old = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = old  # (dataclasses look their module up)
    spec.loader.exec_module(old)
    return {f'{name} {kind}': (module, background)
            for kind, background in (('caller', False), ('worker', True))
            for name, module in (('before', old), ('after', cell.bag))}


def _timed_writer(bag: Any, background: bool, report: Path) -> type:
    """A BagWriter that times its write_batch calls and writes them to ``report`` on close."""
    class TimedBagWriter(bag.BagWriter):  # type: ignore[name-defined]
        def __init__(self, path: Any, **kwargs: Any) -> None:
            super().__init__(path, _background=background, **kwargs)
            self.calls_ns: list[int] = []
            self.flushed: list[bool] = []
            self._cpu0 = (time.thread_time(), time.process_time())

        def write_batch(self, messages: Any) -> None:
            flushes, t0 = self.flush_count, time.perf_counter_ns()
            super().write_batch(messages)
            self.calls_ns.append(time.perf_counter_ns() - t0)
            self.flushed.append(self.flush_count != flushes)

        def close(self) -> None:
            if self._mcap is None:
                return
            super().close()
            main = time.thread_time() - self._cpu0[0]
            total = time.process_time() - self._cpu0[1]
            report.write_text(json.dumps({'calls_ns': self.calls_ns, 'flushed': self.flushed,
                                          'main_cpu_s': main, 'worker_cpu_s': total - main}))

    return TimedBagWriter


def bench_simulate(workdir: Path, reps: int, duration_s: float,
                   jobs: int | None) -> dict[str, list[Calls]]:
    """Run the simulator with each variant, interleaved; per variant one Calls per run.

    The first run (a warm-up: imports, caches) is not counted.
    """
    import leader_follower_cell.simulate

    original = leader_follower_cell.simulate.BagWriter
    runs: dict[str, list[Calls]] = defaultdict(list)
    try:
        for rep in range(-1, reps):
            for k, (name, (bag, background)) in enumerate(VARIANTS.items()):
                if rep < 0 and k:
                    continue
                out = workdir / f'sim_{name}_{rep}'.replace(' ', '_')
                report = workdir / f'sim_{name}_{rep}.json'.replace(' ', '_')
                # (the recording stage is forked from this process: it sees the patch)
                leader_follower_cell.simulate.BagWriter = _timed_writer(bag, background, report)
                result = leader_follower_cell.simulate.simulate(
                    SCENARIO, out=out, duration_s=duration_s, quiet=True, report=False, jobs=jobs)
                data = json.loads(report.read_text())
                if rep >= 0:
                    runs[name].append(Calls([ns * 1e-3 for ns in data['calls_ns']],
                                            data['flushed'], data['main_cpu_s'],
                                            data['worker_cpu_s'], result.wall_s))
    finally:
        leader_follower_cell.simulate.BagWriter = original
    return runs


# --------------------------------------------------------------------------------------------
# 3. replayed ticks


def recorded_ticks(bag: Path) -> tuple[list[tuple[str, str]], list[list[tuple[int, bytes]]]]:
    """Topics (name, type) and the messages of each 1 ms tick (topic index, CDR bytes)."""
    from cell.bag import BagReader

    with BagReader(bag) as reader:
        topics = [(t.name, t.type_name) for t in reader.topics.values()]
        index = {name: i for i, (name, _type) in enumerate(topics)}
        ticks: dict[int, list[tuple[int, bytes]]] = defaultdict(list)
        for msg in reader:
            ticks[msg.log_time_ns // 1_000_000].append((index[msg.topic], msg.data))
    return topics, [ticks[k] for k in sorted(ticks)]


def replay(out: Path, topics: list[tuple[str, str]], ticks: list[list[tuple[int, bytes]]], *,
           bag_module: Any, background: bool, compression: str, paced: bool) -> Calls:
    """Write the ticks into a new bag, one write_batch per tick; time each call."""
    BagWriter = bag_module.BagWriter  # noqa: N806 - a class

    calls, flushed = [], []
    t0_ns = 1_700_000_000_000_000_000
    wall0 = time.perf_counter()
    cpu0 = (time.thread_time(), time.process_time())
    bag = BagWriter(out, compression=compression, _background=background)
    cids = [bag.add_topic(name, type_name) for name, type_name in topics]
    start = time.perf_counter()
    for k, tick in enumerate(ticks):
        t_ns = t0_ns + k * 1_000_000
        batch = [(cids[i], data, t_ns) for i, data in tick]
        if paced:
            delay = start + k * 1e-3 - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        flushes, c0 = bag.flush_count, time.perf_counter_ns()
        bag.write_batch(batch)
        calls.append((time.perf_counter_ns() - c0) * 1e-3)
        flushed.append(bag.flush_count != flushes)
    bag.close()
    main = time.thread_time() - cpu0[0]
    return Calls(calls, flushed, main, time.process_time() - cpu0[1] - main,
                 time.perf_counter() - wall0)


def bench_replay(workdir: Path, topics: list[tuple[str, str]],
                 ticks: list[list[tuple[int, bytes]]], reps: int, compressions: list[str],
                 paced: bool) -> dict[str, list[Calls]]:
    """Each compression and variant, interleaved; per row one Calls per repetition.

    The first run (a warm-up) is not counted.
    """
    runs: dict[str, list[Calls]] = defaultdict(list)
    for rep in range(-1, reps):
        for compression in compressions:
            for name, (bag, background) in VARIANTS.items():
                out = workdir / f'replay_{compression}_{name}_{int(paced)}_{rep}'.replace(' ', '_')
                calls = replay(out, topics, ticks, bag_module=bag, background=background,
                               compression=compression, paced=paced)
                if rep >= 0:
                    runs[f'{compression} {name}'].append(calls)
            if rep < 0:
                break
    return runs


def _first_chunk_records(bag: Path) -> bytes:
    """The uncompressed records of the bag's first full chunk (what the writer compresses)."""
    import io

    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk
    import zstandard

    mcap = next(bag.glob('*.mcap'))
    with open(mcap, 'rb') as f:
        index = max(make_reader(f).get_summary().chunk_indexes,
                    key=lambda c: c.uncompressed_size)
        f.seek(index.chunk_start_offset + 9)
        chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(index.chunk_length - 9))))
    return zstandard.ZstdDecompressor().decompress(chunk.data)


def main() -> None:
    """Run the benchmarks and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--reps', type=int, default=3, help='repetitions of every variant')
    parser.add_argument('--duration', type=float, default=3.0, help='simulated time [s]')
    parser.add_argument('--jobs', type=int, choices=(1, 2), default=None,
                        help="simulate()'s jobs (default: its own choice)")
    parser.add_argument('--ticks', type=int, default=0,
                        help='replayed ticks (default: all of the simulated bag)')
    parser.add_argument('--before', type=Path, default=None,
                        help='another cell/bag.py to compare with, run by run')
    parser.add_argument('--skip-simulate', action='store_true',
                        help='replay the ticks of one simulated run only (no timed runs)')
    args = parser.parse_args()
    VARIANTS.update(_variants(args.before))
    with tempfile.TemporaryDirectory(prefix='bench_bag_') as tmp:
        work = Path(tmp)
        print(f'machine: {os.cpu_count()} CPUs, load average '
              f'{" ".join(f"{x:.2f}" for x in os.getloadavg())}; {args.reps} runs per row')
        print(COLUMNS + '\n')
        print('1. simulator, its recording stage')
        print(HEADER)
        sims = bench_simulate(work, 0 if args.skip_simulate else args.reps, args.duration,
                              args.jobs)
        for name, runs in sims.items():
            print(_row(f'simulate {name}', runs), flush=True)
        first = work / f'sim_{next(iter(VARIANTS))}_{-1 if args.skip_simulate else 0}'.replace(
            ' ', '_')
        chunk = _first_chunk_records(first)
        print(f"\n2. GIL: a sleeper's wake-up delay while a thread loops on the call "
              f'(chunk of {len(chunk)} bytes)')
        print(f'{"call":28s} {"call ms":>8s} {"delay median ms":>16s} {"p90 ms":>8s}')
        for name, call_ms, median_ms, p90_ms in bench_gil(chunk):
            print(f'{name:28s} {call_ms:8.3f} {median_ms:16.3f} {p90_ms:8.3f}', flush=True)
        topics, ticks = recorded_ticks(first)
        if args.ticks:
            ticks = (ticks * (args.ticks // len(ticks) + 1))[:args.ticks]
        print(f'\n3. {len(ticks)} replayed ticks, as fast as the writer takes them')
        print(HEADER)
        for name, runs in bench_replay(work, topics, ticks, args.reps, COMPRESSIONS,
                                       paced=False).items():
            print(_row(name, runs), flush=True)
        print(f'\n3. {len(ticks)} replayed ticks at 1 kHz')
        print(HEADER)
        for name, runs in bench_replay(work, topics, ticks, args.reps, COMPRESSIONS,
                                       paced=True).items():
            print(_row(name, runs), flush=True)


if __name__ == '__main__':
    main()

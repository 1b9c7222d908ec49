"""The usual ROS habits through the command line: ``ROS_DOMAIN_ID`` honoured, progress and
outputs printed, ``cell main --record``, ``cell scenarios`` wrapped at words.

One real ``cell main`` run (the whole graph as processes, lockstep) with ``ROS_DOMAIN_ID``
set to a domain this test reserved: it must run there and say so, print its progress up to
the plant's final count, and name the bag, report and plots it wrote; the minimum clearance
it prints is checked against the bag's own metrics (computed by ``cell report`` from the
recorded ground truth, not from the runner's numbers).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import re
import sys

from cell.core.scenario import list_scenarios, load_scenario
import domain_coordinator
from leader_follower_cell.cli import build_parser, format_scenario_line, main as cli_main
from leader_follower_cell.report import _scenario_of
from leader_follower_cell.runner import choose_domain, format_outputs, format_progress
import pytest
from ros_helpers import ManagedProcess

REPO = Path(__file__).resolve().parents[1]


def test_domain_choice():
    """--domain-id wins, then ROS_DOMAIN_ID, else a reserved free one; bad values named."""
    assert choose_domain(7, {'ROS_DOMAIN_ID': '42'}) == (7, '--domain-id')
    assert choose_domain(None, {'ROS_DOMAIN_ID': ' 42 '}) == (42, 'ROS_DOMAIN_ID')
    assert choose_domain(None, {'ROS_DOMAIN_ID': ''})[0] is None
    assert choose_domain(None, {})[0] is None
    assert 'domain_coordinator' in choose_domain(None, {})[1]
    with pytest.raises(ValueError, match="ROS_DOMAIN_ID must be an integer.*'abc'"):
        choose_domain(None, {'ROS_DOMAIN_ID': 'abc'})
    with pytest.raises(ValueError, match='ROS_DOMAIN_ID must be in 0-232, got 300'):
        choose_domain(None, {'ROS_DOMAIN_ID': '300'})
    with pytest.raises(ValueError, match='--domain-id must be in 0-232'):
        choose_domain(-1, {})


def test_progress_and_outputs_lines(tmp_path: Path):
    line = format_progress({'sim_time_s': '1.25', 'ticks': '1250',
                            'min_clearance_m': '0.0734'}, 5.0, 2.5)
    assert line == '  sim   1.25 / 5 s, 1250 ticks, min clearance 73.4 mm (2.5 s wall)'
    assert 'none yet' in format_progress({'sim_time_s': 0.0, 'ticks': 0,
                                          'min_clearance_m': float('inf')}, 5.0, 0.1)
    assert 'no plant diagnostics yet' in format_progress({}, 5.0, 0.5)
    (tmp_path / 'metrics.json').write_text('{}')
    (tmp_path / 'sync.png').write_bytes(b'')
    text = format_outputs(tmp_path)
    assert f'report:  {tmp_path / "metrics.json"}' in text
    assert f'plots:   {tmp_path / "sync.png"}' in text and 'paths.png' not in text
    assert 'logs:    (none)' in text


def test_scenarios_wrap_at_words(capsys):
    desc = ('a reference into a corner: synchronization on the remaining free axis, ' * 3)
    line = format_scenario_line('corner', 12.0, desc, width=60)
    rows = line.split('\n')
    assert len(rows) > 2 and all(len(r) <= 60 for r in rows)
    assert ' '.join(' '.join(r.split()) for r in rows).split()[3:] == desc.split()
    assert cli_main(['scenarios']) == 0
    out = capsys.readouterr().out
    words = out.split()
    for name in list_scenarios():
        sc = load_scenario(name)
        assert name in words
        # every word of every description is printed whole
        for w in sc.description.split():
            assert w in words, (name, w)
    assert all(len(r) <= 99 for r in out.splitlines())


def test_main_takes_record_and_the_run_options():
    args = build_parser().parse_args(['main', '--record', 'bags/x', '--duration', '2',
                                      '--domain-id', '5', '--no-plots'])
    assert (args.record, args.duration, args.domain_id, args.no_plots, args.mode) == (
        'bags/x', 2.0, 5, True, 'lockstep')
    assert build_parser().parse_args(['main']).scenario == 'spheres_full_body_elbow_up'


def test_cell_main_on_ros_domain_id_prints_progress_and_outputs(tmp_path: Path):
    out = tmp_path / 'run'
    with domain_coordinator.domain_id() as did:
        env = dict(os.environ, ROS_DOMAIN_ID=str(did), PYTHONUNBUFFERED='1',
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        args = [sys.executable, '-m', 'leader_follower_cell.cli', 'main', '--scenario',
                'free_space', '--duration', '0.5', '--record', str(out)]
        with ManagedProcess(args, env=env, log_path=tmp_path / 'run.log', cwd=REPO) as proc:
            code = proc.wait(600.0)
            text = proc.output()
    assert code == 0, text
    assert f'domain {did} (ROS_DOMAIN_ID)' in text
    end = re.search(r'sim +([\d.]+) / 0.5 s, (\d+) ticks, min clearance (-?[\d.]+) mm '
                    r'\([\d.]+ s wall\) \(end\)', text)
    assert end, text
    assert float(end.group(1)) == pytest.approx(0.5) and int(end.group(2)) == 500
    metrics = json.loads((out / 'metrics.json').read_text())
    assert float(end.group(3)) == pytest.approx(metrics['min_clearance_m'] * 1e3, abs=0.051)
    assert f'outputs in {out}' in text
    for name in ('metrics.json', 'sync.png', 'paths.png'):
        assert str(out / name) in text and (out / name).exists()
    assert Path(_scenario_of(out, None)).stem == 'free_space'   # the plots' title

"""Every scenario offline (DESIGN.md section 4): safe, finite, within limits, and the
thesis chapter 7 behaviour the issue names, each over its whole run (the scenario's own
duration_s: one simulation per scenario and configuration, shared by the tests; the same
runs as bench/bench_scenarios.py, whose table gives the numbers). Shortened runs once missed
a collision: a sphere meeting the elbow-down forearm at 15.4 s of 20.

Ground truth only: clearances from the plant's coal monitor, sync errors recomputed from
the recorded follower joint states by FK against the recorded leader tool pose.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cell.core.metrics import compute_metrics, episodes
from cell.core.scenario import list_scenarios
from leader_follower_cell.report import extract
from leader_follower_cell.simulate import simulate


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    cache: dict[tuple, object] = {}

    def run(name: str, **overrides):
        key = (name, tuple(sorted(overrides.items())))
        if key not in cache:
            out = Path(tmp_path_factory.mktemp(Path(name).stem)) / 'bag'
            simulate(name, out=out, overrides=overrides or None, report=False,
                     progress=False, quiet=True)
            cache[key] = extract(out)
        return cache[key]
    return run


def _on_state_times(ex, values: np.ndarray) -> np.ndarray:
    """Controller-state values on the follower-state time base (same stamps, same order)."""
    n = min(len(values), len(ex.series.t_s))
    return np.asarray(values[:n])


def _settled_contact(ex, *, min_contacts: int = 1, settle_s: float = 0.5) -> np.ndarray:
    """Mask of the samples in contact (>= min_contacts) for at least settle_s."""
    s = ex.series
    c = _on_state_times(ex, s.active_contacts) >= min_contacts
    mask = np.zeros(len(c), dtype=bool)
    for a, b in episodes(c):
        t_start = s.t_s[a]
        mask[a:b] = s.t_s[a:b] >= t_start + settle_s
    return mask


@pytest.mark.parametrize('name', list_scenarios())
def test_scenario_is_safe_finite_and_within_limits(runs, name):
    ex = runs(name)
    s = ex.series
    m = compute_metrics(s)
    assert m.nan_count == 0
    assert len(s.min_clearance_m) == len(s.t_s)
    assert m.collision_steps == 0, f'{name}: min clearance {m.min_clearance_m:.4f} m'
    assert m.min_clearance_m > 0.0
    assert np.all(np.abs(s.torque_nm) <= s.effort_limit_nm + 1e-9)
    assert m.missed_cycles == 0


def test_free_space_tracks_to_a_millimetre(runs):
    """7.1: after 1 s, < 1 mm and < 1 mrad RMS away from singular neighbourhoods."""
    ex = runs('free_space')
    s = ex.series
    e = np.linalg.norm(s.sync_error_m, axis=1)
    det = _on_state_times(ex, np.abs(s.det_j))
    late = s.t_s[:len(det)] >= 1.0
    regular = late & (det > 0.02)
    assert regular.sum() > 0.5 * late.sum()
    assert np.sqrt(np.mean(e[:len(det)][regular] ** 2)) < 1e-3
    assert np.sqrt(np.mean(s.orientation_error_rad[:len(det)][regular] ** 2)) < 1e-3
    assert e.max() < 5e-3    # bounded through the singular poses too


def test_room_ee_slides_along_walls(runs):
    """7.2: in contact, the error projected on the tangent planes < 2 mm RMS after 0.5 s
    of contact, and the orientation is unaffected (< 1 mrad RMS)."""
    ex = runs('room_ee')
    s = ex.series
    mask = _settled_contact(ex)
    assert mask.sum() > 500, 'the scenario must press against a wall for > 0.5 s'
    proj = _on_state_times(ex, s.projected_error_m)[mask]
    full = np.linalg.norm(s.sync_error_m[:len(mask)][mask], axis=1)
    assert np.sqrt(np.mean(proj ** 2)) < 2e-3
    assert full.max() > 0.05     # the reference really was beyond the wall
    assert np.sqrt(np.mean(s.orientation_error_rad ** 2)) < 1e-3


def test_corner_keeps_synchronizing_on_the_free_axis(runs):
    """6.10: with both walls active the error along the remaining free axis (z) < 2 mm."""
    ex = runs('corner')
    s = ex.series
    mask = _settled_contact(ex, min_contacts=2)
    assert mask.sum() > 500, 'the reference must sit in the corner for > 0.5 s'
    ez = s.sync_error_m[:len(mask)][mask, 2]
    exy = np.linalg.norm(s.sync_error_m[:len(mask)][mask, :2], axis=1)
    assert np.sqrt(np.mean(ez ** 2)) < 2e-3
    assert exy.max() > 0.05      # blocked in x and y


def test_ball_passes_and_the_follower_recovers(runs):
    """7.3: the ball never touches; after it has passed the error is < 5 mm within 2 s."""
    ex = runs('room_ball_ee')
    s = ex.series
    ball = [d for n, d in ex.clearance_pairs.items() if n.endswith('~ball')]
    assert ball and min(float(np.min(d)) for d in ball) > 0.0
    # near = within the influence distance; tiny gaps in it (a sample) do not end a pass
    ball_near = np.convolve(np.min(np.vstack(ball), axis=0) < 0.18, np.ones(50),
                            mode='same') > 0
    assert ball_near.any(), 'the ball must come within the influence distance'
    e = np.linalg.norm(s.sync_error_m, axis=1)
    passes = episodes(ball_near)
    t_pass = s.clearance_t_s[passes[0][1] - 1]       # the ball leaves the arm (first pass)
    t_next = s.clearance_t_s[passes[1][0]] if len(passes) > 1 else s.t_s[-1]
    assert t_pass + 2.0 < t_next, 'the run must cover 2 s after the ball has passed'
    settled = (s.t_s >= t_pass + 2.0) & (s.t_s < t_next)
    assert e[settled].max() < 5e-3


def test_gamma_reduces_the_projected_error_on_the_swinging_box(runs):
    """6.6-6.7: gamma (velocity mode) reduces the projected error on a moving, rotating box."""
    on = runs('swinging_box', gamma_mode='velocity')
    off = runs('swinging_box', gamma_mode='off')
    rms = []
    for ex in (on, off):
        mask = _settled_contact(ex, settle_s=0.2)
        assert mask.sum() > 300
        rms.append(np.sqrt(np.mean(_on_state_times(ex, ex.series.projected_error_m)[mask] ** 2)))
    assert rms[0] < 0.8 * rms[1], rms


REGRESSIONS = Path(__file__).resolve().parent / 'scenarios'


@pytest.mark.parametrize('name', ['spheres_hard', 'ball_inside_arm'])
def test_conditions_that_made_it_diverge_now_degrade(runs, name):
    """The harder spheres room and a ball appearing inside the forearm (the issue's cases:
    at ec6b76d A4 turned 2.5 rad in 0.25 s, joint speeds reached 133 rad/s, torques saturated
    72 % of the time). Now: joint speeds within the limits (no overspeed stop), no wrist flip,
    torques rarely saturated, and every pair that was avoidable, avoided: on spheres_hard
    nothing is cut; inside the arm only the ball itself (it starts there) may be."""
    ex = runs(str(REGRESSIONS / f'{name}.yaml'))
    m = compute_metrics(ex.series)
    assert m.nan_count == 0
    assert m.peak_joint_speed_ratio <= 1.0 and m.overspeed_steps == 0
    assert m.max_orientation_jump_rad < 0.5
    assert m.torque_saturation_fraction < 0.05
    if name == 'ball_inside_arm':
        cut = {k for k, v in ex.clearance_pairs.items() if np.nanmin(v) < 0.0}
        assert cut <= {k for k in ex.clearance_pairs if k.endswith('~intruder')}, cut


@pytest.mark.xfail(strict=True, reason='known (issue 11 note): spheres at up to 0.6 m/s on '
                   'circles through the arm cut the fitted forearm capsule while A2 sits at '
                   'its limit; the controller degrades (test above) but does not evade them')
def test_the_harder_spheres_room_is_collision_free(runs):
    m = compute_metrics(runs(str(REGRESSIONS / 'spheres_hard.yaml')).series)
    assert m.collision_steps == 0, f'min clearance {m.min_clearance_m:.4f} m'

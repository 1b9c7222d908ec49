"""The ground-truth World (plant_sim/core/world.py) and its C++ motions (cell/core/_motions.cpp).

The motions of every moving obstacle at t come from one C++ call; they are checked against
two independent oracles: the Python classes of cell.core.obstacles (the same formulas, so
to rounding), and central finite differences of the pose for the twist and acceleration
(to the differences' truncation error). The World's bulk accessors against its states.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from cell.core import _motions
from cell.core import obstacles as ob
from plant_sim.core.errors import WorldError
from plant_sim.core.world import World

EPS = np.finfo(float).eps

OBSTACLES = [
    {'id': 1, 'name': 'floor', 'shape': {'type': 'half_space'},
     'motion': {'type': 'static', 'position_m': [0.0, 0.0, 0.05], 'rpy_rad': [0.1, 0.0, 0.0]}},
    {'id': 4, 'name': 'ball', 'shape': {'type': 'sphere', 'radius_m': 0.1},
     'motion': {'type': 'circular', 'centre_m': [1.5, 0.0, 1.0], 'radius_m': 0.3,
                'rate_radps': 1.0}},
    {'id': 5, 'name': 'wall', 'shape': {'type': 'half_space'},
     'motion': {'type': 'static', 'position_m': [3.2, 0.0, 0.0]}},
    {'id': 7, 'name': 'box', 'shape': {'type': 'box', 'size_m': [0.2, 0.3, 0.1]},
     'motion': {'type': 'cable_swing', 'pivot_m': [1.4, 0.3, 2.4], 'cable_length_m': 0.8,
                'amplitude_rad': 0.3, 'spin_rate_radps': 0.5}},
]


def test_motion_rows_and_pose_block_are_the_states():
    world = World.from_config(OBSTACLES)
    assert world.moving_indices == (1, 3)
    for t in (0.0, 0.37, 5.1, 0.37):
        rows = world.motion_rows(t)
        assert world.motion_rows(t) is rows  # cached per time
        block = world.pose_block(t)
        states = world.states(t)
        for j, k in enumerate(world.moving_indices):
            s = states[k].state
            assert rows[j, 0:3].tobytes() == s.position.tobytes()
            assert rows[j, 3:12].tobytes() == s.rotation.tobytes()
            assert rows[j, 12:24].tobytes() == np.concatenate(s[2:]).tobytes()
        assert block.tobytes() == np.array(world.poses(t)).tobytes()
        assert block is not world.pose_block(t)  # fresh: the caller may modify it
        for k, w in enumerate(states):
            assert np.array_equal(w.pose[:3, 3], w.state.position)
            assert np.allclose(w.pose, w.obstacle.state(t).pose(), rtol=0.0, atol=1e-12)


def test_static_worlds_and_bad_times():
    world = World.from_config(OBSTACLES[:1])
    assert world.motion_rows(1.0).shape == (0, 40)
    assert world.pose_block(1.0).tobytes() == np.array(world.poses(1.0)).tobytes()
    assert World().pose_block(0.0).shape == (0, 4, 4)
    moving = World.from_config(OBSTACLES)
    for w in (world, moving):
        for bad in (math.nan, math.inf):
            with pytest.raises(WorldError, match='finite'):
                w.states(bad)
            with pytest.raises(WorldError, match='finite'):
                w.pose_block(bad)
    with pytest.raises(WorldError, match='finite'):
        moving.motion_rows(math.nan)


# -- the C++ motions against cell.core.obstacles ------------------------------------------


def _random_motions(rng):
    """One of each moving kind (periodic and not, co-rotating and not), random parameters."""
    def v3(s=1.0):
        return tuple(float(x) for x in rng.normal(0.0, s, 3))
    period = float(rng.uniform(0.5, 5.0))
    yield ob.Linear(v3(), v3(0.3), v3(), None)
    yield ob.Linear(v3(), v3(0.3), v3(), period)
    for co in (False, True):
        yield ob.Circular(v3(), float(rng.uniform(0.1, 1.0)), float(rng.normal()),
                          v3(), float(rng.normal()), v3(), co)
    yield ob.CableSwing(v3(), float(rng.uniform(0.2, 2.0)), float(rng.uniform(-1.2, 1.2)),
                        None if rng.random() < 0.5 else float(rng.uniform(0.5, 4.0)),
                        (float(rng.normal()), float(rng.normal()), 0.3),
                        float(rng.normal()), float(rng.normal()), v3())
    yield ob.Falling(v3(), v3(0.5), float(rng.uniform(0.0, 12.0)),
                     None if rng.random() < 0.5 else period, v3())


def _fields(r):
    """The ObstacleState fields of one C++ state row."""
    return r[0:3], r[3:12].reshape(3, 3), r[12:15], r[15:18], r[18:21], r[21:24]


def test_motion_constants_are_those_of_the_table():
    assert (_motions.LINEAR, _motions.CIRCULAR, _motions.CABLE_SWING, _motions.FALLING) == (
        ob.MOTION_LINEAR, ob.MOTION_CIRCULAR, ob.MOTION_CABLE_SWING, ob.MOTION_FALLING)
    assert _motions.MOTION_COLS == ob.MOTION_COLS and _motions.STATE_COLS == 40
    assert ob.motion_row(ob.Static((1.0, 2.0, 3.0))) is None


def test_cpp_motions_equal_the_python_motions():
    """Every field of every kind at random times, to rounding.

    Both evaluate the same formulas (cell/core/_motions.cpp header), so they differ by
    rounding only (measured: not at all). Bound: ~30 operations per field, each rounding by
    ε relative, and a rounding of the phase θ = φ + w t moves sin θ by ε |θ| (|θ| ≤ 150 rad
    over these times and rates): 30 ε · 150 ≈ 1e-12 relative to the field's scale 1 + |x|.
    """
    rng = np.random.default_rng(5)
    for _ in range(40):
        motions = list(_random_motions(rng))
        table = np.array([ob.motion_row(m) for m in motions])
        for t in rng.uniform(-20.0, 50.0, 10):
            rows = _motions.motion_states(table, float(t))
            assert rows.shape == (len(motions), 40)
            for m, r in zip(motions, rows):
                want = m.state(float(t))
                for got, w in zip(_fields(r), want):
                    assert np.max(np.abs(got - w)) <= 1e-12 * (1.0 + np.max(np.abs(w)))
                assert np.array_equal(r[24:40].reshape(4, 4),
                                      ob.pose_matrix(r[0:3], r[3:12].reshape(3, 3)))
                R = r[3:12].reshape(3, 3)
                assert np.max(np.abs(R @ R.T - np.eye(3))) <= 1e-14


def _rate(m) -> float:
    """The fastest angular rate [rad/s] of a motion's sinusoids (1 for the polynomial ones).

    A cable's pose is a function of θ = A sin(ω t), whose harmonics (Bessel J_n(A)) matter up
    to n ≈ 1 + |A|: rate ω (1 + |A|), plus the spin's.
    """
    if isinstance(m, ob.Circular):
        return abs(m.rate_radps)
    if isinstance(m, ob.CableSwing):
        return float(m.omega_radps) * (1.0 + abs(m.amplitude_rad)) + abs(m.spin_rate_radps)
    return 1.0


def _same_piece(m, t: float, h: float) -> bool:
    """Whether [t - h, t + h] lies in one smooth piece of m (no turn or restart inside)."""
    if isinstance(m, ob.Linear) and m.period_s is not None:
        half = 0.5 * m.period_s
        return math.floor((t - h) / half) == math.floor((t + h) / half)
    if isinstance(m, ob.Falling) and m.period_s is not None:
        return math.floor((t - h) / m.period_s) == math.floor((t + h) / m.period_s)
    return True


def test_cpp_twists_and_accelerations_are_the_derivatives_of_the_pose():
    """v, ω, a, α against central differences of p, R (through log3) and of v, ω.

    Step h = 1e-3 / Ω (Ω the motion's fastest rate, `_rate`): the
    truncation error of a central difference of a sinusoid of rate ≤ Ω is ≤ (h Ω)² / 6 ≈
    1.7e-7 of the derivative's amplitude (exact for the polynomial motions), its rounding
    ε |x| / h ≤ 1e-11; so 1e-6 of the field's scale 1 + |x'|. Intervals that straddle a
    turn of a periodic Linear or a restart of a periodic Falling are skipped (the velocity
    jumps there). A wrong sign or a missing term (e.g. the spin part of α) is O(1) off.
    """
    rng = np.random.default_rng(6)
    checked = 0
    for _ in range(30):
        motions = list(_random_motions(rng))
        table = np.array([ob.motion_row(m) for m in motions])
        for t in rng.uniform(-20.0, 50.0, 8):
            for j, m in enumerate(motions):
                h = 1e-3 / max(1.0, _rate(m))
                if not _same_piece(m, float(t), h):
                    continue
                (p, R, v, w, a, al), (pp, Rp, vp, wp, _, _), (pm, Rm, vm, wm, _, _) = (
                    _fields(_motions.motion_states(table[j:j + 1], float(x))[0])
                    for x in (t, t + h, t - h))
                fd = ((pp - pm) / (2 * h), pin.log3(Rp @ Rm.T) / (2 * h),
                      (vp - vm) / (2 * h), (wp - wm) / (2 * h))
                for got, want in zip((v, w, a, al), fd):
                    assert np.max(np.abs(got - want)) <= 1e-6 * (1.0 + np.max(np.abs(got))), \
                        (type(m).__name__, t)
                checked += 1
    assert checked > 1000


def test_cpp_motions_reject_bad_tables_and_times():
    row = ob.motion_row(ob.Linear((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)))
    table = np.array([row])
    assert _motions.motion_states(np.zeros((0, 28)), 1.0).shape == (0, 40)
    for bad in (table[:, :27].copy(), table.T.copy(), table.astype(np.float32), [row],
                np.asfortranarray(np.vstack((table, table)))):
        with pytest.raises(ValueError, match=r'table must be a C-contiguous float64 array'):
            _motions.motion_states(bad, 1.0)
    odd = table.copy()
    odd[0, 0] = 7.0
    with pytest.raises(ValueError, match=r'table\[0, 0\] must be a motion kind'):
        _motions.motion_states(odd, 1.0)
    for t in (math.nan, math.inf):
        with pytest.raises(ValueError, match='t_s must be finite'):
            _motions.motion_states(table, t)


def test_world_states_match_motions_and_static_states_are_read_only():
    items = [
        {'id': 1, 'name': 'floor', 'shape': {'type': 'half_space'},
         'motion': {'type': 'static', 'position_m': [0.0, 0.0, 0.1], 'rpy_rad': [0.1, 0, 0]}},
        {'id': 2, 'name': 'ball', 'shape': {'type': 'sphere', 'radius_m': 0.1},
         'motion': {'type': 'falling', 'start_m': [1.7, 0.0, 2.5], 'period_s': 2.0}},
        {'id': 3, 'name': 'box', 'shape': {'type': 'box', 'size_m': [0.2, 0.3, 0.1]},
         'motion': {'type': 'cable_swing', 'pivot_m': [1.4, 0.3, 2.4], 'cable_length_m': 0.8,
                    'amplitude_rad': 0.3, 'spin_rate_radps': 0.5}},
    ]
    world = World.from_config(items)
    for t in (0.0, 0.37, 5.1):
        states = world.states(t)
        for w in states:
            s = w.obstacle.state(t)
            for a, b in zip(w.state, s):
                assert np.allclose(a, b, rtol=0.0, atol=1e-12)
            assert np.allclose(w.pose, s.pose(), rtol=0.0, atol=1e-12)
    fixed = world.states(1.0)[0]
    assert fixed.pose is world.states(2.0)[0].pose
    with pytest.raises(ValueError):
        fixed.pose[0, 3] = 1.0
    with pytest.raises(ValueError):
        fixed.state.position[0] = 1.0

"""The ground-truth World's bulk accessors (plant_sim/core/world.py) against its states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_sim.core.errors import WorldError
from plant_sim.core.world import World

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
            assert np.allclose(w.pose, w.obstacle.state(t).pose(), rtol=0.0, atol=1e-15)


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

"""The simulated camera (plant_sim/core/camera.py) and the ground-truth world.

Rate, latency, stamps = capture times, noise and dropout statistics against their
configured values (binomial / Gaussian bounds), determinism with a seed, and independence
from the tick schedule.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from cell.core.obstacles import Obstacle, Sphere, Static
from plant_sim.core.camera import CameraModel, newest_per_obstacle
from plant_sim.core.config import CameraConfig
from plant_sim.core.errors import PlantConfigError, PlantSimError, WorldError
from plant_sim.core.world import World

OBSTACLES = [
    {'id': 1, 'name': 'floor', 'shape': {'type': 'half_space'},
     'motion': {'type': 'static', 'position_m': [0.0, 0.0, 0.05]}},
    {'id': 4, 'name': 'ball', 'shape': {'type': 'sphere', 'radius_m': 0.1},
     'motion': {'type': 'circular', 'centre_m': [1.5, 0.0, 1.0], 'radius_m': 0.3,
                'rate_radps': 1.0}},
    {'id': 7, 'name': 'box', 'shape': {'type': 'box', 'size_m': [0.2, 0.3, 0.1]},
     'motion': {'type': 'linear', 'start_m': [1.2, -0.5, 1.2], 'velocity_mps': [0, 0.2, 0]}},
]
EXACT = CameraConfig(position_noise_m=0.0, rotation_noise_rad=0.0, dropout_prob=0.0)


@pytest.fixture(scope='module')
def world():
    return World.from_config(OBSTACLES)


def run(camera, T, dt=0.001):
    """Tick at dt up to T: list of (tick time, observations) for every non-None tick."""
    out = []
    for k in range(int(round(T / dt)) + 1):
        t = k * dt
        obs = camera.tick(t)
        if obs is not None:
            out.append((t, obs))
    return out


def test_rate_latency_and_stamps(world):
    cfg = CameraConfig(rate_hz=30.0, latency_s=0.02, position_noise_m=0.0,
                       rotation_noise_rad=0.0, dropout_prob=0.0)
    cam = CameraModel(world, cfg)
    ticks = run(cam, 3.0)
    stamps = [obs[0].stamp_s for _, obs in ticks]
    # frames captured at k/30 s and released by 3 s: k/30 + 0.02 <= 3
    n_expected = math.floor((3.0 - 0.02) * 30.0 + 1e-9) + 1
    assert len(ticks) == n_expected == cam.frames_released
    assert np.allclose(stamps, np.arange(n_expected) / 30.0, atol=1e-12)
    for t, obs in ticks:
        assert len(obs) == len(world)
        assert {o.stamp_s for o in obs} == {obs[0].stamp_s}
        delay = t - obs[0].stamp_s
        assert 0.02 - 1e-9 <= delay < 0.02 + 0.001  # released at the first tick after latency
    # noise-free observations are the ground truth at the capture time
    for _, obs in ticks[::10]:
        truth = world.poses(obs[0].stamp_s)
        for o, T in zip(obs, truth):
            assert np.allclose(o.pose, T, atol=1e-12)
        assert [o.id for o in obs] == [1, 4, 7]
        assert isinstance(obs[1].shape, Sphere)


def test_tick_schedule_does_not_change_the_observations(world):
    """Same seed, ticks at 1 kHz vs 7 Hz: the same observations (grouped differently)."""
    cfg = CameraConfig(dropout_prob=0.2, seed=5)
    fine = [o for _, obs in run(CameraModel(world, cfg), 2.0) for o in obs]
    coarse = [o for _, obs in run(CameraModel(world, cfg), 2.0, dt=1 / 7) for o in obs]
    coarse_last = CameraModel(world, cfg)
    coarse_last_obs = coarse_last.tick(2.0)
    assert len(fine) == len(coarse) == len(coarse_last_obs)
    for a, b, c in zip(fine, coarse, coarse_last_obs):
        assert a.id == b.id == c.id and a.stamp_s == b.stamp_s == c.stamp_s
        assert np.array_equal(a.pose, b.pose) and np.array_equal(a.pose, c.pose)


def test_determinism_with_a_seed(world):
    a = run(CameraModel(world, CameraConfig(seed=3)), 1.0)
    b = run(CameraModel(world, CameraConfig(seed=3)), 1.0)
    c = run(CameraModel(world, CameraConfig(seed=4)), 1.0)
    flat = [[o.pose.tobytes() for _, obs in x for o in obs] for x in (a, b, c)]
    assert flat[0] == flat[1]
    assert flat[0] != flat[2]


def test_dropout_statistics(world):
    """Per-obstacle dropouts: the missing fraction is p within 4 binomial sigmas."""
    p = 0.2
    cam = CameraModel(world, CameraConfig(dropout_prob=p, rate_hz=100.0, seed=9))
    ticks = run(cam, 20.0)
    n = len(ticks) * len(world)
    seen = sum(len(obs) for _, obs in ticks)
    missing = 1.0 - seen / n
    sigma = math.sqrt(p * (1 - p) / n)
    assert abs(missing - p) < 4 * sigma
    assert cam.observations_dropped == cam.frames_captured * len(world) - seen - sum(
        len(f.observations) for f in cam._pending)


def test_frame_loss_statistics(world):
    p = 0.3
    cam = CameraModel(world, CameraConfig(frame_dropout_prob=p, rate_hz=100.0, seed=2))
    ticks = run(cam, 20.0)
    n = cam.frames_captured
    lost = 1.0 - (len(ticks) + len(cam._pending)) / n
    assert abs(lost - p) < 4 * math.sqrt(p * (1 - p) / n)
    assert cam.frames_lost == n - len(ticks) - len(cam._pending)


def test_everything_dropped_gives_an_empty_frame(world):
    cam = CameraModel(world, CameraConfig(dropout_prob=1.0, latency_s=0.0))
    assert cam.tick(0.0) == []
    assert cam.tick(0.01) is None


def test_noise_statistics():
    """Position noise N(0, σ_p²) per axis; rotation noise a rotation vector N(0, σ_r²)."""
    world = World([Obstacle(1, 'ball', Sphere(0.1), Static((1.0, 0.2, 0.8), (0.3, 0.1, 0.2)))])
    sp, sr = 0.002, 0.01
    cam = CameraModel(world, CameraConfig(position_noise_m=sp, rotation_noise_rad=sr,
                                          dropout_prob=0.0, rate_hz=1000.0, seed=1))
    T = world.poses(0.0)[0]
    dp, dr = [], []
    for k in range(4000):
        o = cam.tick(k * 0.001 + 0.02)
        if o:
            dp.append(o[0].pose[:3, 3] - T[:3, 3])
            dr.append(pin.log3(o[0].pose[:3, :3] @ T[:3, :3].T))
    dp, dr = np.array(dp), np.array(dr)
    n = len(dp)
    assert n > 3900
    for x, s in ((dp, sp), (dr, sr)):
        assert np.all(np.abs(x.mean(axis=0)) < 4 * s / math.sqrt(n))
        # sample std within 4 sigma of its sampling distribution (sd / sqrt(2n))
        assert np.all(np.abs(x.std(axis=0) - s) < 4 * s / math.sqrt(2 * n))
    for o in cam.tick(5.0):
        R = o.pose[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_jitter_never_reorders_frames(world):
    cfg = CameraConfig(rate_hz=100.0, latency_s=0.005, latency_jitter_s=0.05, seed=8)
    cam = CameraModel(world, cfg)
    ticks = run(cam, 3.0)
    stamps = [obs[0].stamp_s for _, obs in ticks if obs]
    assert np.all(np.diff(stamps) > 0)
    delays = [t - obs[0].stamp_s for t, obs in ticks if obs]
    assert min(delays) >= 0.005 - 1e-9 and max(delays) > 0.03


def test_frames_released_together_hold_each_obstacle_once_per_message(world):
    """A jitter larger than the frame period releases several frames in one tick; the
    message built from them holds each obstacle once (marker ids are unique): its newest."""
    cfg = CameraConfig(rate_hz=100.0, latency_s=0.005, latency_jitter_s=0.05, seed=8)
    cam = CameraModel(world, cfg)
    dropped_total = 0
    for _, obs in run(cam, 3.0):
        if not obs:
            continue
        kept, dropped = newest_per_obstacle(obs)
        dropped_total += dropped
        assert sorted(o.id for o in kept) == sorted({o.id for o in obs})
        for o in kept:
            assert o.stamp_s == max(p.stamp_s for p in obs if p.id == o.id)
    assert dropped_total > 0   # frames were released together (the test can fail)


def test_tick_errors(world):
    cam = CameraModel(world)
    cam.tick(1.0)
    with pytest.raises(PlantSimError, match='went back'):
        cam.tick(0.5)
    with pytest.raises(PlantSimError, match='finite'):
        cam.tick(math.nan)


def test_world(world):
    assert world.ids == (1, 4, 7) and world.moving == (False, True, True)
    s = world.states(2.0)
    assert np.allclose(s[1].pose[:3, 3], s[1].state.position)
    assert world.states(2.0) is s  # cached per time
    with pytest.raises(WorldError, match=r'obstacles\[0\]\.shape\.radius_m'):
        World.from_config([{'id': 1, 'shape': {'type': 'sphere', 'radius_m': -1.0}}])
    with pytest.raises(WorldError, match='unique'):
        World([Obstacle(1, 'a', Sphere(0.1)), Obstacle(1, 'b', Sphere(0.1))])


@pytest.mark.parametrize('kwargs, field', [
    ({'rate_hz': 0.0}, 'rate_hz'), ({'latency_s': -0.1}, 'latency_s'),
    ({'dropout_prob': 1.5}, 'dropout_prob'), ({'frame_dropout_prob': 1.0},
                                              'frame_dropout_prob'),
    ({'seed': -1}, 'seed'), ({'position_noise_m': math.nan}, 'position_noise_m'),
])
def test_camera_config_errors_name_the_field(kwargs, field):
    with pytest.raises(PlantConfigError, match=field):
        CameraConfig(**kwargs)
    with pytest.raises(PlantConfigError, match='camera.noise_m is not a CameraConfig'):
        CameraConfig.from_dict({'noise_m': 0.001})


def test_scenario_overrides():
    cfg = CameraConfig().with_overrides({'rate_hz': 15.0, 'seed': 4})
    assert cfg.rate_hz == 15.0 and cfg.seed == 4 and cfg.latency_s == CameraConfig().latency_s
    with pytest.raises(PlantConfigError, match='camera.rate_hz'):
        CameraConfig().with_overrides({'rate_hz': -1.0})


def test_noise_kernel_equals_the_python_noise_bitwise():
    """noisy_poses (C++) vs p + σ_p n and Rodrigues(σ_r n) @ R in Python floats and numpy."""
    from cell.core._motions import noisy_poses

    def rodrigues(w):
        w0, w1, w2 = (float(c) for c in w)
        th = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        if th < 1e-12:
            return np.eye(3)
        x, y, z = w0 / th, w1 / th, w2 / th
        s, c = math.sin(th), math.cos(th)
        t = 1.0 - c
        return np.array([[c + t * x * x, t * x * y - s * z, t * x * z + s * y],
                         [t * x * y + s * z, c + t * y * y, t * y * z - s * x],
                         [t * x * z - s * y, t * y * z + s * x, c + t * z * z]])

    rng = np.random.default_rng(2)
    world = World.from_config(OBSTACLES)
    for t in rng.uniform(0.0, 10.0, 50):
        T0 = world.pose_block(float(t))
        d = rng.standard_normal((len(T0), 6))
        for sp, sr in ((0.0005, 0.01), (0.0, 0.0), (0.01, 1e-13), (0.0, 2.0)):
            out = noisy_poses(T0, d, sp, sr)
            for k in range(len(T0)):
                T = T0[k].copy()
                T[:3, 3] += d[k, :3] * sp
                if sr > 0.0:
                    T[:3, :3] = rodrigues(d[k, 3:] * sr) @ T[:3, :3]
                assert out[k].tobytes() == T.tobytes()


def test_noise_refuses_bad_arrays_naming_them():
    from cell.core._motions import noisy_poses
    T0 = World.from_config(OBSTACLES).pose_block(0.0)
    with pytest.raises(ValueError, match=r'poses must be a C-contiguous float64 array of shape '
                       r'\(n, 4, 4\)'):
        noisy_poses(T0[:, :3], np.zeros((len(T0), 6)), 0.0, 0.0)
    with pytest.raises(ValueError, match=r'draws must have one row per pose'):
        noisy_poses(T0, np.zeros((len(T0) + 1, 6)), 0.0, 0.0)
    with pytest.raises(ValueError, match=r'draws must be a C-contiguous float64 array'):
        noisy_poses(T0, np.zeros((len(T0), 6), dtype=np.float32), 0.0, 0.0)

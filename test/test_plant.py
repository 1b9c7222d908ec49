"""The follower plant (plant_sim/core/plant.py) and its config (plant_sim/core/config.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cell.core.cell_config import load_cell_config
from cell.core.robot import load_robot
from plant_sim.core.config import CameraConfig, PlantConfig
from plant_sim.core.errors import PlantConfigError, PlantSimError
from plant_sim.core.plant import FollowerPlant, MODE_BRAKE, MODE_COMMAND, MODE_HOLD, MODE_STOP

ROOT = Path(__file__).resolve().parents[1]
Q0 = np.array([0.1, -1.2, 1.6, 0.2, 0.7, -0.3])


@pytest.fixture()
def robot():
    return load_robot(load_cell_config().follower)


def test_gravity_compensation_holds_still(robot):
    """τ = g(q) (Pinocchio RNEA at zero velocity) at rest: no motion (friction is zero)."""
    plant = FollowerPlant(robot, q0=Q0)
    g = robot.gravity(Q0)
    for _ in range(500):
        s = plant.step(g)
    assert np.abs(s.q - Q0).max() < 1e-9
    assert s.mode == MODE_COMMAND and s.step == 500
    assert s.t_s == pytest.approx(0.5, abs=1e-12)


def test_zero_torque_falls(robot):
    plant = FollowerPlant(robot, q0=Q0)
    for _ in range(200):
        s = plant.step(np.zeros(6))
    assert np.abs(s.q - Q0).max() > 1e-2


def test_saturation_is_counted(robot):
    plant = FollowerPlant(robot, q0=Q0)
    g = robot.gravity(Q0)
    tau = g.copy()
    tau[1] = 3.0 * robot.limits.effort[1]
    for _ in range(10):
        s = plant.step(tau)
    for _ in range(30):
        plant.step(g)
    assert s.saturated[1] and s.effort_nm[1] == robot.limits.effort[1]
    assert plant.saturated_steps == 10
    assert plant.saturated_joint_steps.tolist() == [0, 10, 0, 0, 0, 0]
    assert plant.saturation_fraction == pytest.approx(10 / 40)


def test_stale_command_holds_then_brakes(robot):
    cfg = PlantConfig(brake_after_s=0.1)
    plant = FollowerPlant(robot, cfg, q0=Q0, v0=np.full(6, 0.3))
    g = robot.gravity(Q0)
    modes = [plant.step(None).mode for _ in range(100)]
    assert set(modes) == {MODE_HOLD}
    assert np.abs(plant.state.v).max() < 0.3  # the hold damps
    s = plant.step(None)
    assert s.mode == MODE_BRAKE and np.all(s.v == 0.0) and plant.braked
    q_braked = s.q
    for _ in range(50):
        s = plant.step(np.zeros(6), command_age_s=1.0)  # stale: still braked
    assert np.array_equal(s.q, q_braked)
    s = plant.step(g)  # fresh: brakes open (no latch), the command is applied
    assert s.mode == MODE_COMMAND and not plant.braked
    assert plant.hold_steps == 100 and plant.brake_steps == 51


def test_hold_keeps_the_arm_near_where_it_was(robot):
    """Gravity compensation + damping: a moving arm comes to rest within a few cm."""
    plant = FollowerPlant(robot, PlantConfig(brake_after_s=10.0), q0=Q0, v0=np.full(6, 0.2))
    for _ in range(1000):
        s = plant.step(None)
    assert np.abs(s.v).max() < 1e-2
    assert np.abs(s.q - Q0).max() < 0.1


def test_latched_brake_needs_release(robot):
    plant = FollowerPlant(robot, PlantConfig(brake_after_s=0.0, brake_latch=True), q0=Q0)
    g = robot.gravity(Q0)
    assert plant.step(None).mode == MODE_BRAKE
    assert plant.step(g).mode == MODE_BRAKE
    plant.release_brake()
    assert plant.step(g).mode == MODE_COMMAND


@pytest.mark.parametrize('bad', [np.array([math.nan, 0, 0, 0, 0, 0]), np.zeros(5),
                                 np.full(6, math.inf), 'torque'])
def test_invalid_commands_are_rejected(robot, bad):
    plant = FollowerPlant(robot, q0=Q0)
    s = plant.step(bad)
    assert s.mode == MODE_HOLD and plant.rejected_commands == 1
    assert np.all(np.isfinite(s.q))


def test_old_command_is_not_applied(robot):
    plant = FollowerPlant(robot, q0=Q0)
    s = plant.step(np.full(6, 50.0), command_age_s=0.06)
    assert s.mode == MODE_HOLD
    assert plant.step(np.full(6, 50.0), command_age_s=0.04).mode == MODE_COMMAND


def test_deterministic(robot):
    rng = np.random.default_rng(0)
    taus = robot.gravity(Q0) + rng.normal(0, 20, (400, 6))
    runs = []
    for _ in range(2):
        plant = FollowerPlant(load_robot(load_cell_config().follower), q0=Q0)
        for tau in taus:
            s = plant.step(tau)
        runs.append(s.q.tobytes() + s.v.tobytes())
    assert runs[0] == runs[1]


def test_overspeed_is_counted(robot):
    plant = FollowerPlant(robot, q0=Q0, v0=np.array([0, 0, 0, 0, 0, 12.0]))
    plant.step(robot.gravity(Q0))
    assert plant.overspeed_steps == 1


def _drive_a1(plant, robot, steps):
    """Gravity compensation on A2-A6, a huge torque on A1 (saturated at 1844 N m)."""
    states = []
    for _ in range(steps):
        tau = robot.gravity(plant.state.q)
        tau[0] = 1e5
        states.append(plant.step(tau))
    return states


def test_overspeed_stop_ramps_to_rest_then_brakes(robot):
    """A1 driven by a huge torque: the first joint past 1.1 x its speed limit (the whipped
    wrist may be first) trips the stop; from then on no speed grows, each joint's speed
    falls at its deceleration (|v| - a t, closed form) and it travels v²/2a to rest, then
    the brakes hold the arm; the commands are ignored until release_brake()."""
    cfg = PlantConfig()
    plant = FollowerPlant(robot, cfg, q0=Q0)
    vmax = robot.limits.velocity
    trip = cfg.overspeed_tolerance * vmax
    states = _drive_a1(plant, robot, 1200)
    speeds = np.array([np.abs(s.v) for s in states])
    past = speeds > trip
    k_trip = int(np.flatnonzero(past.any(axis=1))[0])  # the first state past a trip speed
    j = int(np.flatnonzero(past[k_trip])[0])
    assert k_trip > 10  # (a ramp up, not a jump in one step)
    ev = plant.overspeed
    assert ev is not None and ev.joint == j and ev.joint_name == robot.JOINT_NAMES[j]
    assert ev.speed_radps == states[k_trip].v[j] and ev.threshold_radps == pytest.approx(trip[j])
    assert ev.t_s == pytest.approx(states[k_trip].t_s)
    assert ev.joint_name in ev.message() and f'{ev.speed_radps:+.3f}' in ev.message()
    assert all(s.mode == MODE_COMMAND for s in states[:k_trip + 1])
    v0, q0 = states[k_trip].v, states[k_trip].q
    a = np.array(cfg.overspeed_decel_radps2)
    n_ramp = int(math.ceil(np.max(np.abs(v0) / (a * cfg.dt_s))))  # steps until all rest
    assert k_trip + n_ramp + 50 < len(states)
    for i, s in enumerate(states[k_trip + 1:k_trip + 1 + n_ramp], start=1):
        assert s.mode == MODE_STOP
        expected = np.maximum(np.abs(v0) - a * i * cfg.dt_s, 0.0)
        assert np.abs(s.v) == pytest.approx(expected, abs=1e-9)
    assert (speeds[k_trip + 1:] <= speeds[k_trip]).all()  # no joint speeds up
    rest = states[k_trip + n_ramp]
    assert np.all(rest.v == 0.0)
    assert rest.q - q0 == pytest.approx(v0 * np.abs(v0) / (2 * a), abs=1e-9)
    for s in states[k_trip + n_ramp + 1:]:
        assert s.mode == MODE_BRAKE and np.array_equal(s.q, rest.q) and not s.v.any()
    # counted: the states beyond the URDF limit (not the trip), from the speeds published
    assert plant.overspeed_steps == int(np.count_nonzero((speeds > vmax).any(axis=1)))
    assert plant.stop_steps == n_ramp and plant.stopping
    # the stop is latched: commands stay ignored until release_brake()
    assert _drive_a1(plant, robot, 5)[-1].mode == MODE_BRAKE
    plant.release_brake()
    assert not plant.stopping and plant.step(robot.gravity(plant.state.q)).mode == MODE_COMMAND


def test_overspeed_stop_halts_at_a_position_limit(robot):
    """A joint whose stopping distance passes its limit stops on the limit."""
    q0 = Q0.copy()
    q0[4] = robot.limits.upper[4] - 0.05  # A5 0.05 rad below its limit
    v0 = np.zeros(6)
    v0[4] = 1.2 * robot.limits.velocity[4]  # past the trip, towards the limit
    plant = FollowerPlant(robot, q0=q0, v0=v0)
    plant.step(robot.gravity(q0))
    assert plant.overspeed is not None and plant.overspeed.joint == 4
    for _ in range(400):
        s = plant.step(robot.gravity(q0))
    assert s.mode == MODE_BRAKE
    assert s.q[4] == robot.limits.upper[4]


def test_overspeed_stop_can_be_switched_off(robot):
    plant = FollowerPlant(robot, PlantConfig(overspeed_stop=False), q0=Q0)
    states = _drive_a1(plant, robot, 300)
    assert plant.overspeed is None and {s.mode for s in states} == {MODE_COMMAND}
    assert max(abs(s.v[0]) for s in states) > 1.5 * robot.limits.velocity[0]


def test_initial_q_from_config_and_errors(robot):
    plant = FollowerPlant(robot, PlantConfig(initial_q_rad=tuple(Q0)))
    assert np.array_equal(plant.state.q, Q0)
    with pytest.raises(PlantSimError, match='q0'):
        FollowerPlant(robot)
    with pytest.raises(PlantSimError, match='stable step'):
        FollowerPlant(robot, PlantConfig(dt_s=0.005), q0=Q0)


def test_params_file_matches_the_defaults():
    assert PlantConfig.from_params_file(ROOT / 'config' / 'plant_sim.yaml') == PlantConfig()
    assert CameraConfig.from_params_file(ROOT / 'config' / 'obstacle_camera.yaml') == \
        CameraConfig()


def test_params_file_shared_section(tmp_path):
    p = tmp_path / 'p.yaml'
    p.write_text('/**:\n  ros__parameters:\n    use_sim_time: true\n    dt_s: 0.002\n'
                 'plant_sim:\n  ros__parameters:\n    mode: realtime\n')
    cfg = PlantConfig.from_params_file(p)
    assert cfg.dt_s == 0.002 and cfg.mode == 'realtime'
    p.write_text('plant_sim:\n  ros__parameters:\n    dt: 0.002\n')
    with pytest.raises(PlantConfigError, match='dt is not a PlantConfig field'):
        PlantConfig.from_params_file(p)
    with pytest.raises(PlantConfigError, match='cannot read'):
        PlantConfig.from_params_file(tmp_path / 'missing.yaml')


@pytest.mark.parametrize('kwargs, field', [
    ({'dt_s': 0.0}, 'dt_s'), ({'mode': 'fast'}, 'mode'),
    ({'command_timeout_s': -1.0}, 'command_timeout_s'),
    ({'initial_q_rad': (1.0, 2.0)}, 'initial_q_rad'), ({'brake_latch': 1}, 'brake_latch'),
    ({'viscous_nm_s_per_rad': (1.0,) * 5}, 'viscous_nm_s_per_rad'),
    ({'coulomb_nm': (-1.0,) * 6}, 'coulomb_nm'), ({'integrator': 'euler'}, 'integrator'),
    ({'clearance_decimation': 0}, 'clearance_decimation'),
    ({'limit_stop_omega_radps': -5.0}, 'limit_stop_omega_radps'),
    ({'overspeed_stop': 'yes'}, 'overspeed_stop'),
    ({'overspeed_tolerance': 0.9}, 'overspeed_tolerance'),
    ({'overspeed_decel_radps2': (1.0,) * 5}, 'overspeed_decel_radps2'),
    ({'overspeed_decel_radps2': (1.0, 1.0, 1.0, 1.0, 1.0, 0.0)}, 'overspeed_decel_radps2'),
])
def test_plant_config_errors_name_the_field(kwargs, field):
    with pytest.raises(PlantConfigError, match=field):
        PlantConfig(**kwargs)
    with pytest.raises(PlantConfigError, match=f'plant.{field}'):
        PlantConfig.from_dict(kwargs)

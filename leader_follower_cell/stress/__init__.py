"""`cell stress`: a seeded stress suite of generated scenarios nobody tuned for.

Each seed is one scenario drawn by `generate_scenario(seed)` from a numpy Generator seeded
with the seed: a leader path over the shared workspace (every path type of
`leader_sim.core.paths` but teleop), the follower on either elbow branch, the leader on
either of its own, one to four obstacles (sphere, box, cylinder, capsule = a union of a
cylinder and two spheres, composite = a box-sphere union or a sphere-box intersection),
static or moving (linear back and forth, circular, cable swing; not `falling`, which
passes 0.6 m/s after 61 ms) at surface speeds up to MAX_OBSTACLE_SPEED_MPS, aimed at where
the follower's arm will be along the path, a subset of the room's walls, a camera with
latency up to MAX_LATENCY_S, dropouts up to MAX_DROPOUT and position noise up to
MAX_NOISE_M, full-body avoidance of obstacles, of the leader arm and of itself.
Each seed runs the offline closed loop (`leader_follower_cell.simulate.simulate`, the machinery of
`cell simulate`, on the scenario's YAML) and is judged from its metrics. The seeds run through a
standard `concurrent.futures.Executor`: a `ProcessPoolExecutor` here (`--jobs`), or, for a
sweep that outgrows one machine, the executor of a Dask cluster
(`distributed.Client(address).get_executor()`, `--dask ADDRESS`): no scheduler of ours.

Avoidability (decided before the run, from the scenario and the robots' real shapes, the
KR 16-2 collision meshes, by `classify`; the rule is printed with every sweep). A seed is
avoidable when each of its obstacles and the leader arm is:

- slow enough: its largest surface speed over the run (|v| + |w| r, r the distance from
  its frame origin to the far side of its bounding sphere, sampled every
  `AvoidabilityRules.sample_dt_s`) is at most `speed_fraction` (0.5) of the speed the
  follower's tool can reach from its joint speed limits at its initial configuration (the
  smallest over the three axes of the box-limited minimum-norm joint speed: 1.2-2 m/s for
  the KR16 at the cell's poses, so the bound is 0.6-1 m/s; the fraction leaves room for the
  accelerations, torques and braking distance that the joint speed limits ignore); for the
  leader arm the speed is its path's tool speed;
- not started against the robot: at t = 0 it is at least `start_margin_m` (100 mm) from
  the follower's meshes at the initial configuration;
- never on the part of the robot that cannot move away: it stays at least
  `column_margin_m` (50 mm) from the follower's fixed column (base_link and link_1 swept
  about A1: a vertical cylinder around A1);
- not reached into by the leader: the leader's meshes, at the inverse kinematics of its
  path (the leader tracks its path to millimetres), stay at least `leader_margin_m` (50 mm)
  from it (the room's half-spaces are exempt: the leader may reach across the follower's
  front limit by design);

and the follower's reference (the leader's path with the cell's offset) is within its reach
(`_reference_check`): its IK on the follower's elbow branch is a continuous joint path at up
to `reference_speed_fraction` (0.9) of the joint speed limits, `reference_limit_margin_rad`
(0.05 rad) inside the joint limits. A follower whose reference leaves its reach is held at
its joint limits, where it has lost the joints an escape needs (stress seeds 33 and 44: the
elbow-down IK of the path jumps A1 by ~3 rad within a sample).

Unavoidable seeds still run and are reported: for them the goal is no divergence. The rule
looks at each obstacle alone: an arm squeezed between an obstacle and a wall, or an obstacle
the camera keeps losing, still counts as avoidable (the sweep is there to find such cases).

Judgement (`judge`): an avoidable seed fails on any mesh collision (collision episodes >
0); every seed, avoidable or not, fails on divergence: peak joint speed ratio (joint speed /
limit) above `DivergenceRules.max_speed_ratio` (1.2), a jump of the orientation error above
`max_orientation_jump_rad` (0.5 rad) within 0.1 s (the controller's own angular velocity
error saturates at 4 rad/s, so a larger jump is a flip, not tracking), or a NaN; a seed whose
run raises fails too. The exit code is 1 when any seed fails. Each failing seed is printed
with the one command that reruns it (`cell stress --seed K --duration D`; add
`--write-scenario FILE` to get the scenario for `cell simulate --scenario FILE`).

Metrics are read by name with getattr (`CONSUMED`): a name the Metrics of this checkout do
not have prints as n/a and is not judged (the NaN check uses the ones present).

The modules, one concept each: `generator` (the scenarios), `avoidability` (`classify`) on
`geometry` (the arms' collision meshes in coal), `judgement` (`judge`), `sweep` (one seed end to
end, the executors), `table` (what is printed and written), `command` (`cell stress`) and
`rules` (the rules and the results they decide). This package re-exports their public names.
"""

from leader_follower_cell.stress.avoidability import classify, obstacle_speed_mps
from leader_follower_cell.stress.command import seeds_of, stress_cmd
from leader_follower_cell.stress.generator import (generate_scenario, LEADER_BOX_M, load_spec,
                                                   MAX_DROPOUT, MAX_LATENCY_S,
                                                   MAX_LEADER_SPEED_MPS, MAX_NOISE_M,
                                                   MAX_OBSTACLE_SPEED_MPS, MOTION_KINDS,
                                                   MOTION_WEIGHTS, OBSTACLE_BOX_M, PATH_KINDS,
                                                   PATH_WEIGHTS, ROOM, scenario_summary,
                                                   scenario_yaml, SHAPE_KINDS, write_scenario)
from leader_follower_cell.stress.geometry import cell_geometry
from leader_follower_cell.stress.judgement import (CONSUMED, consumed_metrics, judge, NAN_CHECKED,
                                                   TIMING_METRICS)
from leader_follower_cell.stress.rules import (Avoidability, AvoidabilityRules, DivergenceRules,
                                               ObstacleCheck, StressError, Verdict)
from leader_follower_cell.stress.sweep import (exit_code, open_executor, run_seed, run_stress,
                                               SeedResult, SeedTask)
from leader_follower_cell.stress.table import (DISTRIBUTION, distribution, format_distribution,
                                               format_failures, format_table, rerun_command,
                                               result_row, write_outputs)

__all__ = [
    'Avoidability', 'AvoidabilityRules', 'cell_geometry', 'classify', 'CONSUMED',
    'consumed_metrics', 'DISTRIBUTION', 'distribution', 'DivergenceRules', 'exit_code',
    'format_distribution', 'format_failures', 'format_table', 'generate_scenario', 'judge',
    'LEADER_BOX_M', 'load_spec', 'MAX_DROPOUT', 'MAX_LATENCY_S', 'MAX_LEADER_SPEED_MPS',
    'MAX_NOISE_M', 'MAX_OBSTACLE_SPEED_MPS', 'MOTION_KINDS', 'MOTION_WEIGHTS', 'NAN_CHECKED',
    'OBSTACLE_BOX_M', 'obstacle_speed_mps', 'ObstacleCheck', 'open_executor', 'PATH_KINDS',
    'PATH_WEIGHTS', 'rerun_command', 'result_row', 'ROOM', 'run_seed', 'run_stress',
    'scenario_summary', 'scenario_yaml', 'SeedResult', 'seeds_of', 'SeedTask', 'SHAPE_KINDS',
    'stress_cmd', 'StressError', 'TIMING_METRICS', 'Verdict', 'write_outputs',
    'write_scenario',
]

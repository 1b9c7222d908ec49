# Leader replay (leader_replay node): the leader topics of a recorded bag, on the bag's
# timing. ROS 2 params file, keyed /** (the node it is given to, in any namespace):
#   ros2 run leader_follower_cell leader_replay --ros-args --params-file config/leader_replay.yaml \
#     -p bag:=<share>/bags/leader_figure_eight
# (<share>: `ros2 pkg prefix leader_follower_cell`/share/leader_follower_cell, or the source
# tree; bags/README.md lists the committed bags). Defaults and validation live in
# cell/replay.py (ReplayConfig); every setting is read at start-up.
/**:
  ros__parameters:
    # bag: ''                    # rosbag2 directory, .mcap or .db3 (required)
    rate: 1.0                    # playback speed factor
    loop: false
    start_offset_s: 0.0          # skip this much of the bag's beginning [s]
    # topics: [/leader/joint_states]   # default: every topic of the bag
    # remap: ['/leader/joint_states:=/leader2/joint_states']
    clock: false                 # publish /clock from the bag's time
    clock_rate_hz: 0.0           # 0 = one /clock before each message
    wait_for_subscribers: 0      # wait until each publisher has this many subscribers
    wait_timeout_s: 10.0
    startup_delay_s: 0.0
    qos_depth: 1000
    allow_truncated: false       # replay the complete chunks of a truncated bag

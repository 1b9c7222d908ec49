<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS (2.14, rmw_fastrtps_cpp) defaults for the cell's processes, set by the runner
  (FASTRTPS_DEFAULT_PROFILES_FILE, cell/procs.py ros_env) unless the caller sets its own.

  A reliable reader delivers a topic's samples in order: when one sample is lost on the
  transport (a receive buffer full while a process stalls), every later sample of that topic
  waits for its repair, and a writer repairs after its next heartbeat: every 3 s by default.
  A busy topic gets piggybacked heartbeats and is repaired at once; a slow one (the 100 Hz
  leader/reference_pose) could then lose its whole tail in a short run (measured: 5 to 123 of
  151 messages in 1 in 3 lockstep runs of 1.5 s on a loaded machine). A 50 ms heartbeat repairs
  within the run; it costs one small message per writer and reader every 50 ms.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="cell_default_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>50000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>

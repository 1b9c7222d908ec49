<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>leader_follower_cell</name>
  <version>0.1.0</version>
  <description>
    Leader-follower robot cell: a camera-carrying KUKA KR16 follower moves in synchrony with a
    teleoperated KR16 leader and never collides; near obstacles it keeps tracking in every free
    direction (synchronization with obstacle avoidance, task-space computed torque).
  </description>
  <maintainer email="cell@example.com">leader_follower_cell developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Keys: ROS package names of Jazzy, or rosdep keys of rosdistro's base.yaml / python.yaml.
       python3-pybind11, python3-zstandard and python3-mcap are not in rosdistro: rosdep.yaml
       beside this file defines them (README "Install as a ROS 2 package" says how to add it
       to rosdep's sources). test/test_install.py checks that every module the package imports
       is declared here. -->

  <!-- the three C++ extensions (setup.py): pybind11's Python module, Eigen, Pinocchio, coal,
       Boost.Serialization (Pinocchio's serialization is linked) -->
  <build_depend>python3-pybind11</build_depend>
  <build_depend>eigen</build_depend>
  <build_depend>libboost-serialization-dev</build_depend>
  <depend>pinocchio</depend>
  <depend>coal</depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- cell run reserves a free ROS domain with it -->
  <exec_depend>domain_coordinator</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <exec_depend>python3-mcap</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- launch/cell.launch.py (not needed by `cell run`, the launch-free runner) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-flake8-quotes</test_depend>
  <test_depend>pydocstyle</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

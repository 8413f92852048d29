<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- ament_python package; the Python package is this folder itself (setup.py: package_dir). The
     version, deps and pins match the repo's pyproject.toml; python3-torch must be torch==2.13.0 (pip). -->
<package format="3">
  <name>world_sim</name>
  <version>0.1.0</version>
  <description>The coverage world: dynamics, sensing and scoring (world_sim node), the lockstep clock, the per-run recorder, the bag recorder (every topic of a run into a rosbag2, MCAP) and a real robot's stand-in driver; and the code every coverage node shares: the one config schema, the bus validators, the ROS parameter layer, the lambda timing rule.</description>
  <maintainer email="coverage@example.com">coverage</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>coverage_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- the bag recorder (bag_node.py): rosbags==0.11.9 from PyPI (a pip-only rosdep key) -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

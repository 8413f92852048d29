<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- ament_python package; the Python package is this folder itself (setup.py: package_dir). The
     version, deps and pins match the repo's pyproject.toml; python3-torch must be torch==2.13.0 (pip). -->
<package format="3">
  <name>dual_coordinator</name>
  <version>0.1.0</version>
  <description>Primal-dual re-weighting of the importance fields (fair and constrained coverage): the dual_coordinator node that publishes lambda, and the in-process primal-dual episode.</description>
  <maintainer email="coverage@example.com">coverage</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>world_sim</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>coverage_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

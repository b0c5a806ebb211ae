<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hail_supervisor</name>
  <version>0.1.0</version>
  <description>HAIL supervisor: limit checks, the shutdown sequence, snapshots and restart, the rosbag2 (MCAP) trial recorder, the trial runner and the report.</description>
  <maintainer email="hail@example.org">HAIL developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>hail_msgs_py</exec_depend>
  <exec_depend>hail_sim</exec_depend>
  <exec_depend>hail_hw_bridge</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-pydantic</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-rich</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

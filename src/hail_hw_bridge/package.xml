<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hail_hw_bridge</name>
  <version>0.1.0</version>
  <description>HAIL hardware bridge: instrument drivers (SCPI and BK8500 DC loads, DC supplies, analog I/O), pack scaling, filtering, thermal protection, the bridge lifecycle node and the bench emulator.</description>
  <maintainer email="hail@example.org">HAIL developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>hail_msgs_py</exec_depend>
  <exec_depend>hail_sim</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-pyvisa</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-pydantic</exec_depend>
  <exec_depend>python3-pyvisa-py</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flexgantry_ros</name>
  <version>0.1.0</version>
  <description>
    Emulator and calibration suite for a gantry stage with compliant joints whose pivot can sit outside the joint:
    drive/encoder emulators, laser interferometer, trajectory generator and the pivot-distance calibration of
    Section 5.1 of "Compliant joints with remote centre of compliance for the improvement of the motion accuracy
    of a gantry stage".
  </description>
  <maintainer email="flexgantry-ros@users.noreply.github.com">flexgantry_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- bags' metadata.yaml is read and written with ruamel.yaml, as rosbags does. -->
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <!-- The launch files (launch/*.launch.py) for ros2 launch. -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- rosbags has no rosdep key of its own on every platform; the pip key is the documented fallback. -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-colcon-core</test_depend>
  <test_depend>python3-colcon-ros</test_depend>
  <test_depend>python3-mypy</test_depend>
  <!-- pyads (the twincat_bridge's ADS client and its test server) has no rosdep key: setup.py's "twincat" and
       "test" extras install it from PyPI, as do ruff, mcap and mcap-ros2-support for the tests. -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fivebar_bringup</name>
  <version>0.1.0</version>
  <description>Launch files, parameter YAML and session tools (record_session, analyze_session) of the five-bar stack.</description>
  <maintainer email="fivebar@example.com">fivebar developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>fivebar_msgs</exec_depend>
  <exec_depend>fivebar_analysis</exec_depend>
  <exec_depend>fivebar_description</exec_depend>
  <exec_depend>fivebar_parameters</exec_depend>
  <exec_depend>fivebar_kinematics</exec_depend>
  <exec_depend>fivebar_daq</exec_depend>
  <exec_depend>fivebar_controller</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>  <!-- launch/_common.py writes the override file -->
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- rosbags (bag reading in analyze_session) has no rosdep key: it comes from requirements.txt. -->

  <test_depend>rcl_interfaces</test_depend>
  <test_depend>ament_index_python</test_depend>
  <test_depend>fivebar_testing</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

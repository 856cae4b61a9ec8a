<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fivebar_controller</name>
  <version>0.1.0</version>
  <description>Joint-space PID, trajectories and Cartesian force rendering for the five-bar device (the control core, its parameter specs), with the lifecycle pid_controller_node and force_controller_node and the in-process haptic_loop_node.</description>
  <maintainer email="fivebar@example.com">fivebar developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>fivebar_msgs</exec_depend>
  <exec_depend>fivebar_parameters</exec_depend>
  <exec_depend>fivebar_dynamics</exec_depend>
  <exec_depend>fivebar_kinematics</exec_depend>
  <exec_depend>fivebar_daq</exec_depend>
  <exec_depend>fivebar_description</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-yaml</test_depend>

  <test_depend>fivebar_testing</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

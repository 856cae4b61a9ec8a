<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fivebar_analysis</name>
  <version>0.1.0</version>
  <description>Offline analysis of the five-bar: step metrics, the offline closed-loop runner (controller core + simulated hardware core) and the thesis gain study; no rclpy.</description>
  <maintainer email="fivebar@example.com">fivebar developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>fivebar_parameters</exec_depend>
  <exec_depend>fivebar_kinematics</exec_depend>
  <exec_depend>fivebar_dynamics</exec_depend>
  <exec_depend>fivebar_controller</exec_depend>
  <exec_depend>fivebar_daq</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-scipy</exec_depend>

  <!-- bench/bench_ros_transport.py (the ROS-transport run, used by test_gain_study) -->
  <test_depend>fivebar_testing</test_depend>
  <test_depend>fivebar_msgs</test_depend>
  <test_depend>rclpy</test_depend>
  <test_depend>geometry_msgs</test_depend>
  <test_depend>sensor_msgs</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

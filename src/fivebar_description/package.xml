<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fivebar_description</name>
  <version>0.1.0</version>
  <description>The five-bar linkage as URDF (generated from the geometry), a node that publishes all four joint angles for robot_state_publisher, the robot description and RViz markers (target, end-effector trail, workspace, rendered force, haptic scene), and an RViz launch file and config.</description>
  <maintainer email="fivebar@example.com">fivebar developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>fivebar_kinematics</exec_depend>
  <exec_depend>fivebar_msgs</exec_depend>
  <exec_depend>fivebar_parameters</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- the view itself; optional: view.launch.py skips what is not installed -->
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>rviz2</exec_depend>

  <test_depend>fivebar_testing</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>urdfdom_py</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

"""
sim.launch.py under launch_testing (an in-process LaunchService, as ``launch_test`` runs it).

Where an in-process launch fits: the session comes up (each node logs that it is up, and
``/fivebar/controller_state`` and ``/joint_states`` carry messages: launch_testing_ros'
WaitForTopics), and when launch_testing ends the launch (launch's Shutdown: SIGINT to every
node) every node exits 0 with no traceback. The test process's own ROS domain and LOCALHOST
discovery are set before the launch starts, so the nodes inherit them. How ``ros2 launch``
itself behaves on Ctrl+C, SIGINT and SIGTERM is test_launch.py's.
"""

import os
import unittest

from ament_index_python.packages import get_package_share_directory
from fivebar_testing import harness as testing
import pytest
import ros2_tools

if not ros2_tools.AVAILABLE:
    pytest.skip(ros2_tools.MISSING, allow_module_level=True)

import launch  # noqa: E402  (only with the tools)
from launch.actions import IncludeLaunchDescription  # noqa: E402
from launch.launch_description_sources import PythonLaunchDescriptionSource  # noqa: E402
import launch_testing.actions  # noqa: E402
import launch_testing.asserts  # noqa: E402
import launch_testing.markers  # noqa: E402

UP = {'fake_hardware_node': 'active: enable high', 'kinematics_node': 'kinematics ready',
      'pid_controller_node': 'controller active'}


@pytest.mark.launch_test
@launch_testing.markers.keep_alive
def generate_test_description():
    testing.setup_test_domain()  # the launched nodes inherit this process's domain
    path = os.path.join(get_package_share_directory('fivebar_bringup'), 'launch',
                        'sim.launch.py')
    return launch.LaunchDescription([
        IncludeLaunchDescription(PythonLaunchDescriptionSource(path)),
        launch_testing.actions.ReadyToTest(),
    ])


class TestSessionUp(unittest.TestCase):

    def test_every_node_comes_up(self, proc_output):
        for name, text in UP.items():
            proc_output.assertWaitFor(text, process=name, timeout=90.0, stream='stderr')

    def test_session_topics_carry_messages(self):
        from fivebar_msgs.msg import ControllerState
        from launch_testing_ros import WaitForTopics
        from sensor_msgs.msg import JointState
        topics = [('/fivebar/controller_state', ControllerState), ('/joint_states', JointState)]
        with WaitForTopics(topics, timeout=90.0) as waited:
            self.assertEqual(waited.topics_not_received(), set())


@launch_testing.post_shutdown_test()
class TestSessionEnd(unittest.TestCase):

    def test_every_node_exits_0(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
        self.assertEqual({info.process_name.rsplit('-', 1)[0] for info in proc_info},
                         set(UP))

    def test_no_traceback(self, proc_output):
        for output in proc_output:
            text = output.text.decode(errors='replace')
            self.assertNotIn('Traceback', text, output.process_name)
            self.assertNotIn('KeyboardInterrupt', text, output.process_name)

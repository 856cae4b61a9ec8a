"""
The simulated session: fake_hardware_node + kinematics_node + pid_controller_node.

    ros2 launch fivebar_bringup sim.launch.py [params_file:=my.yaml] [rate_hz:=1000.0] [kp:=0.1]
        [record:=true] [view:=true]

Parameters of every node: the shared rig file, the package defaults, params_file, then the
launch arguments given (see _common.py). The session ends when fake_hardware_node exits;
Ctrl+C and SIGTERM stop every node in order.
"""

import os
import sys

from launch import LaunchDescription

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common  # noqa: E402,I100  (shared by sim and rig, installed beside them)


def generate_launch_description():
    """Return the simulated session."""
    return LaunchDescription(_common.arguments()
                             + _common.nodes('fake_hardware_node', 'fake_hardware.yaml'))

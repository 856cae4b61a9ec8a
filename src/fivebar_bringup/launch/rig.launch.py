"""
The session on the real rig: daq_node (NI-DAQmx) + kinematics_node + pid_controller_node.

Place the mechanism by hand at 90°/90° before launching: the encoders count from there.

    ros2 launch fivebar_bringup rig.launch.py [record:=true] [bag:=run1] [params_file:=my.yaml]
        [view:=true]

Parameters of every node: the shared rig file, the package defaults, params_file, then the
launch arguments given (see _common.py). The session ends when daq_node exits (e.g. with
its one-line error where the NI-DAQmx driver is missing); Ctrl+C and SIGTERM stop every node
in order.
"""

import os
import sys

from launch import LaunchDescription

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common  # noqa: E402,I100  (shared by sim and rig, installed beside them)


def generate_launch_description():
    """Return the rig session."""
    return LaunchDescription(_common.arguments() + _common.nodes('daq_node', 'daq.yaml'))

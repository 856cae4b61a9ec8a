"""
Command-line pieces shared by the ``ros2 run fivebar_bringup`` tools (identify, tune, excite).

:func:`tool_argv`: the tool's own arguments (``--ros-args ...`` removed); :func:`progress`: the
progress printer (one line, prefixed with the tool's name); :func:`parse_pair`: two finite
comma-separated numbers (a posture, a direction).
"""

import math
import sys


def tool_argv(name, argv=None):
    """Return the tool's own arguments: ``argv`` (default ``sys.argv[1:]``) without ROS ones."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        from rclpy.utilities import remove_ros_args
        argv = remove_ros_args(args=[name] + argv)[1:]
    except ImportError:  # pragma: no cover - rclpy is there wherever ROS is
        pass
    return argv


def progress(name):
    """Return a callable printing ``<name>: <line>`` (flushed); a line so prefixed as it is."""
    prefix = f'{name}:'

    def say(line):
        print(line if line.startswith(prefix) else f'{prefix} {line}', flush=True)
    return say


def parse_pair(text):
    """Return ``text`` ``'A,B'`` as a tuple of two finite floats; ValueError otherwise."""
    values = [float(v) for v in text.split(',')]
    if len(values) != 2 or not all(math.isfinite(v) for v in values):
        raise ValueError(f'expected two numbers, got {text!r}')
    return tuple(values)

"""
Joint-state arrays picked apart by joint name, checked (no ROS message types).

Every array of a joint message is checked by its length first (:func:`check_length`, at most
:data:`MAX_JOINT_MESSAGE_LENGTH` elements), before any element is converted, compared or
printed: a 10^5-element ``sensor_msgs/JointState`` costs one ``len()`` to refuse, and its
reason is one short line (:func:`~fivebar_kinematics.checks.short_repr`), never the array.
The controller's parsers of ``/joint_states`` and of joint targets, the DAQ's effort commands
and kinematics_node use the same check.
"""

from fivebar_kinematics.checks import check_length, short_repr
from fivebar_kinematics.rig import JOINT_NAMES
import numpy as np

#: Most elements any array of a joint message may have: the rig has two joints, a message may
#: carry a few others (e.g. a gripper), but not thousands.
MAX_JOINT_MESSAGE_LENGTH = 16

#: Most bytes a serialized joint message (sensor_msgs/JointState) may have. One with 16 joints,
#: names of 64 characters and a frame id is under 2 KiB; a subscription taking serialized
#: messages (``raw=True``) refuses a larger one by its size, before rclpy converts any element
#: (10^5 names cost rclpy 18 ms to convert into Python strings, 1 ms to copy as bytes).
MAX_JOINT_MESSAGE_BYTES = 64 * 1024


def check_serialized_size(data, what='joint message', limit=MAX_JOINT_MESSAGE_BYTES):
    """Return ``len(data)`` of a serialized message, or raise ValueError beyond ``limit``."""
    n = len(data)
    if n > limit:
        raise ValueError(f'{what} of {n} bytes, more than the {limit} accepted: refused by its '
                         'size')
    return n


def check_joint_arrays(limit=MAX_JOINT_MESSAGE_LENGTH, **arrays):
    """
    Return ``{name: len(array)}`` of a message's arrays; ValueError for one over ``limit``.

    The error names the first array longer than ``limit``. Only ``len()`` is called: nothing
    is iterated or converted before the lengths are known to be small
    (``check_joint_arrays(name=msg.name, position=msg.position)``).
    """
    return {name: check_length(value, name, limit) for name, value in arrays.items()}


def parse_joint_state(names, positions, velocities):
    """
    Pick ``theta1``/``theta2`` out of a JointState's arrays, checked.

    Returns ``(theta, theta_dot)`` as 2-arrays (rad, rad/s); ``theta_dot`` is None when the
    message carries no velocities. Raises :class:`ValueError` with a reason (one short line)
    for a message with an array longer than :data:`MAX_JOINT_MESSAGE_LENGTH` (refused by its
    length, before any element is looked at), that lacks a joint, has arrays of the wrong
    length, or non-finite values.
    """
    check_joint_arrays(name=names, position=positions, velocity=velocities)
    names = list(names)
    index = []
    for joint in JOINT_NAMES:
        if names.count(joint) != 1:
            raise ValueError(f'joint state must name {joint} exactly once, got names '
                             f'{short_repr(names)}')
        index.append(names.index(joint))
    if len(positions) != len(names):
        raise ValueError(f'joint state has {len(names)} names but {len(positions)} positions')
    theta = np.array([positions[i] for i in index], dtype=float)
    if not np.all(np.isfinite(theta)):
        raise ValueError(f'joint state positions must be finite, got {theta.tolist()}')
    if len(velocities) == 0:
        return theta, None
    if len(velocities) != len(names):
        raise ValueError(f'joint state has {len(names)} names but {len(velocities)} velocities')
    theta_dot = np.array([velocities[i] for i in index], dtype=float)
    if not np.all(np.isfinite(theta_dot)):
        raise ValueError(f'joint state velocities must be finite, got {theta_dot.tolist()}')
    return theta, theta_dot

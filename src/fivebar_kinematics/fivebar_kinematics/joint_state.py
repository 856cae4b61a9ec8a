"""Joint-state arrays picked apart by joint name, checked (no ROS message types)."""

from fivebar_kinematics.rig import JOINT_NAMES
import numpy as np


def parse_joint_state(names, positions, velocities):
    """
    Pick ``theta1``/``theta2`` out of a JointState's arrays, checked.

    Returns ``(theta, theta_dot)`` as 2-arrays (rad, rad/s); ``theta_dot`` is None when the
    message carries no velocities. Raises :class:`ValueError` with a reason for a message that
    lacks a joint, has arrays of the wrong length, or non-finite values.
    """
    names = list(names)
    index = []
    for joint in JOINT_NAMES:
        if names.count(joint) != 1:
            raise ValueError(f'joint state must name {joint} exactly once, got names {names}')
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

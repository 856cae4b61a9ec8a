"""
Effort-command validation (no ROS): oversized messages, bounded reasons, clamp or reject.

Policy under test (fivebar_daq.command): an array longer than MAX_JOINT_MESSAGE_LENGTH is
refused by its length before any element is converted; every reason is one short line; an
effort beyond the sanity bound (100 x the torque the voltage clamp lets through) is a
malformed command (rejected), one between the torque limit and that bound is valid (the loop
clamps it and counts a saturation).
"""

import math

from fivebar_daq.command import (CommandError, parse_effort_command, SANITY_FACTOR,
                                 sanity_bound)
from fivebar_kinematics import rig
from fivebar_kinematics.joint_state import (check_joint_arrays, MAX_JOINT_MESSAGE_LENGTH,
                                            parse_joint_state)
import pytest

HUGE = 100_000


class Untouchable:
    """A sequence that has a length but fails the test if any element is looked at."""

    def __init__(self, n):
        """Pretend to hold ``n`` elements."""
        self.n = n

    def __len__(self):
        """Return the pretended length."""
        return self.n

    def __iter__(self):
        """Fail: the parser must not iterate an oversized array."""
        raise AssertionError('an oversized array was iterated')

    def __getitem__(self, index):
        """Fail: the parser must not index an oversized array."""
        raise AssertionError('an oversized array was indexed')

    def __repr__(self):
        """Fail: the parser must not render an oversized array."""
        raise AssertionError('an oversized array was rendered')


def test_the_limit_is_small_and_a_two_joint_message_is_far_below_it():
    assert 2 < MAX_JOINT_MESSAGE_LENGTH <= 64
    assert check_joint_arrays(name=['theta1', 'theta2'], effort=[0.0, 0.0]) == {
        'name': 2, 'effort': 2}


@pytest.mark.parametrize('field', ['names', 'efforts'])
def test_an_oversized_command_is_refused_by_its_length_without_touching_an_element(field):
    names, efforts = ['theta1', 'theta2'], [0.0, 0.0]
    if field == 'names':
        names = Untouchable(HUGE)
    else:
        efforts = Untouchable(HUGE)
    with pytest.raises(CommandError, match=f'{HUGE} elements') as info:
        parse_effort_command(names, efforts)
    assert len(str(info.value)) < 120


@pytest.mark.parametrize('field', ['names', 'positions', 'velocities'])
def test_an_oversized_joint_state_is_refused_by_its_length_without_touching_an_element(field):
    arrays = {'names': ['theta1', 'theta2'], 'positions': [0.1, 0.2], 'velocities': []}
    arrays[field] = Untouchable(HUGE)
    with pytest.raises(ValueError, match=f'{HUGE} elements') as info:
        parse_joint_state(arrays['names'], arrays['positions'], arrays['velocities'])
    assert len(str(info.value)) < 120


@pytest.mark.parametrize('names, efforts', [
    (['theta1', 'theta2'], ['x' * 10 ** 6, 0.0]),  # not a number, a megabyte long
    (['theta1', 'y' * 10 ** 6], [0.0, 0.0]),  # unknown name, a megabyte long
    (['theta1', 'theta1'] + ['z' * 10 ** 5] * 10, [0.0] * 12),  # duplicates
    (['theta1', 'theta2'], [math.nan] + [0.0]),
    ([str(i) for i in range(MAX_JOINT_MESSAGE_LENGTH)], [0.0] * MAX_JOINT_MESSAGE_LENGTH),
    (['theta1', 'theta2'] * 8, [1e300] * 16),
])
def test_every_reason_is_one_short_line(names, efforts):
    with pytest.raises(CommandError) as info:
        parse_effort_command(names, efforts)
    text = str(info.value)
    assert '\n' not in text and len(text) < 300, text[:400]


def test_a_joint_state_reason_is_one_short_line():
    with pytest.raises(ValueError) as info:
        parse_joint_state(['q' * 10 ** 6, 'theta2'], [0.0, 0.0], [])
    assert len(str(info.value)) < 300


def test_far_beyond_the_limit_is_rejected_between_limit_and_bound_is_a_valid_command():
    bound = sanity_bound(rig.VOLTAGE_LIMIT, rig.VOLTS_PER_NM)
    assert bound == pytest.approx(SANITY_FACTOR * rig.MAX_TORQUE)
    assert bound == pytest.approx(10.4, abs=0.01) and SANITY_FACTOR == 100.0
    # 1e6 N·m is no torque anyone meant: malformed
    with pytest.raises(CommandError, match='malformed.*theta1 = 1e\\+06 N·m.*sanity bound'):
        parse_effort_command(['theta1', 'theta2'], [1e6, 0.0])
    with pytest.raises(CommandError, match='theta2'):
        parse_effort_command(['theta2', 'theta1'], [-1.01 * bound, 0.0])
    # up to the bound it is a command that saturates (the loop clamps it to the limit)
    assert parse_effort_command(['theta1', 'theta2'], [0.5, -bound]).tolist() == [0.5, -bound]
    # the node passes its own rig values
    with pytest.raises(CommandError, match='sanity bound 1 N·m'):
        parse_effort_command(['theta1', 'theta2'], [1.5, 0.0], max_abs=1.0)


def test_a_serialized_message_is_refused_by_its_size():
    from fivebar_kinematics.joint_state import check_serialized_size, MAX_JOINT_MESSAGE_BYTES
    assert MAX_JOINT_MESSAGE_BYTES == 65536
    assert check_serialized_size(b'x' * 84) == 84
    with pytest.raises(ValueError, match='2400000 bytes') as info:
        check_serialized_size(b'x' * 2_400_000, 'effort command')
    assert len(str(info.value)) < 120

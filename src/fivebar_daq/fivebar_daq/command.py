"""
Validation of effort commands and the lock-protected latest-command slot (no rclpy).

An effort command is a ``sensor_msgs/JointState`` carrying ``name`` and ``effort`` (N·m at the
motor shaft). `parse_effort_command` turns its two lists into a torque pair in motor order or
raises `CommandError` with a one-line reason. `CommandSlot` is where the subscription callback
leaves the latest command for the I/O thread; the I/O thread only ever takes a snapshot, it never
waits on ROS.

Policy (documented in the package README): a rejected command is not ignored, it *replaces* the
previous command with "zero torque", so a controller that starts sending garbage cannot leave the
last good torque applied. Output resumes with the next valid command.

Clamped or rejected: an effort beyond the torque limit but within :func:`sanity_bound`
(:data:`SANITY_FACTOR` = 100 times the torque the ±voltage_limit clamp lets through, 10.4 N·m on
the thesis rig) is a command that saturates: the I/O loop applies the torque limit and counts a
saturation. Beyond the bound (e.g. 1e6 N·m) it is malformed: rejected like NaN (output 0, counted
as rejected, a throttled warning with the reason). Oversized messages (more than
:data:`~fivebar_kinematics.joint_state.MAX_JOINT_MESSAGE_LENGTH` elements) are rejected by their
length before any element is converted, with a short reason.
"""

import math
import threading
from typing import NamedTuple, Optional, Sequence

from fivebar_kinematics import rig
from fivebar_kinematics.checks import short_repr
from fivebar_kinematics.joint_state import (check_joint_arrays,  # noqa: F401
                                            MAX_JOINT_MESSAGE_LENGTH)
import numpy as np

#: An effort beyond this many times the torque the analog output clamp lets through
#: (``voltage_limit / volts_per_nm``) is not a saturating command but a malformed one.
SANITY_FACTOR = 100.0


class CommandError(ValueError):
    """An effort command that cannot be applied; the message is one line."""


def sanity_bound(voltage_limit: float = rig.VOLTAGE_LIMIT,
                 volts_per_nm: float = rig.VOLTS_PER_NM) -> float:
    """Return the largest |effort| (N·m) taken as a command: SANITY_FACTOR × the clamp's torque."""
    return SANITY_FACTOR * voltage_limit / volts_per_nm


def parse_effort_command(names: Sequence[str], efforts: Sequence[float],
                         joint_names: Sequence[str] = rig.JOINT_NAMES,
                         max_abs: Optional[float] = None) -> np.ndarray:
    """
    Return the commanded torques (len(joint_names),) in joint order, or raise CommandError.

    ``names`` may list the joints in any order but must name every joint in ``joint_names``
    exactly once and nothing else; ``efforts`` must have the same length as ``names`` and hold
    finite numbers of magnitude at most ``max_abs`` (default :func:`sanity_bound` of the rig's
    constants). Clamp or reject? An effort between the torque limit and ``max_abs`` is a valid
    command that saturates (the I/O loop clamps it to the limit and counts a saturation); one
    beyond ``max_abs`` (e.g. 1e6 N·m) is malformed and rejected like a NaN. Either array longer
    than :data:`~fivebar_kinematics.joint_state.MAX_JOINT_MESSAGE_LENGTH` is rejected by its
    length before any element is converted; every reason is one short line.
    """
    try:
        check_joint_arrays(name=names, effort=efforts)
    except ValueError as exc:
        raise CommandError(f'effort command: {exc}') from None
    bound = sanity_bound() if max_abs is None else float(max_abs)
    names = [n if isinstance(n, str) else str(n) for n in names]
    try:
        values = [float(e) for e in efforts]
    except (TypeError, ValueError):
        raise CommandError(f'effort values must be numbers, got {short_repr(efforts)}') from None
    if len(names) != len(values):
        raise CommandError(f'len(name) = {len(names)} but len(effort) = {len(values)}')
    unknown = sorted(set(names) - set(joint_names))
    if unknown:
        raise CommandError(f'unknown joint name(s) {short_repr(unknown)}; expected '
                           f'{list(joint_names)}')
    if len(set(names)) != len(names):
        raise CommandError(f'duplicate joint names in {short_repr(names)}')
    missing = [n for n in joint_names if n not in names]
    if missing:
        raise CommandError(f'missing joint name(s) {missing}; expected {list(joint_names)}')
    bad = [n for n, v in zip(names, values) if not math.isfinite(v)]
    if bad:
        raise CommandError(f'non-finite effort for {bad}: {short_repr(values)}')
    wild = [n for n, v in zip(names, values) if abs(v) > bound]
    if wild:
        by_name = dict(zip(names, values))
        raise CommandError(
            'malformed effort for ' + ', '.join(f'{n} = {by_name[n]:.6g} N·m' for n in wild)
            + f': beyond the sanity bound {bound:.4g} N·m ({SANITY_FACTOR:g} x what the '
            'voltage clamp lets through; efforts up to that bound saturate at the torque limit)')
    by_name = dict(zip(names, values))
    return np.array([by_name[n] for n in joint_names], dtype=float)


class Command(NamedTuple):
    """Snapshot of the slot: the torques to apply (None: none valid) and when they arrived."""

    torque: Optional[np.ndarray]
    received: Optional[float]  # time (loop clock, s) of the last *valid* command, None if never


class CommandSlot:
    """
    The latest effort command, written by ROS callbacks and read by the I/O thread.

    ``put`` stores a valid command, ``reject`` replaces it with "no valid command" (zero output)
    without refreshing the watchdog time, ``clear`` forgets everything (after a reset or on
    activation, so only a fresh command produces torque). All methods take a lock held only for
    a few assignments.
    """

    def __init__(self):
        """Start empty: no command has been received."""
        self._lock = threading.Lock()
        self._torque: Optional[np.ndarray] = None
        self._received: Optional[float] = None
        self._accepted = 0
        self._rejected = 0

    def put(self, torque, now: float) -> None:
        """Store a validated torque pair received at ``now`` (loop clock, s)."""
        torque = np.array(torque, dtype=float)
        with self._lock:
            self._torque = torque
            self._received = now
            self._accepted += 1

    def reject(self) -> None:
        """Drop the current command (outputs go to zero); the watchdog time is kept."""
        with self._lock:
            self._torque = None
            self._rejected += 1

    def clear(self) -> None:
        """Forget the command and its time: output stays zero until a fresh valid command."""
        with self._lock:
            self._torque = None
            self._received = None

    def get(self) -> Command:
        """Return a consistent snapshot (the torque array is a copy)."""
        with self._lock:
            torque = None if self._torque is None else self._torque.copy()
            return Command(torque, self._received)

    @property
    def accepted(self) -> int:
        """Return the number of valid commands stored since construction."""
        return self._accepted

    @property
    def rejected(self) -> int:
        """Return the number of rejected commands since construction."""
        return self._rejected

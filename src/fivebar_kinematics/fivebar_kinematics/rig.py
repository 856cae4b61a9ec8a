"""
Constants of the thesis rig (Appendix C): the single source of truth for the stack.

Every node, plant model and tool imports these names; nothing retypes the numbers. Angles in
radians, torques in N·m, voltages in volts (REP 103).
"""

import math

import numpy as np

#: Amplifier gain in torque mode: volts on the analog output per N·m at the motor shaft.
VOLTS_PER_NM = 91.35
#: Analog output clamp (V), symmetric.
VOLTAGE_LIMIT = 9.5
#: Largest torque the voltage clamp lets through (N·m), about 0.104 N·m.
MAX_TORQUE = VOLTAGE_LIMIT / VOLTS_PER_NM
#: Default torque limit of every node (N·m): just below what the clamp lets through, so the
#: limit, not the clamp, bounds the output (the DAQ and the controller share it; rig.yaml).
TORQUE_LIMIT = 0.1

#: Angular encoders: pulses per revolution; decoded X4 gives four counts per pulse.
PULSES_PER_REV = 9750
COUNTS_PER_REV = 4 * PULSES_PER_REV
#: Encoder resolution after X4 decoding (rad), 2π / 39000.
ENCODER_RESOLUTION = 2.0 * math.pi / COUNTS_PER_REV
#: The mechanism is placed by hand at 90°/90° before a run; the counters start there.
INITIAL_ANGLE_DEG = 90.0
INITIAL_ANGLE = math.radians(INITIAL_ANGLE_DEG)
HOME_ANGLES = (INITIAL_ANGLE, INITIAL_ANGLE)

#: Joint names, in motor order: motor 1 (base joint O) and motor 2 (base joint C).
JOINT_NAMES = ('theta1', 'theta2')

#: NI-DAQ wiring of the thesis rig.
AO_DEVICE = 'Dev1'
AO_CHANNELS = ('ao0', 'ao1')  # ao0 drives motor 1 (theta1), ao1 drives motor 2 (theta2)
ENABLE_LINE = 'port0/line0'  # amplifier enable (P0.0)
ENCODER_DEVICE = 'Dev2'
ENCODER_COUNTERS = ('ctr0', 'ctr1')  # ctr0 reads theta1, ctr1 reads theta2
ENCODER_TERMINALS = (('PFI0', 'PFI1'), ('PFI2', 'PFI3'))  # (A, B) per counter

#: Control loop of the thesis.
RATE_HZ = 200.0
RUN_DURATION = 20.0
THESIS_KP = 0.06
THESIS_KI = 0.04
THESIS_KD = 0.01

#: The thesis' reference step (chapter 3): from the 90°/90° home to this point (m).
THESIS_HOME_POINT = (0.0400, 0.1931)
THESIS_STEP_TARGET = (0.0400, 0.0731)


def torque_to_volts(torque, volts_per_nm=VOLTS_PER_NM, voltage_limit=VOLTAGE_LIMIT):
    """Return the clamped output voltage for a torque (scalar or array, N·m)."""
    return np.clip(np.asarray(torque, dtype=float) * volts_per_nm, -voltage_limit, voltage_limit)


def volts_to_torque(volts, volts_per_nm=VOLTS_PER_NM):
    """Return the torque (N·m) an amplifier in torque mode produces for a voltage."""
    return np.asarray(volts, dtype=float) / volts_per_nm

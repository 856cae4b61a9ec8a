"""
The controller as an in-loop law of the DAQ's real-time loop process (control core, no ROS).

``haptic_loop_node`` with the hardware node's ``io_process`` on runs the control law inside the
loop process of :mod:`fivebar_daq.rt_loop`: the child builds :class:`ControllerLaw` from the
dotted name ``'fivebar_controller.loop_law:ControllerLaw'`` with picklable keyword arguments
(:func:`law_kwargs`: the controller node's validated parameter values, a plain dict) and calls
:meth:`ControllerLaw.compute` every cycle. The node (``pid_controller_node`` in process mode)
keeps every ROS interface: it encodes what changes (lifecycle, targets, force command,
settings) into the law mailbox with :func:`encode_params`, and builds
``/fivebar/controller_state`` from the loop's ring records, whose eight ``law0..law7`` fields
are the law's :attr:`ControllerLaw.report` (:func:`decode_report`). Encoder and decoder of both
directions live here, so the node and the law share one definition.

The cycle (:meth:`ControllerLaw.compute`) is :meth:`FiveBarController.update_into
<fivebar_controller.controller.FiveBarController.update_into>` on a preallocated
:class:`~fivebar_controller.controller.StepBuffer`, then eight float stores into the report
list and two into the returned torque list (the same list object every cycle): plain floats,
no numpy, no container created. Decoding the mailbox (:meth:`ControllerLaw.set_params`, called
by the loop only when the node wrote it) may allocate.

Law mailbox (float64 slots; :data:`HEADER_SLOTS` fixed ones, then the settings blob)::

    0  LAYOUT               layout version (:data:`LAYOUT`); anything else: ignored
    1  epoch                activation count: a change resets the controller (no target,
                            zero force, fresh PID history), as the node's on_activate
    2  active               1: control; 0: the node is not active (see below)
    3  target_seq           target sequence number: a change applies the target below
    4  target_kind          0 none (clear), 1 joints, 2 Cartesian point
    5  target_q1, 6 q2      joint target (rad): the node's own IK for a point target
    7  target_x, 8 y        Cartesian target (m), NaN for a joint target
    9  force_x, 10 force_y  commanded end-effector force (N), applied when it or force_seq
                            changes (its age restarts: force_command_timeout)
    11 settings_version     a change: decode the blob and apply what differs
    12 force_seq            force command count (a repeated command renews the force)
    13 hold                 1: the loop did not apply the law's output (the node saw the
                            record flags: e-stop, watchdog, heartbeat, drive off): the
                            integral is held
    14 lease                renewal count: the node writes it every :data:`LEASE_PERIOD`
                            while it drains records; no mailbox write for longer than
                            ``max_gap`` (the node stopped or hung: the loop's heartbeat zeroes
                            the output) holds the integral too
    15 settings_bytes       length of the blob (bytes)
    16.. the blob           JSON of the runtime settings (:data:`SETTINGS`), 6 bytes a slot
                            (an integer 0..2⁴⁸−1, exact in a float64)

A point target is applied with ``set_target_point`` in the law too (the same checked inverse
kinematics gives the same angles; the ``min_jerk`` approach needs it to start its path from
the law's own last sample). Settings are applied like the node's post-set callback applies
them; the haptic ones are not re-checked for passivity (the node refused what does not pass;
the check takes milliseconds, the cycle's budget is 1 ms).

Inactive node (``active`` 0, also before the first write): the first cycle after the
deactivation answers zero torque once, then :meth:`~ControllerLaw.compute` returns None, so
the loop's watchdog ages that zero command (``command_timeout``) and then holds 0 V: the
output is 0 from the deactivation on, and a law that is never activated never drives.

Report (:attr:`ControllerLaw.report`, eight floats, mutated in place every cycle; what the
joint-state sample of the record does not carry already)::

    0  status   integer: mode (bits 0-1: 0 idle, 1 position, 2 force, 3 off = node inactive),
                reason code (bits 2-5, :data:`REASONS`), saturated joint 1/2 (bits 6, 7),
                set_params failed (bit 8), the target_seq in force (bits 9..)
    1  torque1  the law's torques (N·m, after the controller's clamp; the record's tau0/tau1
    2  torque2  are what the loop applied after its watchdog, e-stop and limit)
    position mode (and idle, no target):
    3  desired1, 4 desired2   desired motor angles (rad; NaN without a target)
    5  derivative1, 6 derivative2   PID derivative state (rad/s)
    7  integral1 and integral2 as two float32 in one float64 (:func:`unpack_pair`)
    force mode (desired = measured; error, integral, derivative 0):
    3  force_commanded_x, 4 _y   commanded + haptic force (N)
    5  force_rendered_x and _y   after the singularity fade and the torque limit (N), two
                                 float32 in one float64
    6  passivity energy and damping   the passivity layer's observed energy (J) and this
                                 cycle's damping (N·s/m), two float32
                                 (:mod:`fivebar_controller.passivity`)
    7  penetration and activations    wall penetration (m) and the layer's activations per
                                 second, two float32

What the node adds from the record and its own state: measured and velocity (the record),
error (desired − measured), the end effector (forward kinematics of measured), target and
Cartesian error (the target of that target_seq), voltage (torque × volts_per_nm, clamped).
"""

import ctypes
import json
import math
from dataclasses import dataclass, field, replace
from typing import Mapping, Optional, Sequence, Tuple

import numpy as np

from .controller import _COLLINEAR, _HELD, _IDLE, _NO_TARGET, _NOT_FINITE, \
    FiveBarController, StepBuffer
from .haptic_setup import apply_settings, HapticSetup
from .params import HAPTIC_SPEC, MOTION_SPEC, node_spec, PID_SPEC

__all__ = ['ControllerLaw', 'decode_params', 'decode_report', 'decode_settings',
           'encode_params', 'encode_settings', 'HEADER_SLOTS', 'LAW_NAME', 'law_kwargs',
           'law_slots', 'LawParams', 'LAYOUT', 'MODE_CODES', 'pack_pair', 'REASONS',
           'SETTINGS', 'unpack_pair', 'unpack_status']

#: The dotted factory name the loop process imports.
LAW_NAME = 'fivebar_controller.loop_law:ControllerLaw'
#: Layout version of the mailbox (slot 0).
LAYOUT = 2.0
#: Slots before the settings blob.
HEADER_SLOTS = 16
(_EPOCH, _ACTIVE, _TSEQ, _TKIND, _TQ1, _TQ2, _TX, _TY, _FX, _FY, _SVER, _FSEQ, _HOLD, _LEASE,
 _SLEN) = range(1, 16)
#: How often (s) the node renews the lease while it drains the loop's records.
LEASE_PERIOD = 0.01
#: Target kinds (slot 4).
TARGET_NONE, TARGET_JOINTS, TARGET_POINT = 0, 1, 2
#: Bytes of the blob per slot (an integer below 2**48 is exact in a float64).
BLOB_BYTES = 6
_BLOB_LIMIT = 1 << (8 * BLOB_BYTES)
#: Most slots the DAQ's law mailbox may have.
MAX_SLOTS = 4096

#: The settings a node can change at runtime that the law applies (sent in the blob). The
#: read-only ones (geometry, amplifier, plant.*) arrive with the law's construction kwargs.
SETTINGS = PID_SPEC.names + ('torque_limit',) + tuple(
    name for name in MOTION_SPEC.names
    if name not in ('max_state_age', 'autostart')) + HAPTIC_SPEC.names

#: Mode codes of the report's status (bits 0-1); 3: the law is off (node not active).
MODE_CODES = {'idle': 0, 'position': 1, 'force': 2}
MODE_OFF = 3
MODE_NAMES = ('idle', 'position', 'force', 'off')

#: Reason codes of the report's status (bits 2-5), index → meaning.
REASONS = (
    '',                                   # 0: the law went through unchanged
    'idle',                               # 1
    'no target yet: zero torque',         # 2
    'joint state not finite: zero torque',  # 3
    'singular configuration: zero torque',  # 4
    'configuration does not assemble: zero torque',  # 5
    'force scaled (singularity or torque limit)',  # 6
    'commanded force not finite: zero force',  # 7
    'feed-forward not finite: zero force',  # 8
    'controller not active: no torque',   # 9
    'other',                              # 10
    'output not applied: integral held',  # 11
)
_R_OFF = 9
_R_OTHER = 10
_TEXT_CODES = {'': 0, _IDLE: 1, _NO_TARGET: 2, _NOT_FINITE: 3, _COLLINEAR: 4, _HELD: 11}
# StepBuffer._lazy → reason code (controller.py: _LAZY_UNASSEMBLED .. _LAZY_BAD_BIAS)
_LAZY_CODES = (0, 5, 6, 7, 8)
_SAT1, _SAT2, _PARAM_ERROR = 64, 128, 256
_NAN = math.nan
_SEQ_UNIT = 512


# --------------------------------------------------------------------------- float32 pairs
class _Pair(ctypes.Structure):
    _fields_ = [('a', ctypes.c_float), ('b', ctypes.c_float)]


class _PairUnion(ctypes.Union):
    _fields_ = [('pair', _Pair), ('d', ctypes.c_double)]


class _Packer:
    """Two float32 in the bits of one float64, through a preallocated ctypes union."""

    __slots__ = ('union', 'pair')

    def __init__(self):
        self.union = _PairUnion()
        self.pair = self.union.pair

    def pack(self, a, b):
        """Return the float64 whose bits are float32(a), float32(b)."""
        pair = self.pair
        pair.a = a
        pair.b = b
        return self.union.d

    def unpack(self, value):
        """Return the two float32 (as floats) of :meth:`pack`'s float64."""
        self.union.d = value
        pair = self.pair
        return pair.a, pair.b


_PACKER = _Packer()


def pack_pair(a: float, b: float) -> float:
    """
    Return one float64 holding ``a`` and ``b`` as float32 (about 7 significant digits).

    The bits are copied, never computed on, so they survive the ring unchanged. Finite float32
    values never make a NaN or inf float64. For tests and tools; the law keeps its own packer.
    """
    return _PACKER.pack(a, b)


def unpack_pair(value: float) -> Tuple[float, float]:
    """Return the two values :func:`pack_pair` stored in ``value``."""
    return _PACKER.unpack(value)


# --------------------------------------------------------------------------- mailbox
@dataclass(frozen=True)
class LawParams:
    """
    What the node tells the law (the decoded mailbox); see the module docstring for each.

    ``settings``: the runtime settings (names of :data:`SETTINGS`) or None (not sent / not
    decoded); ``settings_version`` counts their changes, ``force_seq`` the force commands,
    ``lease`` the node's renewals; ``hold``: the loop did not apply the law's output.
    """

    epoch: int = 0
    active: bool = False
    target_seq: int = 0
    target_kind: int = TARGET_NONE
    target_joints: Tuple[float, float] = (math.nan, math.nan)
    target_point: Tuple[float, float] = (math.nan, math.nan)
    force: Tuple[float, float] = (0.0, 0.0)
    settings_version: int = 0
    force_seq: int = 0
    hold: bool = False
    lease: int = 0
    settings: Optional[Mapping] = field(default=None, compare=False)

    def replace(self, **changes) -> 'LawParams':
        """Return a copy with ``changes``."""
        return replace(self, **changes)


def encode_settings(settings: Mapping) -> list:
    """
    Return the blob of ``settings`` (a JSON-able mapping) as a list of float slots.

    Compact JSON (UTF-8), :data:`BLOB_BYTES` bytes per slot, little-endian, zero-padded.
    """
    data = json.dumps(dict(settings), separators=(',', ':'), allow_nan=True).encode('utf-8')
    slots = [float(int.from_bytes(data[i:i + BLOB_BYTES], 'little'))
             for i in range(0, len(data), BLOB_BYTES)]
    return [float(len(data))] + slots


def decode_settings(values: Sequence[float]) -> Optional[dict]:
    """
    Return the settings dict of a mailbox (all its slots) or None when it carries none.

    ValueError when the blob is malformed (length beyond the slots, a slot that is not a
    6-byte integer, not JSON of an object).
    """
    n = int(values[_SLEN])
    if n <= 0:
        return None
    count = -(-n // BLOB_BYTES)
    if HEADER_SLOTS + count > len(values):
        raise ValueError(f'settings blob of {n} bytes does not fit {len(values)} slots')
    slots = np.asarray(values[HEADER_SLOTS:HEADER_SLOTS + count], dtype=np.float64)
    if not np.all((slots >= 0.0) & (slots < _BLOB_LIMIT) & (slots == np.floor(slots))):
        raise ValueError(f'a settings blob slot is not a {BLOB_BYTES}-byte integer')
    data = slots.astype('<u8').view(np.uint8).reshape(-1, 8)[:, :BLOB_BYTES].tobytes()
    settings = json.loads(data[:n].decode('utf-8'))
    if not isinstance(settings, dict):
        raise ValueError('settings blob is not a JSON object')
    return settings


def encode_params(params: LawParams, blob: Optional[Sequence[float]] = None) -> list:
    """
    Return the mailbox floats of ``params`` (header and blob).

    ``blob``: :func:`encode_settings` of ``params.settings`` when already encoded (the node
    caches it between settings changes); default: encoded here (none when settings is None).
    """
    if blob is None:
        blob = encode_settings(params.settings) if params.settings is not None else [0.0]
    header = [LAYOUT, float(params.epoch), 1.0 if params.active else 0.0,
              float(params.target_seq), float(params.target_kind),
              float(params.target_joints[0]), float(params.target_joints[1]),
              float(params.target_point[0]), float(params.target_point[1]),
              float(params.force[0]), float(params.force[1]),
              float(params.settings_version), float(params.force_seq),
              1.0 if params.hold else 0.0, float(params.lease)]
    return header + list(blob)


def decode_params(values: Sequence[float], settings: bool = True) -> Optional[LawParams]:
    """
    Return the :class:`LawParams` of mailbox ``values``, or None if not of :data:`LAYOUT`.

    ``settings`` False: the blob is not decoded (``settings`` None). ValueError for a
    malformed blob.
    """
    if len(values) < HEADER_SLOTS or values[0] != LAYOUT:
        return None
    return LawParams(
        epoch=int(values[_EPOCH]), active=values[_ACTIVE] > 0.5,
        target_seq=int(values[_TSEQ]), target_kind=int(values[_TKIND]),
        target_joints=(values[_TQ1], values[_TQ2]), target_point=(values[_TX], values[_TY]),
        force=(values[_FX], values[_FY]), settings_version=int(values[_SVER]),
        force_seq=int(values[_FSEQ]), hold=values[_HOLD] > 0.5, lease=int(values[_LEASE]),
        settings=decode_settings(values) if settings else None)


def runtime_settings(values: Mapping) -> dict:
    """Return the :data:`SETTINGS` of a node's values, JSON-able (tuples as lists)."""
    return {name: list(values[name]) if isinstance(values[name], tuple) else values[name]
            for name in SETTINGS}


def law_slots(values: Optional[Mapping] = None) -> int:
    """
    Return the mailbox size for any runtime settings of the node spec (<= :data:`MAX_SLOTS`).

    The blob of ``values`` (default: the spec's defaults) with room for every number to grow
    to the longest repr of a float (24 characters) and a choice to its longest name.
    """
    values = node_spec('position', True).defaults() if values is None else values
    settings = runtime_settings(values)
    size = len(json.dumps(settings, separators=(',', ':')).encode('utf-8'))
    for value in settings.values():
        size += 24 * (len(value) if isinstance(value, list) else 1)
    slots = HEADER_SLOTS + -(-size // BLOB_BYTES)
    if slots > MAX_SLOTS:
        raise ValueError(f'the settings need {slots} law slots, more than {MAX_SLOTS}')
    return slots


def law_kwargs(values: Mapping) -> dict:
    """Return the picklable construction kwargs of :class:`ControllerLaw` for node values."""
    return {'values': {name: tuple(v) if isinstance(v, (list, tuple)) else v
                       for name, v in values.items()}}


# --------------------------------------------------------------------------- report
def unpack_status(status: float) -> Tuple[str, int, bool, bool, bool, int]:
    """
    Return (mode, reason code, saturated1, saturated2, params error, target_seq) of a status.

    ``mode`` is 'idle', 'position', 'force' or 'off' (the node was not active).
    """
    s = int(status)
    return (MODE_NAMES[s & 3], (s >> 2) & 15, bool(s & _SAT1), bool(s & _SAT2),
            bool(s & _PARAM_ERROR), s // _SEQ_UNIT)


def decode_report(report: Sequence[float]) -> dict:
    """
    Return the report of one cycle as a dict of the controller-state fields it carries.

    Keys: mode, reason (text), saturated (2 bools), params_error, target_seq, torque,
    desired, derivative, integral (position and idle; the integral as float32), or torque,
    force_commanded, force_rendered, penetration, passivity_energy, passivity_damping,
    passivity_activations (force; force_rendered, penetration and the passivity values as
    float32); pairs as tuples.
    """
    mode, reason, s1, s2, error, seq = unpack_status(report[0])
    out = {'mode': mode, 'reason': REASONS[reason] if reason < len(REASONS) else 'other',
           'saturated': (s1, s2), 'params_error': error, 'target_seq': seq,
           'torque': (report[1], report[2])}
    if mode == 'force':
        energy, damping = unpack_pair(report[6])
        depth, rate = unpack_pair(report[7])
        out.update(force_commanded=(report[3], report[4]),
                   force_rendered=unpack_pair(report[5]), penetration=depth,
                   passivity_energy=energy, passivity_damping=damping,
                   passivity_activations=rate)
    else:
        out.update(desired=(report[3], report[4]), derivative=(report[5], report[6]),
                   integral=unpack_pair(report[7]))
    return out


# --------------------------------------------------------------------------- the law
class ControllerLaw:
    """
    A :class:`~fivebar_controller.controller.FiveBarController` as the loop's in-loop law.

    ``values``: the controller node's validated parameter values (names of
    ``params.node_spec``, tuples for vectors; :func:`law_kwargs`); the controller and its
    haptic setup are built from them as the node's configure does (ValueError when refused).
    The law starts off (no torque) until :meth:`set_params` brings an active mailbox.
    Attributes for tests and tools: ``core``, ``haptics``, ``step`` (the last cycle's
    StepBuffer), ``params`` (the last decoded :class:`LawParams`), ``param_errors`` /
    ``param_error`` (mailboxes that could not be applied, and why).
    """

    def __init__(self, values: Mapping):
        """Build the controller of ``values`` (a node's values); the law starts off."""
        values = dict(values)
        self.core = FiveBarController.from_values(values)
        self.haptics = HapticSetup.from_values(self.core.kinematics, values)
        self.haptics.apply(self.core, checked=self.haptics.settings)
        self.settings = runtime_settings(values)
        self.step = StepBuffer()
        #: The eight report floats of the last cycle (mutated in place; the loop copies them).
        self.report = [float(MODE_OFF + 4 * _R_OFF)] + [0.0] * 7
        self._torque = [0.0, 0.0]  # returned by compute, the same list every cycle
        self._pack = _Packer().pack
        self.params = LawParams()
        self.param_errors = 0
        self.param_error = ''
        self._forget()

    def _forget(self):
        """Forget what was applied: the next mailbox is applied in full."""
        self._active = False
        self._zero_pending = False
        self._epoch = None
        self._target_seq = None
        self._force = None
        self._force_seq = None
        self._version = None
        self._hold = False
        self._renewed = True  # the lease starts at the first cycle
        self._lease_t = None
        self._status_base = 0.0  # target seq and error bits, added to each cycle's code
        self.report[0] = float(MODE_OFF + 4 * _R_OFF)

    def reset(self) -> None:
        """Start over (the loop calls it at start): fresh controller state, law off."""
        self.core.reset()
        self._forget()

    # ------------------------------------------------------------------ mailbox
    def set_params(self, values: Sequence[float]) -> None:
        """
        Apply the law mailbox ``values`` (all slots); never raises.

        Only what changed is applied, in the order: epoch (reset), settings, target, force,
        active; ``hold`` is taken as it is, and every mailbox renews the lease (see the module
        docstring). A mailbox of another layout (or never written: zeros) changes nothing. A
        failure is counted (``param_errors``, ``param_error``) and flagged in the report's
        status; what was applied before it stays.
        """
        try:
            params = decode_params(values, settings=False)
        except Exception as exc:  # noqa: B902  (the loop must never fault on a mailbox)
            params = None
            self._failed([f'{type(exc).__name__}: {exc}'])
        if params is None:
            return
        self.params = params
        errors = []
        fresh = params.epoch != self._epoch
        if fresh:
            self._guard(errors, self.core.reset)
            self._epoch = params.epoch
        if params.settings_version != self._version:
            self._version = params.settings_version
            self._guard(errors, self._apply_settings, values)
        if fresh or params.target_seq != self._target_seq:
            self._target_seq = params.target_seq
            self._guard(errors, self._apply_target, params)
        if fresh or params.force != self._force or params.force_seq != self._force_seq:
            self._force = params.force
            self._force_seq = params.force_seq
            self._guard(errors, self._apply_force, params.force)
        self._hold = params.hold
        self._renewed = True
        if params.active != self._active:
            self._zero_pending = not params.active
            self._active = params.active
        self._status_base = float(_SEQ_UNIT * max(params.target_seq, 0))
        if errors:
            self._failed(errors)
        if not self._active:
            self._report_off()

    @staticmethod
    def _guard(errors, fn, *args):
        try:
            fn(*args)
        except Exception as exc:  # noqa: B902  (the loop must never fault on a mailbox)
            errors.append(f'{type(exc).__name__}: {exc}')

    def _failed(self, errors):
        self.param_errors += 1
        self.param_error = '; '.join(errors)
        self._status_base = float(_SEQ_UNIT * max(self.params.target_seq, 0) + _PARAM_ERROR)

    def _apply_force(self, force):
        ok, why = self.core.set_force_command(force)
        if not ok:
            raise ValueError(why)

    def _apply_target(self, params):
        core = self.core
        kind = params.target_kind
        if kind == TARGET_POINT:
            ok, why = core.set_target_point(params.target_point)
        elif kind == TARGET_JOINTS:
            ok, why = core.set_target_joints(params.target_joints)
        else:
            core.clear_target()
            ok, why = True, ''
        if not ok:
            raise ValueError(f'target refused: {why}')

    def _apply_settings(self, values):
        """Apply the blob's settings that differ from the current ones (the node's rules)."""
        settings = decode_settings(values)
        if settings is None:
            return
        unknown = set(settings) - set(SETTINGS)
        if unknown:
            raise ValueError(f'unknown settings {sorted(unknown)}')
        merged = {**self.settings, **settings}
        changes = {k: v for k, v in merged.items() if self.settings.get(k) != v}
        if not changes:
            return
        haptic = {k: v for k, v in changes.items() if k in HAPTIC_SPEC}
        # validated and passivity-checked by the node: parse only (no millisecond check)
        parsed = HapticSetup.parse(HAPTIC_SPEC.validate(haptic, base=self.haptics.values)) \
            if haptic else None
        apply_settings(self.core, self.haptics, changes, merged, checked=parsed)
        self.settings = merged

    def _report_off(self):
        report = self.report
        report[0] = self._status_base + (MODE_OFF + 4 * _R_OFF)
        report[1] = report[2] = 0.0
        report[3] = report[4] = math.nan
        report[5] = report[6] = report[7] = 0.0

    # ------------------------------------------------------------------ the cycle
    def compute(self, t, q0, q1, v0, v1):
        """
        Run one control cycle on the loop's sample; return [tau1, tau2] (N·m) or None.

        ``t`` (s, the loop's monotonic clock), ``q0, q1`` (rad), ``v0, v1`` (rad/s): plain
        floats. The returned list is the same object every cycle (read it before the next
        call). Off (the node not active): one zero answer, then None. Fills :attr:`report`.
        The integral is held while the mailbox says ``hold`` or its lease ran out (no mailbox
        for longer than ``max_gap`` of loop time).
        """
        if not self._active:
            if self._zero_pending:
                self._zero_pending = False
                out = self._torque
                out[0] = out[1] = 0.0
                return out
            return None
        core = self.core
        hold = self._hold
        if self._renewed:
            self._renewed = False
            self._lease_t = t
        elif t - self._lease_t > core.pid.max_gap:
            hold = True
        step = core.update_into(self.step, t, q0, q1, v0, v1, _NAN, _NAN, hold)
        lazy = step._lazy
        reason = _LAZY_CODES[lazy] if lazy else _TEXT_CODES.get(step._reason, _R_OTHER)
        mode = step.mode
        code = MODE_CODES[mode] + 4 * reason
        if step.saturated1:
            code += _SAT1
        if step.saturated2:
            code += _SAT2
        report = self.report
        report[0] = self._status_base + code
        tau1 = step.torque1
        tau2 = step.torque2
        report[1] = tau1
        report[2] = tau2
        if mode == 'force':
            pack = self._pack
            layer = core.passivity
            report[3] = step.force_commanded_x
            report[4] = step.force_commanded_y
            report[5] = pack(step.force_rendered_x, step.force_rendered_y)
            report[6] = pack(layer.energy, layer.damping)
            report[7] = pack(step.penetration, layer.activations_per_second)
        else:
            report[3] = step.desired1
            report[4] = step.desired2
            report[5] = step.derivative1
            report[6] = step.derivative2
            report[7] = self._pack(step.integral1, step.integral2)
        out = self._torque
        out[0] = tau1
        out[1] = tau2
        return out

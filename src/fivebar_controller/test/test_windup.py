"""
Integral windup across gaps, force commands that expire, guards no parameter defeats (#12).

Core tests (no ROS): :class:`JointPid`'s gap rule, hold and restart; the controller's
not-applied rule (the effort the DAQ reports); the closed loop on the simulated device and
the DAQ's I/O core (fivebar_daq.io_loop.IoCore, the cycle fake_hardware_node runs) through a
3 s e-stop, a hardware outage (a gap in the stamps) and a 0.5 s stopped process; the law in
the loop process (ControllerLaw) with the node's hold and lease; force expiry and the mode
switch; and the parameter cases of the issue against today's spec.

Sizes: the thesis step (home -> THESIS_STEP_TARGET) is about 0.3 rad per joint; integrated for
3 s with Ki = 0.04 N·m/(rad·s) that is 0.036 N·m of integral torque, a third of the torque
limit: what the issue saw (0.038 N·m, 5.7 s to settle instead of 0.6 s).
"""

import math

from fivebar_controller import loop_law as L
from fivebar_controller.controller import APPLIED_THRESHOLD, FiveBarController
from fivebar_controller.haptic_setup import HapticSetup
from fivebar_controller.params import CONTROLLER_SPEC, HAPTIC_SPEC, node_spec
from fivebar_controller.pid import JointPid, PidConfig
from fivebar_daq.io_loop import IoCore
from fivebar_daq.sim_hardware import SimulatedHardware, SimulatedHardwareConfig
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.rig import HOME_ANGLES, JOINT_NAMES, THESIS_STEP_TARGET
from fivebar_parameters.spec import ParameterError
import numpy as np
import pytest

KIN = FiveBarKinematics()
VALUES = node_spec('position', True).defaults()
RATE = 200.0
PERIOD = 1.0 / RATE
#: The settling band of the closed-loop tests (end-effector error, m): 2 % of the thesis
#: step (metrics.SETTLE_BAND of 120 mm). Inside it the simulated device sticks (Coulomb
#: friction) until the integral breaks it loose, which is what the integral is for.
BAND = 0.02 * math.dist(KIN.forward(np.array(HOME_ANGLES)), THESIS_STEP_TARGET)


# ----------------------------------------------------------------------------- JointPid
class PidOut:
    """Where JointPid.update_into writes."""


def pid(**changes):
    """Return a one-joint PID with Ki = 1 (integral torque = integral) and the given changes."""
    return JointPid(PidConfig(kp=0.0, ki=1.0, kd=0.0, torque_limit=10.0, **changes), n=1)


def test_a_gap_in_the_stamps_is_not_integrated():
    p = pid(max_gap=0.025)
    for k in range(10):
        out = p.update([0.1], [0.0], k * PERIOD)
    before = out.integral[0]
    assert before == pytest.approx(9 * PERIOD * 0.1)
    out = p.update([0.1], [0.0], 9 * PERIOD + 5.0)  # a 5 s outage (hardware restart)
    assert out.integral[0] == before and not out.stepped  # nothing of the outage
    out = p.update([0.1], [0.0], 9 * PERIOD + 5.0 + PERIOD)  # then one period again
    assert out.integral[0] == pytest.approx(before + PERIOD * 0.1) and out.stepped
    # a step just inside the bound still integrates
    out = p.update([0.1], [0.0], 9 * PERIOD + 5.0 + PERIOD + 0.024)
    assert out.stepped and out.integral[0] == pytest.approx(before + (PERIOD + 0.024) * 0.1)


def test_the_thesis_law_has_no_gap_rule_and_update_into_agrees():
    thesis = pid()  # PidConfig's default: the thesis, max_gap = inf
    thesis.update([0.1], [0.0], 0.0)
    assert thesis.update([0.1], [0.0], 5.0).integral[0] == pytest.approx(0.5)
    a = JointPid(PidConfig(max_gap=0.025))
    b = JointPid(PidConfig(max_gap=0.025))
    out = PidOut()
    for t in (0.0, 0.005, 0.010, 3.0, 3.005, 3.010, 3.0105):
        ref = a.update([1.0, 0.5], [0.9, 0.45], t)
        b.update_into(out, 1.0, 0.5, 0.9, 0.45, t)
        assert (out.integral1, out.integral2) == tuple(ref.integral)
        assert (out.torque1, out.torque2) == tuple(ref.torque)


def test_hold_freezes_the_integral_and_resumes_with_one_period():
    p = pid(max_gap=0.025)
    for k in range(5):
        out = p.update([0.1], [0.0], k * PERIOD)
    frozen = out.integral[0]
    for k in range(5, 605):  # 3 s of an e-stop: the output is not applied
        out = p.update([0.1], [0.0], k * PERIOD, hold=True)
        assert out.integral[0] == frozen
    out = p.update([0.1], [0.0], 605 * PERIOD)  # applied again: one period's worth
    assert out.integral[0] == pytest.approx(frozen + PERIOD * 0.1)
    two = JointPid(PidConfig(max_gap=0.025))
    buf = PidOut()
    two.update_into(buf, 1.0, 1.0, 0.0, 0.0, 0.0)
    two.update_into(buf, 1.0, 1.0, 0.0, 0.0, PERIOD, hold=True)
    assert (buf.integral1, buf.integral2) == (0.0, 0.0)


def test_restart_keeps_the_integral_and_gives_no_derivative_kick():
    p = JointPid(PidConfig(kp=0.0, ki=1.0, kd=1.0, derivative_on='error', torque_limit=10.0),
                 n=1)
    p.update([0.1], [0.0], 0.0)
    p.update([0.1], [0.0], PERIOD)
    integral = p.integral[0]
    p.restart()
    out = p.update([0.5], [0.0], 10.0)  # after the restart the error jumped
    assert out.integral[0] == integral and out.derivative[0] == 0.0 and not out.stepped


# ----------------------------------------------------------------------------- controller
def controller(**changes):
    """Return the default core of the node spec, its target the thesis step."""
    core = FiveBarController.from_values({**VALUES, **changes})
    ok, why = core.set_target_point(THESIS_STEP_TARGET)
    assert ok, why
    return core


def test_the_effort_tells_whether_the_output_was_applied():
    core = controller()
    t = 0.0
    step = core.update(t, HOME_ANGLES, (0.0, 0.0), effort=(0.0, 0.0))
    assert not step.held  # the last command was zero: zero applied is what was asked
    torque = step.torque
    assert np.max(np.abs(torque)) > APPLIED_THRESHOLD
    integral = None
    for k in range(1, 600):  # the DAQ applies zero (e-stop): held
        step = core.update(k * PERIOD, HOME_ANGLES, (0.0, 0.0), effort=(0.0, 0.0))
        assert step.held and 'integral held' in step.reason
        integral = step.integral if integral is None else integral
        np.testing.assert_array_equal(step.integral, integral)
    # applied again (what the DAQ applied is the last command): integrates one period
    step = core.update(600 * PERIOD, HOME_ANGLES, (0.0, 0.0), effort=tuple(step.torque))
    assert not step.held and step.reason == ''
    np.testing.assert_allclose(step.integral, integral + PERIOD * step.error, rtol=1e-12)
    # clamped by the DAQ's own limit still counts as applied; no effort reported: applied
    assert not core.update(601 * PERIOD, HOME_ANGLES, (0.0, 0.0), effort=(0.01, 0.0)).held
    assert not core.update(602 * PERIOD, HOME_ANGLES, (0.0, 0.0)).held


def test_a_zero_torque_step_restarts_the_time_base():
    core = controller()
    core.update(0.0, HOME_ANGLES, (0.0, 0.0))
    step = core.update(PERIOD, HOME_ANGLES, (0.0, 0.0))
    integral = step.integral
    core.update(2 * PERIOD, (math.nan, 0.0))  # a NaN sample: zero torque
    step = core.update(2 * PERIOD + 0.02, HOME_ANGLES, (0.0, 0.0))  # within max_gap
    np.testing.assert_array_equal(step.integral, integral)  # nothing of the bad sample's time
    core.zero(HOME_ANGLES, reason='stale')  # the node's stale-state answer
    step = core.update(2 * PERIOD + 0.04, HOME_ANGLES, (0.0, 0.0))
    np.testing.assert_array_equal(step.integral, integral)


class Rig:
    """The simulated device under the DAQ's I/O core at 200 Hz, with a manual clock."""

    def __init__(self, **controller_changes):
        self.clock = 0.0
        self.hw = SimulatedHardware(SimulatedHardwareConfig(rate_hz=RATE,
                                                            initial_angles=HOME_ANGLES))
        self.io = IoCore(self.hw, rate_hz=RATE, torque_limit=0.1, clock=lambda: self.clock,
                         stamp=lambda: self.clock, joint_names=JOINT_NAMES)
        self.hw.configure()
        self.io.activate()
        self.core = controller(**controller_changes)
        self.t, self.error, self.integral, self.held = [], [], [], []

    def run(self, seconds, stamp_offset=0.0):
        """Cycle for ``seconds``; the controller answers each sample (one period of delay)."""
        for _ in range(int(round(seconds * RATE))):
            self.clock += PERIOD
            sample = self.io.cycle()
            step = self.core.update(self.clock + stamp_offset, sample.position,
                                    sample.velocity, sample.effort)
            self.io.submit(JOINT_NAMES, step.torque)
            self.t.append(self.clock)
            self.error.append(math.hypot(*step.cartesian_error))
            self.integral.append(step.integral.copy())
            self.held.append(step.held)

    def settling_time(self, since):
        """Return when the end-effector error entered BAND for good, from ``since`` (s)."""
        t, err = np.array(self.t), np.array(self.error)
        outside = np.nonzero((t >= since) & (err > BAND))[0]
        return (t[outside[-1]] + PERIOD - since) if outside.size else 0.0

    def close(self):
        """Stop the device."""
        self.io.deactivate()
        self.hw.close()


def test_after_a_3_s_estop_the_step_settles_as_a_normal_step():
    normal = Rig()
    normal.run(8.0)
    t_normal = normal.settling_time(0.0)
    normal.close()
    assert 0.2 < t_normal < 6.0, t_normal
    rig = Rig()
    rig.io.estop()  # e-stop latched before the step: the output is not applied
    rig.run(3.0)
    assert all(rig.held[5:])
    # rad·s: one period of the first sample, nothing of the 3 s (0.77 rad·s before the fix)
    assert np.max(np.abs(rig.integral[-1])) < 2 * PERIOD * 1.2
    rig.io.reset()
    released = rig.clock
    rig.run(8.0)
    t_after = rig.settling_time(released)
    rig.close()
    # the same step from the same rest: the same settling time within a few periods (before
    # the fix: 6.1 s instead of 4.2 s)
    assert t_after <= t_normal + 3 * PERIOD, (t_after, t_normal)


def test_a_hardware_outage_is_not_integrated_and_the_step_resumes():
    rig = Rig()
    rig.run(0.3)  # mid-step
    before = rig.integral[-1]
    rig.run(PERIOD, stamp_offset=5.0)  # the next sample comes 5 s later (a restart)
    np.testing.assert_array_equal(rig.integral[-1], before)
    rig.run(PERIOD, stamp_offset=5.0)
    assert np.max(np.abs(rig.integral[-1] - before)) < 2 * PERIOD * 1.2  # one period
    rig.run(8.0, stamp_offset=5.0)
    assert rig.error[-1] < BAND
    rig.close()


def test_a_stopped_hardware_node_for_half_a_second_winds_nothing_up():
    """SIGSTOP of the node: no samples for 0.5 s (a gap) or 0.5 s of zero effort (the loop)."""
    # the node stopped with its loop: the stamps jump by 0.5 s
    rig = Rig()
    rig.run(0.2)
    before = rig.integral[-1]
    rig.run(PERIOD, stamp_offset=0.5)
    np.testing.assert_array_equal(rig.integral[-1], before)
    rig.close()
    # the loop went on without the node (heartbeat expired: the outputs 0 V): zero effort
    rig = Rig()
    rig.run(0.2)
    before = rig.integral[-1]
    rig.io.estop()  # what the heartbeat expiry does to the outputs (0 V)
    rig.run(0.5)
    np.testing.assert_allclose(rig.integral[-1], before, atol=2 * PERIOD * 1.2)
    rig.io.reset()
    rig.run(8.0)
    assert rig.error[-1] < BAND
    rig.close()


# ----------------------------------------------------------------------------- the loop law
SLOTS = L.law_slots(VALUES)


def mailbox(**changes):
    """Return the law mailbox of an active node with a point target (what set_params gets)."""
    base = L.LawParams(epoch=1, active=True, settings=L.runtime_settings(VALUES),
                       settings_version=1, target_seq=1, target_kind=L.TARGET_POINT,
                       target_joints=tuple(KIN.solve_inverse(THESIS_STEP_TARGET).motor_angles),
                       target_point=THESIS_STEP_TARGET)
    values = L.encode_params(base.replace(**changes))
    return tuple(values + [0.0] * (SLOTS - len(values)))


def test_the_law_holds_the_integral_on_hold_and_when_its_lease_runs_out():
    law = L.ControllerLaw(**L.law_kwargs(VALUES))
    law.set_params(mailbox())
    q1, q2 = HOME_ANGLES
    t = 0.0
    law.compute(t, q1, q2, 0.0, 0.0)
    for k in range(1, 5):  # renewed every cycle: integrates
        law.set_params(mailbox(lease=k))
        law.compute(k * 1e-3, q1, q2, 0.0, 0.0)
    integral = law.core.pid.integral
    assert np.all(integral != 0.0)
    for k in range(5, 3005):  # 3 s e-stop: the node writes hold
        law.set_params(mailbox(lease=k, hold=True))
        law.compute(k * 1e-3, q1, q2, 0.0, 0.0)
        assert L.decode_report(law.report)['reason'] == L.REASONS[11]
    np.testing.assert_array_equal(law.core.pid.integral, integral)
    law.set_params(mailbox(lease=3005))
    law.compute(3.005, q1, q2, 0.0, 0.0)
    assert np.all(law.core.pid.integral != integral)
    integral = law.core.pid.integral
    # the node stopped (no mailbox): within max_gap it integrates, then it holds
    gap = VALUES['max_gap']
    k = 3006
    while k * 1e-3 - 3.005 <= gap:
        law.compute(k * 1e-3, q1, q2, 0.0, 0.0)
        k += 1
    held = law.core.pid.integral
    for j in range(k, k + 500):  # 0.5 s of a stopped node
        law.compute(j * 1e-3, q1, q2, 0.0, 0.0)
    np.testing.assert_array_equal(law.core.pid.integral, held)
    error = np.abs(np.array([law.step.error1, law.step.error2]))
    assert np.all(np.abs(held - integral) <= (gap + 2e-3) * error)  # max_gap at most


# ----------------------------------------------------------------------------- force commands
def force_controller(**changes):
    """Return a force-mode controller (no haptic effects) of the spec defaults."""
    return FiveBarController.from_values({**VALUES, 'mode': 'force', **changes})


def test_a_force_command_expires_after_its_timeout():
    core = force_controller(force_command_timeout=0.5)
    ok, why = core.set_force_command((0.2, 0.0))
    assert ok, why
    rendered = [core.update(k * PERIOD, HOME_ANGLES, (0.0, 0.0)).force_commanded[0]
                for k in range(200)]  # 1 s
    assert rendered[0] == 0.2 and rendered[100] == 0.2  # 0.5 s after the first cycle: still
    assert rendered[101] == 0.0 and rendered[-1] == 0.0  # then zero
    core.set_force_command((0.2, 0.0))  # a new (or repeated) command renews it
    assert core.update(1.0, HOME_ANGLES, (0.0, 0.0)).force_commanded[0] == 0.2
    assert CONTROLLER_SPEC['force_command_timeout'].default == 0.5
    for bad in (0.0, 1e308, math.inf, True):
        with pytest.raises(ParameterError):
            CONTROLLER_SPEC['force_command_timeout'].validate(bad)


def test_a_mode_switch_starts_from_zero_force():
    core = force_controller(mode='position')
    core.set_force_command((0.3, -0.1))  # sent in position mode
    core.update(0.0, HOME_ANGLES, (0.0, 0.0))
    core.set_mode('force')
    step = core.update(PERIOD, HOME_ANGLES, (0.0, 0.0))
    assert step.force_commanded == (0.0, 0.0) and np.all(step.torque == 0.0)
    core.set_force_command((0.3, -0.1))
    assert core.update(2 * PERIOD, HOME_ANGLES, (0.0, 0.0)).force_commanded == (0.3, -0.1)


def test_the_law_renews_a_repeated_force_command_and_zeroes_it_on_a_switch():
    values = {**VALUES, 'mode': 'force'}
    law = L.ControllerLaw(**L.law_kwargs(values))
    settings = L.runtime_settings(values)

    def box(**changes):
        params = L.LawParams(epoch=1, active=True, settings=settings, settings_version=1)
        out = L.encode_params(params.replace(**changes))
        return tuple(out + [0.0] * (SLOTS - len(out)))

    q1, q2 = HOME_ANGLES
    law.set_params(box(force=(0.2, 0.0), force_seq=1))
    law.compute(0.0, q1, q2, 0.0, 0.0)
    law.compute(0.6, q1, q2, 0.0, 0.0)  # expired (the lease is not the point here)
    assert law.step.force_commanded_x == 0.0
    law.set_params(box(force=(0.2, 0.0), force_seq=2))  # the same force again
    law.compute(0.61, q1, q2, 0.0, 0.0)
    assert law.step.force_commanded_x == 0.2
    law.set_params(box(force=(0.2, 0.0), force_seq=2,
                       settings={**settings, 'mode': 'position'}, settings_version=2))
    law.set_params(box(force=(0.2, 0.0), force_seq=2, settings=settings, settings_version=3))
    law.compute(0.62, q1, q2, 0.0, 0.0)
    assert law.step.force_commanded_x == 0.0  # the switches zeroed it


# ----------------------------------------------------------------------------- parameters
@pytest.mark.parametrize('name, value', [
    ('kp', 1e308), ('ki', 1e308), ('kd', 1e308), ('kaw', 1e308), ('switch_time', True),
    ('max_state_age', 1e308), ('control_rate_hz', 1e308),
    ('passivity.velocity_cutoff_hz', 1e308), ('max_gap', 1e308), ('max_gap', 0.0),
    ('control_rate_hz', 1e4), ('passivity.velocity_cutoff_hz', 5000.0)])
def test_the_issue_parameters_are_refused_by_the_spec(name, value):
    with pytest.raises(ParameterError, match=name.replace('.', r'\.')):
        node_spec().validate({name: value}, base=node_spec().defaults())


def test_a_rate_change_re_runs_the_passivity_check_of_an_accepted_wall():
    core = FiveBarController.from_values(VALUES)
    setup = HapticSetup.from_values(core.kinematics, VALUES)
    setup.apply(core, checked=setup.settings)
    wall = {'wall.enabled': True, 'wall.stiffness': 10.0, 'wall.damping': 0.02}
    parsed, why = setup.check(wall)
    assert parsed is not None, why
    setup.apply(core, wall, checked=parsed)
    parsed, why = setup.check({'control_rate_hz': 100.0})  # not passive at a slower loop
    assert parsed is None and 'wall stiffness 10 N/m' in why, why
    # the fastest accepted rate does not let a 1000 N/m wall through either
    parsed, why = setup.check({'control_rate_hz': HAPTIC_SPEC['control_rate_hz'].max,
                               'wall.stiffness': 1000.0})
    assert parsed is None and 'wall stiffness 1000' in why
    assert setup.settings['control_rate_hz'] == 200.0

"""The controller as the loop process' in-loop law: mailbox, report, equivalence (no ROS)."""

import gc
import json
import math
import pickle

from fivebar_controller import loop_law as L
from fivebar_controller.controller import FiveBarController, StepBuffer
from fivebar_controller.haptic_setup import HapticSetup
from fivebar_controller.params import HAPTIC_SPEC, node_spec
from fivebar_controller.pid import PidConfig
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.rig import HOME_ANGLES, THESIS_STEP_TARGET
import numpy as np
import pytest

KIN = FiveBarKinematics()
VALUES = node_spec('position', True).defaults()
SLOTS = L.law_slots(VALUES)
PERIOD = 1e-3


def mailbox(params, slots=SLOTS):
    """Return the mailbox tuple the loop hands to set_params (all slots, zero-padded)."""
    values = L.encode_params(params)
    assert len(values) <= slots
    return tuple(values + [0.0] * (slots - len(values)))


def active(**changes):
    """Return the params of an active node with the default settings (version 1)."""
    base = L.LawParams(epoch=1, active=True, settings=L.runtime_settings(VALUES),
                       settings_version=1)
    return base.replace(**changes)


def point_target(seq, point):
    """Return the target fields of a Cartesian target as the node sends them."""
    return dict(target_seq=seq, target_kind=L.TARGET_POINT,
                target_joints=tuple(float(v) for v in KIN.solve_inverse(point).motor_angles),
                target_point=tuple(float(v) for v in point))


def samples(n, start=HOME_ANGLES, goal=None, t0=10.0):
    """Return n (t, q1, q2, v1, v2) samples of a motion from start toward goal, 1 ms apart."""
    goal = KIN.inverse(THESIS_STEP_TARGET) if goal is None else goal
    out = []
    for k in range(n):
        t = t0 + k * PERIOD
        s = 1.0 - math.exp(-k * PERIOD / 3.0)
        wiggle = 2e-3 * math.sin(37.0 * k * PERIOD)
        q1 = start[0] + s * (goal[0] - start[0]) + wiggle
        q2 = start[1] + s * (goal[1] - start[1]) - wiggle
        ds = math.exp(-k * PERIOD / 3.0) / 3.0
        dw = 2e-3 * 37.0 * math.cos(37.0 * k * PERIOD)
        out.append((t, q1, q2, ds * (goal[0] - start[0]) + dw, ds * (goal[1] - start[1]) - dw))
    return out


# ----------------------------------------------------------------------------- encoding
def test_settings_round_trip_exactly():
    settings = L.runtime_settings({**VALUES, 'kp': 0.1 + 0.2, 'wall.normal': (0.6, -0.8),
                                   'mode': 'force', 'integral_limit': 1e4})
    blob = L.encode_settings(settings)
    assert all(0.0 <= v < 2.0 ** 48 and v == int(v) for v in blob[1:])
    values = [0.0] * L.HEADER_SLOTS
    values[0] = L.LAYOUT
    values[L.HEADER_SLOTS - 1:] = blob
    decoded = L.decode_settings(values)
    assert decoded == json.loads(json.dumps(settings)) and decoded['kp'] == 0.1 + 0.2
    assert decoded['wall.normal'] == [0.6, -0.8]


def test_params_round_trip_and_other_layouts_are_ignored():
    params = active(**point_target(7, THESIS_STEP_TARGET), force=(0.25, -1.5), epoch=3,
                    settings_version=12)
    decoded = L.decode_params(mailbox(params))
    assert decoded == params  # every header field (settings compare apart)
    assert decoded.settings == json.loads(json.dumps(params.settings))
    assert L.decode_params(mailbox(params), settings=False).settings is None
    inactive = L.LawParams(epoch=2)
    assert L.decode_params(mailbox(inactive)) == inactive
    assert L.decode_params(mailbox(inactive)).settings is None
    assert L.decode_params((0.0,) * SLOTS) is None  # never written
    assert L.decode_params((L.LAYOUT + 1.0,) + (0.0,) * (SLOTS - 1)) is None  # another layout
    assert L.decode_params((L.LAYOUT,) * 5) is None  # too short


def test_a_blob_that_does_not_fit_or_is_not_an_integer_is_refused():
    values = list(mailbox(active()))
    values[L.HEADER_SLOTS - 1] = 6.0 * SLOTS  # longer than the slots
    with pytest.raises(ValueError, match='does not fit'):
        L.decode_settings(values)
    values = list(mailbox(active()))
    values[L.HEADER_SLOTS] = 0.5
    with pytest.raises(ValueError, match='integer'):
        L.decode_settings(values)


def test_law_slots_hold_the_longest_settings_of_the_spec():
    # every number at the longest float repr, every choice at its longest name
    longest = -1.2345678901234567e-300
    assert len(repr(longest)) == 24
    worst = {}
    spec = node_spec('position', True)
    for name, value in VALUES.items():
        param = spec[name]
        if param.choices:
            worst[name] = max(param.choices, key=lambda c: len(json.dumps(c)))
        elif isinstance(value, bool):
            worst[name] = False
        elif isinstance(value, tuple):
            worst[name] = (longest,) * len(value)
        else:
            worst[name] = longest
    params = active(settings=L.runtime_settings(worst))
    assert len(L.encode_params(params)) <= SLOTS <= L.MAX_SLOTS


def test_float32_pairs_round_trip():
    for a, b in [(0.0, -0.0), (1e-3, -2.5), (123.456, 1e-30), (3e38, -3e38)]:
        packed = L.pack_pair(a, b)
        assert math.isfinite(packed)
        assert L.unpack_pair(packed) == pytest.approx((a, b), rel=1e-7)
    assert L.unpack_pair(L.pack_pair(0.5, 0.25)) == (0.5, 0.25)  # exact in float32


def test_status_round_trip():
    status = float(1 + 4 * 6 + 64 + 256 + 512 * 123456789)
    assert L.unpack_status(status) == ('position', 6, True, False, True, 123456789)


def test_kwargs_are_picklable_and_build_the_law():
    kwargs = pickle.loads(pickle.dumps(L.law_kwargs(VALUES)))
    law = L.ControllerLaw(**kwargs)
    assert law.core.mode == 'position' and law.core.pid.config.kp == VALUES['kp']
    with pytest.raises(ValueError):
        L.ControllerLaw(**L.law_kwargs({**VALUES, 'torque_limit': 1e3}))


# ----------------------------------------------------------------------------- the law
def make_pair(values=VALUES):
    """Return (law, reference controller) built from the same node values."""
    law = L.ControllerLaw(**L.law_kwargs(values))
    ref = FiveBarController.from_values(values)
    setup = HapticSetup.from_values(ref.kinematics, values)
    setup.apply(ref, checked=setup.settings)
    return law, ref, setup


def test_off_until_active_then_one_zero_after_deactivation():
    law = L.ControllerLaw(**L.law_kwargs(VALUES))
    t, q1, q2, v1, v2 = samples(1)[0]
    assert law.compute(t, q1, q2, v1, v2) is None  # never activated: no command
    law.set_params((0.0,) * SLOTS)  # the loop's first call, nothing written yet
    assert law.compute(t, q1, q2, v1, v2) is None
    assert L.decode_report(law.report)['mode'] == 'off'
    law.set_params(mailbox(active(**point_target(1, THESIS_STEP_TARGET))))
    assert all(abs(v) > 0.0 for v in law.compute(t, q1, q2, v1, v2))
    law.set_params(mailbox(active(active=False, **point_target(1, THESIS_STEP_TARGET))))
    assert list(law.compute(t + PERIOD, q1, q2, v1, v2)) == [0.0, 0.0]  # one zero answer
    assert law.compute(t + 2 * PERIOD, q1, q2, v1, v2) is None  # then the watchdog decides
    report = L.decode_report(law.report)
    assert report['mode'] == 'off' and report['torque'] == (0.0, 0.0)
    assert report['reason'] == L.REASONS[9]
    # activated again (a new epoch, the node cleared its target): from scratch
    law.set_params(mailbox(active(epoch=2, target_seq=2)))
    assert list(law.compute(t + 3 * PERIOD, q1, q2, v1, v2)) == [0.0, 0.0]
    report = L.decode_report(law.report)
    assert report['mode'] == 'position' and 'no target' in report['reason']
    assert report['target_seq'] == 2 and math.isnan(report['desired'][0])


def run_both(law, ref, params, chunk):
    """Feed one chunk of samples to both; return the law's reports and the reference steps."""
    law.set_params(mailbox(params))
    reports, steps = [], []
    for k, (t, q1, q2, v1, v2) in enumerate(chunk):
        if k and not k % 10:
            law.set_params(mailbox(params))  # the node's lease renewal (LEASE_PERIOD)
        out = law.compute(t, q1, q2, v1, v2)
        step = ref.update(t, (q1, q2), (v1, v2))
        assert out[0] == step.torque[0] and out[1] == step.torque[1], (t, out, step.torque)
        reports.append(L.decode_report(law.report))
        steps.append(step)
    return reports, steps


def check_position(reports, steps, seq):
    for r, s in zip(reports, steps):
        assert r['mode'] == s.mode == 'position' and r['target_seq'] == seq
        assert r['torque'] == tuple(s.torque)
        np.testing.assert_array_equal(r['desired'], s.desired)
        np.testing.assert_array_equal(r['derivative'], s.derivative)
        np.testing.assert_allclose(r['integral'], s.integral, rtol=1e-7, atol=1e-30)
        assert r['saturated'] == tuple(bool(v) for v in s.saturated)


def test_law_gives_the_torques_of_update_over_targets_gains_and_modes():
    law, ref, setup = make_pair()
    data = samples(3000)
    params = active()
    # no target
    reports, steps = run_both(law, ref, params, data[:100])
    assert all(r['reason'] == L.REASONS[2] and r['torque'] == (0.0, 0.0) for r in reports)
    # the thesis step (Cartesian target: the node's IK, the law's own set_target_point)
    params = params.replace(**point_target(1, THESIS_STEP_TARGET))
    assert ref.set_target_point(THESIS_STEP_TARGET)[0]
    reports, steps = run_both(law, ref, params, data[100:900])
    check_position(reports, steps, 1)
    assert any(r['integral'][0] != 0.0 for r in reports)
    # gains at runtime (the integral is kept), thesis derivative, a filter
    values = {**VALUES, 'kp': 0.2, 'ki': 0.0, 'kd': 0.02, 'derivative_on': 'error',
              'derivative_filter_tau': 0.005}
    params = params.replace(settings=L.runtime_settings(values), settings_version=2)
    ref.set_pid_config(PidConfig.from_values(values, ref.torque_limit))
    reports, steps = run_both(law, ref, params, data[900:1400])
    check_position(reports, steps, 1)
    assert any(any(r['saturated']) for r in reports)  # 0.2 N·m/rad reaches the clamp
    # a joint target, then a minimum-jerk Cartesian target
    goal = tuple(KIN.inverse((0.03, 0.12)).tolist())
    params = params.replace(target_seq=2, target_kind=L.TARGET_JOINTS, target_joints=goal,
                            target_point=(math.nan, math.nan))
    assert ref.set_target_joints(goal)[0]
    reports, steps = run_both(law, ref, params, data[1400:1700])
    check_position(reports, steps, 2)
    values = {**values, 'approach': 'min_jerk', 'approach_speed': 0.1}
    params = params.replace(settings=L.runtime_settings(values), settings_version=3)
    ref.set_approach('min_jerk', 0.1)
    reports, steps = run_both(law, ref, params, data[1700:1701])
    params = params.replace(**point_target(3, (0.05, 0.11)))
    assert ref.set_target_point((0.05, 0.11))[0]
    reports, steps = run_both(law, ref, params, data[1701:2000])
    check_position(reports, steps, 3)
    assert len({r['desired'] for r in reports}) > 100  # a path, not a step
    # force mode with a wall, a commanded force, the cross-fade
    values = {**values, 'mode': 'force', 'wall.enabled': True, 'wall.offset': 0.16,
              'wall.stiffness': 50.0}
    params = params.replace(settings=L.runtime_settings(values), settings_version=4,
                            force=(0.1, -0.3))
    haptic = {k: values[k] for k in ('wall.enabled', 'wall.offset', 'wall.stiffness')}
    setup.apply(ref, haptic, checked=HapticSetup.parse(HAPTIC_SPEC.validate(
        haptic, base=setup.values)))
    ref.set_mode('force')
    assert ref.set_force_command((0.1, -0.3))[0]
    reports, steps = run_both(law, ref, params, data[2000:3000])
    for r, s in zip(reports, steps):
        assert r['mode'] == s.mode == 'force'
        # rendered force and penetration travel as float32 (beside the passivity values)
        assert r['force_commanded'] == s.force_commanded
        assert r['force_rendered'] == pytest.approx(s.force_rendered, rel=1e-6, abs=1e-30)
        assert r['penetration'] == pytest.approx(s.penetration, rel=1e-6, abs=1e-30)
    assert any(r['penetration'] > 0.0 for r in reports)
    assert law.param_errors == 0, law.param_error


def test_a_mailbox_that_cannot_be_applied_is_flagged_and_never_raises():
    law, ref, _ = make_pair()
    t, q1, q2, v1, v2 = samples(1)[0]
    law.set_params(mailbox(active(**point_target(1, THESIS_STEP_TARGET))))
    before = law.compute(t, q1, q2, v1, v2)[:]
    far = (1.0, 1.0)  # out of reach: refused, the previous target stays
    law.set_params(mailbox(active(target_seq=2, target_kind=L.TARGET_POINT,
                                  target_joints=(0.0, 0.0), target_point=far)))
    assert law.param_errors == 1 and 'target refused' in law.param_error
    law.compute(t, q1, q2, v1, v2)
    report = L.decode_report(law.report)
    assert report['params_error']
    goal = KIN.solve_inverse(THESIS_STEP_TARGET).motor_angles
    assert report['desired'] == tuple(float(v) for v in goal)
    assert before == [report['torque'][0], report['torque'][1]]
    broken = list(mailbox(active(settings_version=5)))
    broken[L.HEADER_SLOTS] = -1.0
    law.set_params(tuple(broken))
    assert law.param_errors == 2 and 'integer' in law.param_error
    law.set_params(mailbox(active(settings=L.runtime_settings({**VALUES, 'kp': -1.0}),
                                  settings_version=6)))
    assert law.param_errors == 3 and law.core.pid.config.kp == VALUES['kp']
    law.set_params(mailbox(active(**point_target(3, THESIS_STEP_TARGET),
                                  settings_version=6)))
    law.compute(t, q1, q2, v1, v2)
    assert not L.decode_report(law.report)['params_error']  # cleared by a good mailbox


def test_compute_allocates_no_container_beyond_update_into():
    law, ref, _ = make_pair()
    params = active(**point_target(1, THESIS_STEP_TARGET))
    law.set_params(mailbox(params))
    assert ref.set_target_point(THESIS_STEP_TARGET)[0]
    data = samples(2000)
    step = StepBuffer()
    for t, q1, q2, v1, v2 in data[:100]:  # warm both up
        law.compute(t, q1, q2, v1, v2)
        ref.update_into(step, t, q1, q2, v1, v2)

    def containers(fn):
        gc.collect()
        gc.disable()
        try:
            before = gc.get_count()[0]
            for t, q1, q2, v1, v2 in data[100:1100]:
                fn(t, q1, q2, v1, v2)
            return gc.get_count()[0] - before
        finally:
            gc.enable()

    def core(t, q1, q2, v1, v2):
        ref.update_into(step, t, q1, q2, v1, v2)

    assert containers(law.compute) <= containers(core)

"""Controller core: modes, targets, bad samples, bumpless switching, haptic settings (no ROS)."""

import dis
import gc
import math
import os
import sys
import tracemalloc

import fivebar_controller
from fivebar_controller import stability
from fivebar_controller.controller import _PointInverse, FiveBarController, StepBuffer
from fivebar_controller.force import FrictionModel
from fivebar_controller.haptic_setup import HapticSetup
from fivebar_controller.haptics import VirtualWall
from fivebar_controller.params import node_spec
from fivebar_controller.pid import PidConfig
from fivebar_dynamics.plant import FiveBarPlant, PlantParams
import fivebar_kinematics
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.params import RIG_SPEC
from fivebar_kinematics.rig import HOME_ANGLES, THESIS_STEP_TARGET, TORQUE_LIMIT
import numpy as np
import pytest
import yaml

KIN = FiveBarKinematics()
HOME = np.array(HOME_ANGLES)


def make(**kwargs):
    return FiveBarController(KIN, **kwargs)


def test_no_target_gives_zero_torque():
    c = make()
    step = c.update(0.0, HOME, [0.0, 0.0])
    assert np.all(step.torque == 0.0)
    assert 'no target' in step.reason


@pytest.mark.parametrize('q', [[math.nan, 1.0], [1.0, math.inf], [1.0], [1, 2, 3]])
def test_bad_samples_give_zero_torque(q):
    c = make()
    assert c.set_target_point(THESIS_STEP_TARGET)[0]
    c.update(0.0, HOME)
    step = c.update(0.005, q)
    assert np.all(step.torque == 0.0) and step.reason


def test_step_target_pushes_toward_ik_solution():
    c = make()
    ok, why = c.set_target_point(THESIS_STEP_TARGET)
    assert ok, why
    step = c.update(0.0, HOME, [0.0, 0.0])
    # theta1 must grow to 155.86 deg, theta2 shrink to 24.14 deg.
    assert step.torque[0] > 0 > step.torque[1]
    np.testing.assert_allclose(np.degrees(step.desired), [155.857, 24.143], atol=1e-2)
    assert np.all(np.abs(step.torque) <= TORQUE_LIMIT)
    np.testing.assert_allclose(step.end_effector, [0.04, 0.19314], atol=1e-5)
    assert step.cartesian_error[1] == pytest.approx(0.0731 - 0.19314, abs=1e-4)


def test_unreachable_target_is_refused_and_previous_kept():
    c = make()
    assert c.set_target_point(THESIS_STEP_TARGET)[0]
    before = c.target_joints
    ok, why = c.set_target_point((0.04, 0.5))
    assert not ok and 'reach' in why
    np.testing.assert_array_equal(c.target_joints, before)
    ok, why = c.set_target_joints([math.nan, 0.0])
    assert not ok and 'finite' in why
    np.testing.assert_array_equal(c.target_joints, before)


def test_torque_limit_cannot_exceed_voltage_clamp():
    with pytest.raises(ValueError, match='clamp'):
        make(torque_limit=0.2)
    c = make(torque_limit=0.05, pid_config=PidConfig(kp=10.0))
    c.set_target_point(THESIS_STEP_TARGET)
    step = c.update(0.0, HOME)
    assert np.all(np.abs(step.torque) <= 0.05 + 1e-15)
    assert np.all(step.saturated)


def test_min_jerk_path_starts_at_current_position():
    c = make(approach='min_jerk', approach_speed=0.05)
    c.update(0.0, HOME)
    c.set_target_point(THESIS_STEP_TARGET)
    step = c.update(0.005, HOME)
    # The desired angles start at home (no step) and end at the IK solution.
    assert np.max(np.abs(step.desired - HOME)) < math.radians(1.0)
    late = c.update(100.0, HOME)
    np.testing.assert_allclose(late.desired, KIN.inverse(THESIS_STEP_TARGET), atol=1e-9)


def test_mode_switch_is_bumpless():
    c = make(switch_time=0.1)
    c.set_target_point(THESIS_STEP_TARGET)
    t = 0.0
    last = c.update(t, HOME).torque
    c.set_mode('force')
    c.set_force_command([0.0, 1.0])
    steps = []
    for _ in range(40):
        t += 0.005
        steps.append(c.update(t, HOME).torque)
    jumps = np.abs(np.diff(np.vstack([last] + steps), axis=0))
    assert np.max(jumps) <= np.max(np.abs(last - steps[-1])) * 0.005 / 0.1 * 1.5
    np.testing.assert_allclose(steps[-1], KIN.joint_torque(HOME, [0.0, 1.0]), atol=1e-12)


def test_force_mode_renders_wall_and_nan_force_is_zero():
    c = make(mode='force', switch_time=0.0)
    q = HOME
    y = float(KIN.forward(q)[1])
    c.scene.add(VirtualWall(normal=(0.0, -1.0), offset=-(y - 0.002), stiffness=500.0,
                            name='wall'))
    step = c.update(0.0, q)
    assert step.penetration == pytest.approx(0.002, rel=1e-9)
    assert step.force_rendered[1] == pytest.approx(-1.0, rel=1e-6)
    ok, _ = c.set_force_command([math.nan, 0.0])
    assert not ok
    np.testing.assert_array_equal(c.force_command, [0.0, 0.0])


# ---------------------------------------------------------------------- haptic settings
def _setup(**plant):
    return HapticSetup(KIN, PlantParams(**plant))


def _bound(setup, effect, settings=None):
    """Return the largest passive stiffness of an effect's damping under the setup's rule."""
    s = settings or setup.settings
    rate = s['control_rate_hz']
    alpha = stability.velocity_filter_alpha(s['passivity.velocity_cutoff_hz'], rate)
    keep = 1.0 - s['compensation.friction']
    if effect == 'wall':
        b, _ = stability.wall_device_damping(KIN, keep * setup.joint_damping, s['wall.normal'],
                                             s['wall.offset'], depth=s['passivity.wall_depth'])
    else:
        b = keep * setup.isotropic_damping()
    return stability.max_passive_stiffness(1.0 / rate, b, s[f'{effect}.damping'],
                                           s['passivity.delay_samples'], alpha)


def test_haptic_defaults_sit_at_most_at_sixty_percent_of_the_bound_at_200_hz():
    setup = _setup()
    c = make(mode='force')
    setup.apply(c)
    assert setup.settings['control_rate_hz'] == 200.0
    for effect in ('spring', 'wall', 'boundary'):
        k = setup.settings[f'{effect}.stiffness']
        assert 0.0 < k <= 0.6 * _bound(setup, effect), effect
    assert c.scene.names == ['spring', 'wall', 'boundary', 'viscous']
    assert not any(e.enabled for e in c.scene)  # force mode starts transparent
    step = c.update(0.0, HOME, [0.0, 0.0])
    assert np.all(step.torque == 0.0)


def test_wall_damping_is_stabilitys_wall_device_damping():
    setup = _setup()
    for normal, offset, depth in (((0.0, 1.0), 0.17, 0.03), ((1.0, 0.0), 0.02, 0.005),
                                  ((0.6, 0.8), 0.1, 0.01), ((0.0, -1.0), -0.18, 0.02),
                                  ((0.0, 1.0), 0.5, 0.03)):
        expected, _ = stability.wall_device_damping(KIN, setup.joint_damping, normal, offset,
                                                    depth=depth)
        assert setup.wall_damping(normal, offset, depth) == expected


@pytest.mark.parametrize('stiffness,damping,offset,rate', [
    (10.0, 0.02, 0.17, 200.0), (15.0, 0.02, 0.17, 200.0), (16.0, 0.02, 0.17, 200.0),
    (8.0, 0.0, 0.12, 200.0), (12.0, 0.0, 0.12, 200.0), (60.0, 0.02, 0.17, 1000.0),
    (90.0, 0.02, 0.17, 1000.0), (5.0, 0.3, 0.17, 200.0)])
def test_wall_refusal_rule_is_check_wall_with_delay_and_filter(stiffness, damping, offset,
                                                               rate):
    setup = _setup()
    change = {'wall.stiffness': stiffness, 'wall.damping': damping, 'wall.offset': offset,
              'control_rate_hz': rate}
    parsed, why = setup.check(change)
    b, _ = stability.wall_device_damping(KIN, setup.joint_damping, (0.0, 1.0), offset,
                                         depth=0.03)
    ok, reason = stability.check_wall(stiffness, damping, rate, b, delay_samples=1,
                                      velocity_alpha=stability.velocity_filter_alpha(20, rate))
    assert (parsed is not None) == ok, (why, reason)
    if not ok:
        assert reason in why and 'wall stiffness' in why


def test_refused_change_changes_nothing():
    setup = _setup()
    c = make(mode='force')
    setup.apply(c, {'wall.enabled': True})
    before_values, before_wall = dict(setup.values), c.scene['wall'].params()
    with pytest.raises(ValueError, match='passivity bound'):
        setup.apply(c, {'wall.stiffness': 100.0, 'wall.offset': 0.1})
    for bad in ({'wall.normal': [0.0, 0.0]}, {'wall.normal': [1.0]},
                {'wall.damping': -1.0}, {'spring.anchor': [math.nan, 0.1]},
                {'compensation.gravity': 1.5}, {'compensation.friction': -0.1},
                {'singularity_policy': 'ignore'}, {'control_rate_hz': 0.0},
                {'passivity.delay_samples': -1}, {'passivity.delay_samples': 1.5},
                {'wall.enabled': 1}, {'spring.stiffness': True}, {'nonsense': 1.0},
                {'boundary.margin': math.inf}):
        parsed, why = setup.check(bad)
        assert parsed is None and why, bad
        with pytest.raises(ValueError):
            setup.apply(c, bad)
    assert setup.values == before_values
    assert c.scene['wall'].params() == before_wall


def test_friction_compensation_and_rate_rescale_the_bound():
    setup = _setup()
    k = 0.8 * _bound(setup, 'wall')
    assert setup.check({'wall.stiffness': k})[0] is not None
    # compensating half the friction halves the damping the wall relies on
    parsed, why = setup.check({'wall.stiffness': k, 'compensation.friction': 0.5})
    assert parsed is None and 'compensation.friction 0.5' in why
    # all friction compensated: nothing with stiffness or damping is passive any more ...
    assert setup.check({'compensation.friction': 1.0})[0] is None
    # ... unless every effect is zero
    zero = {f'{e}.{p}': 0.0 for e in ('spring', 'wall', 'boundary')
            for p in ('stiffness', 'damping')}
    assert setup.check({**zero, 'compensation.friction': 1.0})[0] is not None
    # five times the rate: about five times the stiffness
    assert setup.check({'wall.stiffness': 4.0 * _bound(setup, 'wall')})[0] is None
    assert setup.check({'wall.stiffness': 4.0 * _bound(setup, 'wall'),
                        'control_rate_hz': 1000.0})[0] is not None
    # a wall outside the workspace can never be touched: any stiffness
    assert setup.check({'wall.offset': 0.5, 'wall.stiffness': 1e4})[0] is not None


def test_apply_sets_effects_policy_and_normalises_the_normal():
    setup = _setup()
    c = make(mode='force', switch_time=0.0)
    setup.apply(c, {'wall.enabled': True, 'wall.normal': [0.0, 2.0], 'wall.offset': 0.196,
                    'wall.stiffness': 10.0, 'wall.damping': 0.0,
                    'singularity_policy': 'refuse'})
    assert c.scene['wall'].normal == (0.0, 1.0)
    assert c.force.singularity_policy == 'refuse'
    y = float(KIN.forward(HOME)[1])
    step = c.update(0.0, HOME, [0.0, 0.0])
    assert step.penetration == pytest.approx(0.196 - y)
    np.testing.assert_allclose(step.force_rendered, [0.0, 10.0 * (0.196 - y)], rtol=1e-9)
    np.testing.assert_allclose(step.torque, KIN.joint_torque(HOME, step.force_rendered),
                               rtol=1e-9)


def test_gravity_and_friction_feedforward_from_the_plant_parameters():
    params = dict(gravity_direction=(0.0, -1.0))
    setup = _setup(**params)
    plant = FiveBarPlant(PlantParams(**params))
    c = make(mode='force', switch_time=0.0)
    q = np.radians([110.0, 60.0])
    setup.apply(c)
    assert np.all(c.update(0.0, q, [0.0, 0.0]).torque == 0.0)  # gains 0 by default
    setup.apply(c, {'compensation.gravity': 1.0})
    np.testing.assert_allclose(c.update(0.01, q, [0.0, 0.0]).torque, plant.gravity_torque(q),
                               rtol=1e-12, atol=1e-15)
    setup.apply(c, {'compensation.gravity': 0.0, 'compensation.friction': 0.5,
                    'wall.stiffness': 3.0})  # half the damping: the default wall no longer fits
    qd = np.array([0.5, -0.2])
    friction = FrictionModel.from_params(PlantParams(**params)).friction_torque(qd)
    np.testing.assert_allclose(c.update(0.02, q, qd).torque, 0.5 * friction, rtol=1e-12)
    assert np.all(np.abs(friction) > 0)


# ---------------------------------------------------------------------- the nodes' specs
CONFIG = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'config')


def test_every_number_of_the_spec_has_a_finite_physical_range():
    spec = node_spec('position', inprocess=True)
    for p in spec:
        if p.numeric and p.choices is None:
            assert math.isfinite(p.min) and math.isfinite(p.max), p.name
    assert math.isfinite(spec['integral_limit'].default)
    for name, bad in (('kp', 1e308), ('ki', -1.0), ('kd', math.inf), ('kaw', 1e9),
                      ('integral_limit', math.inf), ('max_state_age', 0.0),
                      ('max_state_age', 10.0), ('control_rate_hz', 0.0),
                      ('control_rate_hz', 1e9), ('passivity.velocity_cutoff_hz', 0.0),
                      ('passivity.velocity_cutoff_hz', 1e9), ('approach_speed', 0.0),
                      ('state_decimation', 0), ('mode', 'hover'), ('wall.normal', [0.0, 0.0]),
                      ('torque_limit', 0.2)):
        with pytest.raises(ValueError, match=name.split('.')[0]):
            spec.validate({name: bad})


def test_from_values_builds_the_spec_defaults():
    values = node_spec().validate({})
    c = FiveBarController.from_values(values)
    cfg = c.pid.config
    assert (cfg.kp, cfg.ki, cfg.kd) == (values['kp'], values['ki'], values['kd'])
    assert (cfg.derivative_on, cfg.anti_windup) == ('measurement', 'conditional')
    assert cfg.integral_limit == values['integral_limit']
    assert c.torque_limit == TORQUE_LIMIT == cfg.torque_limit
    assert (c.mode, c.approach, c.switch_time) == ('position', 'step', 0.1)
    assert c.kinematics.geometry == KIN.geometry
    assert FiveBarController.from_values(node_spec('force').validate({})).mode == 'force'


def test_voltage_and_torque_limit_come_from_the_rig_parameters():
    # a lower gain lets more torque through the same clamp: 9.5 V / 50 V/(N·m) = 0.19 N·m
    values = node_spec().validate({'volts_per_nm': 50.0, 'voltage_limit': 9.0,
                                   'torque_limit': 0.15, 'kp': 10.0})
    c = FiveBarController.from_values(values)
    assert c.torque_limit == 0.15
    assert c.set_target_point(THESIS_STEP_TARGET)[0]
    step = c.update(0.0, HOME)
    assert np.max(np.abs(step.torque)) == pytest.approx(0.15)
    np.testing.assert_allclose(step.voltage, np.clip(50.0 * step.torque, -9.0, 9.0))
    assert np.max(np.abs(c.zero().voltage)) == 0.0
    with pytest.raises(ValueError, match='clamp'):
        c.set_torque_limit(0.19)  # 9.0 V / 50 V/(N·m) = 0.18 N·m
    assert c.torque_limit == 0.15


def test_haptic_setup_from_values_refuses_a_start_value_outside_the_bound():
    values = node_spec('force').validate({'wall.stiffness': 500.0})
    with pytest.raises(ValueError, match='passivity bound'):
        HapticSetup.from_values(KIN, values)
    values = node_spec('force').validate({'plant.viscous_friction': [0.004, 0.004],
                                          'wall.stiffness': 40.0})
    setup = HapticSetup.from_values(KIN, values)  # five times the damping: five times K
    np.testing.assert_array_equal(setup.joint_damping, [0.004, 0.004])
    assert setup.settings['wall.stiffness'] == 40.0


@pytest.mark.parametrize('name', ['pid_controller.yaml', 'thesis_exact.yaml',
                                  'haptic_loop.yaml'])
def test_config_files_are_valid_against_the_spec_and_retype_no_rig_value(name):
    with open(os.path.join(CONFIG, name), encoding='utf-8') as stream:
        values = yaml.safe_load(stream)['/**']['ros__parameters']
    spec = node_spec(inprocess=True)
    daq = ({'rate_hz', 'wait_strategy', 'spin_us'} if name == 'haptic_loop.yaml'
           else set())  # the DAQ node's (fivebar_daq.params.LOOP_SPEC)
    assert set(values) - set(spec.names) == daq
    assert not set(values) & set(RIG_SPEC.names)
    spec.validate({k: v for k, v in values.items() if k not in daq})


# ---------------------------------------------------------------------- the float entry
STEP_FIELDS = ('mode', 'torque', 'measured', 'velocity', 'desired', 'error', 'integral',
               'derivative', 'saturated', 'target', 'end_effector', 'cartesian_error',
               'force_commanded', 'force_rendered', 'penetration', 'reason', 'volts_per_nm',
               'voltage_limit')


def _same(a, b):
    """Return True if two step values are equal bit for bit (NaN equal to NaN)."""
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.shape == b.shape and a.dtype == b.dtype
                and np.array_equal(a, b, equal_nan=a.dtype.kind == 'f'))
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float):
        return type(b) is float and (a == b or (math.isnan(a) and math.isnan(b)))
    return type(a) is type(b) and a == b


def _assert_step_types(step):
    for name in ('torque', 'measured', 'velocity', 'desired', 'error', 'integral',
                 'derivative'):
        value = getattr(step, name)
        assert isinstance(value, np.ndarray) and value.shape == (2,), name
        assert value.dtype == np.float64, name
    assert step.saturated.dtype == np.bool_ and step.saturated.shape == (2,)
    for name in ('target', 'end_effector', 'cartesian_error', 'force_commanded',
                 'force_rendered'):
        value = getattr(step, name)
        assert isinstance(value, tuple) and len(value) == 2, name
        assert all(type(v) is float for v in value), name
    assert type(step.penetration) is float and isinstance(step.reason, str)
    assert step.mode in ('idle', 'position', 'force')


def _samples(rng, n, sigma=0.01, bad=0.05):
    """Yield (t, q, qd) for update and (t, q1, q2, v1, v2) for update_into: a random walk."""
    q = np.array(HOME)
    t = 0.0
    for _ in range(n):
        q = q + rng.normal(0.0, sigma, 2)
        qd = rng.normal(0.0, 1.0, 2)
        t += 1e-3 * rng.uniform(0.5, 1.5)
        sample = (t, q.copy(), qd)
        if rng.uniform() < bad:
            kind = int(rng.integers(0, 9))
            sample = [(t, np.array([math.nan, q[1]]), qd), (t, q, np.array([math.inf, 0.0])),
                      (t, q, None), (t, np.array([math.pi, 0.0]), qd),  # does not assemble
                      (t - 0.01, q, qd), (math.nan, q, qd), (t, np.array([q[0]]), qd),
                      (t, np.radians([60.0, 120.0]), qd),  # distal links collinear
                      (t, np.radians([60.0, 120.0]) + rng.normal(0.0, 0.02, 2), qd)][kind]
        t_s, q_s, qd_s = sample
        floats = (t_s, *(q_s.tolist() if q_s.shape == (2,) else (math.nan, math.nan)),
                  *(qd_s.tolist() if qd_s is not None else (math.nan, math.nan)))
        yield sample, floats


def _scenario(name):
    """Return (controller factory, {cycle: action(controller)}) of a named scenario."""
    rng = np.random.default_rng(sum(map(ord, name)))
    actions = {}
    if name.startswith('position'):
        overrides = {'position_thesis': dict(derivative_on='error', anti_windup='none'),
                     'position_filter': dict(derivative_filter_tau=0.005, kp=2.0,
                                             anti_windup='back_calculation',
                                             integral_limit=0.05),
                     'position_min_jerk': dict(approach='min_jerk', approach_speed=0.05)}
        over = overrides.get(name, {})

        def factory():
            c = FiveBarController.from_values(node_spec().validate(over), KIN)
            c.update(0.0, HOME, [0.0, 0.0])
            c.set_target_point(THESIS_STEP_TARGET)
            return c
        actions[900] = lambda c: c.set_target_point((0.02, 0.15))
        actions[1500] = lambda c: c.set_target_joints(np.radians([120.0, 60.0]))
        actions[2100] = lambda c: c.set_target_point((0.05, 0.12))
        actions[2400] = lambda c: c.set_pid_config(PidConfig(kp=0.5, anti_windup='conditional'))
        actions[2600] = lambda c: c.set_torque_limit(0.05)
        return factory, actions
    effects = {'force_spring': {'spring.enabled': True},
               'force_wall': {'wall.enabled': True, 'wall.offset': 0.19},
               'force_boundary': {'boundary.enabled': True, 'boundary.margin': 0.02},
               'force_viscous': {'viscous.damping': 0.002},
               'force_refuse': {'wall.enabled': True, 'wall.offset': 0.19,
                                'singularity_policy': 'refuse'},
               'force_all': {'spring.enabled': True, 'wall.enabled': True,
                             'boundary.enabled': True, 'viscous.damping': 0.001,
                             'compensation.friction': 0.1, 'wall.stiffness': 5.0},
               'switching': {'spring.enabled': True, 'wall.enabled': True,
                             'wall.offset': 0.19}}[name]
    plant = PlantParams(gravity_direction=(0.0, -1.0)) if name == 'force_all' else None

    def factory():
        spec = node_spec('force' if name != 'switching' else 'position')
        c = FiveBarController.from_values(spec.validate({'switch_time': 0.05}), KIN)
        HapticSetup(KIN, plant).apply(c, effects)
        c.set_force_command((0.3, -0.2))
        c.set_target_point(THESIS_STEP_TARGET)
        return c
    actions[1000] = lambda c: c.set_force_command((5.0, 5.0))  # saturates
    actions[2000] = lambda c: c.set_force_command((0.0, 0.1))
    if name == 'force_all':
        actions[1500] = lambda c: HapticSetup(KIN, plant).apply(
            c, {'compensation.gravity': 1.0, 'compensation.friction': 0.5,
                'wall.stiffness': 3.0, 'spring.enabled': False})
    if name == 'switching':
        for k in range(100, 3000, 350):
            actions[k] = (lambda mode: lambda c: c.set_mode(mode))(
                ['force', 'position', 'idle'][(k // 350) % 3])
        actions[1700] = lambda c: c.reset()
        actions[1800] = lambda c: c.set_target_point((0.03, 0.1))
        actions[2500] = lambda c: c.set_switch_time(0.0)
    for k in rng.integers(0, 3000, 8).tolist():
        actions.setdefault(k, 'zero')  # a stale sample: zero() / zero_into()
    return factory, actions


@pytest.mark.parametrize('name', ['position_default', 'position_thesis', 'position_filter',
                                  'position_min_jerk', 'force_spring', 'force_wall',
                                  'force_boundary', 'force_viscous', 'force_refuse', 'force_all',
                                  'switching'])
def test_update_into_and_update_agree_bit_for_bit(name):
    factory, actions = _scenario(name)
    a, b = factory(), factory()
    buf = StepBuffer()
    reasons = set()
    for k, (sample, floats) in enumerate(_samples(np.random.default_rng(len(name)), 3000)):
        action = actions.get(k)
        if action == 'zero':
            step = a.zero(sample[1], (0.0, 0.0), reason='stale')
            b.zero_into(buf, 'stale', *sample[1].tolist()[:2] * (sample[1].size == 2))
            if sample[1].size != 2:
                continue
        else:
            if action is not None:
                action(a)
                action(b)
            step = a.update(*sample)
            b.update_into(buf, *floats)
        _assert_step_types(step)
        other = buf.to_step()
        for field in STEP_FIELDS:
            assert _same(getattr(step, field), getattr(other, field)), (k, field)
        assert np.array_equal(step.voltage, [buf.voltage1, buf.voltage2])
        reasons.add(_kind(step.reason))
    assert len(reasons) >= 3, reasons  # the run went through several kinds of cycle


def _kind(reason):
    return reason.split(' (')[0].split(':')[0].split(' at ')[0]


def test_the_runs_cover_every_kind_of_cycle():
    kinds = set()
    for name in ('position_min_jerk', 'force_all', 'force_refuse', 'switching'):
        factory, actions = _scenario(name)
        c = factory()
        for k, (sample, _) in enumerate(_samples(np.random.default_rng(len(name)), 3000)):
            if callable(actions.get(k)):
                actions[k](c)
            kinds.add(_kind(c.update(*sample).reason))
    assert kinds >= {'', 'idle', 'no target yet', 'torque limit', 'near a singularity',
                     'joint state is not two finite angles',
                     'the mechanism does not assemble'}, kinds


def test_min_jerk_inverse_kinematics_is_solve_inverse_bit_for_bit():
    inverse = _PointInverse(KIN)
    rng = np.random.default_rng(3)
    solved = 0
    for x, y in np.column_stack((rng.uniform(-0.15, 0.25, 20000),
                                 rng.uniform(-0.02, 0.25, 20000))).tolist():
        res = KIN.solve_inverse((x, y))
        mine = inverse(x, y)
        assert (mine is not None) == res.ok, (x, y, res.reason)
        if res.ok:
            assert mine[:2] == res.motor_angles
            assert mine[2:] == tuple(res.jacobian.reshape(4).tolist())
            solved += 1
    assert 2000 < solved < 19000


# Opcodes that build a container or a string (tuples are allowed: multiple return values).
_BUILDING = {'BUILD_LIST', 'BUILD_MAP', 'BUILD_SET', 'BUILD_STRING', 'BUILD_CONST_KEY_MAP',
             'FORMAT_VALUE', 'FORMAT_SIMPLE', 'FORMAT_WITH_SPEC', 'LIST_APPEND', 'SET_ADD',
             'MAP_ADD', 'LIST_EXTEND', 'DICT_UPDATE', 'DICT_MERGE', 'BUILD_SLICE',
             'LIST_TO_TUPLE', 'MAKE_FUNCTION'}


def _traced(fn, *args):
    """Run ``fn(*args)``; return (executed opcode names, code objects, C functions called)."""
    opcodes, codes, c_calls = set(), set(), set()

    def trace(frame, event, arg):
        frame.f_trace_opcodes = True
        if event == 'call':
            codes.add(frame.f_code)
        elif event == 'opcode':
            opcodes.add(dis.opname[frame.f_code.co_code[frame.f_lasti]])
        return trace

    def profile(frame, event, arg):
        if event == 'c_call':
            c_calls.add(arg)

    enabled = gc.isenabled()
    gc.disable()  # a collection would run other packages' gc callbacks inside the trace
    sys.settrace(trace)
    sys.setprofile(profile)
    try:
        fn(*args)
    finally:
        sys.settrace(None)
        sys.setprofile(None)
        if enabled:
            gc.enable()
    return opcodes, codes, c_calls


def _every_path_controllers():
    """Yield (controller, samples) that take update_into through every branch."""
    for name in ('position_default', 'position_filter', 'position_min_jerk', 'force_all',
                 'force_refuse', 'switching'):
        factory, actions = _scenario(name)
        c = factory()
        if name == 'force_all':  # the flat rig: PlantCompensation answers in floats
            HapticSetup(KIN).apply(c, {'compensation.friction': 0.1, 'wall.stiffness': 5.0})
        yield c, [s for s, _ in zip(_samples(np.random.default_rng(1), 600, bad=0.1),
                                    range(600))], actions


def test_update_into_builds_no_container_and_calls_no_numpy():
    buf = StepBuffer()
    packages = tuple(os.path.dirname(os.path.realpath(m.__file__))
                     for m in (fivebar_controller, fivebar_kinematics))
    for c, samples, actions in _every_path_controllers():
        for k, (_, floats) in enumerate(samples):
            if callable(actions.get(k)):
                actions[k](c)
            opcodes, codes, c_calls = _traced(c.update_into, buf, *floats)
            assert not opcodes & _BUILDING, (k, opcodes & _BUILDING)
            for code in codes:
                # only the two packages' code: no numpy, no dataclass __init__, nothing else
                assert os.path.dirname(os.path.realpath(code.co_filename)) in packages, \
                    (k, code)
            for fn in c_calls:
                assert not (getattr(fn, '__module__', None) or '').startswith('numpy'), fn
                assert not isinstance(fn, np.ufunc), fn


def test_update_into_allocates_nothing_that_stays():
    buf = StepBuffer()
    rng = np.random.default_rng(5)
    for c, _, _ in _every_path_controllers():
        samples = [f for _, f in _samples(rng, 21000, sigma=0.002, bad=0.02)]
        for floats in samples[:1000]:  # warm-up: first-time caches of the interpreter
            c.update_into(buf, *floats)
        tracemalloc.start()
        try:
            start = tracemalloc.get_traced_memory()[0]
            for floats in samples[1000:11000]:
                c.update_into(buf, *floats)
            middle = tracemalloc.get_traced_memory()[0]
            for floats in samples[11000:]:
                c.update_into(buf, *floats)
            end = tracemalloc.get_traced_memory()[0]
        finally:
            tracemalloc.stop()
        # bounded, not growing with the cycles (an array kept per cycle: 1 MB per 10 000)
        assert abs(middle - start) < 2000 and abs(end - middle) < 500, (start, middle, end)


def test_step_buffer_converts_to_the_control_step_and_formats_reasons_on_demand():
    c = make(mode='force', switch_time=0.0)
    c.set_force_command((5.0, 5.0))
    buf = c.update_into(StepBuffer(), 0.0, *HOME.tolist(), 0.0, 0.0)
    assert buf._reason == '' and buf._lazy  # numbers stored, no text built in the cycle
    assert buf.reason.startswith('torque limit: force scaled by 0.')
    assert buf.to_step().reason == buf.reason == c.update(0.0, HOME, [0.0, 0.0]).reason
    buf.reason = 'set by hand'
    assert buf.reason == 'set by hand'
    assert set(StepBuffer.FLOAT_FIELDS) <= set(StepBuffer.__slots__)
    assert all(isinstance(getattr(buf, f), (float, bool)) for f in StepBuffer.FLOAT_FIELDS)
    c.update_into(buf, 1e-3, math.pi, 0.0)
    assert buf.reason.startswith('the mechanism does not assemble at theta = [180.0, 0.0]')
    assert 'StepBuffer' in repr(buf)

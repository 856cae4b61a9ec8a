"""Tests of the time-domain passivity layer (fivebar_controller.passivity) and its setup."""

import math
import random
import sys

import numpy as np
import pytest

from fivebar_controller import loop_law as L
from fivebar_controller.controller import FiveBarController, StepBuffer
from fivebar_controller.haptic_setup import HapticSetup, PASSIVITY_NOTE
from fivebar_controller.params import node_spec
from fivebar_controller.passivity import damping_bound, PassivityLayer, stiffness_cap
from fivebar_kinematics import rig
from fivebar_kinematics.kinematics import FiveBarKinematics


def drive(layer, xs, forces, t0=0.0, period=1e-3, vs=None, scale=1.0):
    """Feed positions xs (N, 2) and scene forces (N, 2); return the forces sent."""
    out = []
    for k, ((x, y), (fx, fy)) in enumerate(zip(xs, forces)):
        vx, vy = vs[k] if vs is not None else (0.0, 0.0)
        out.append(layer.force(t0 + k * period, x, y, vx, vy, fx, fy))
        layer.applied(scale)
    return out


@pytest.mark.parametrize('delay', [0, 1, 3])
def test_the_observer_is_the_exact_energy_of_the_held_forces(delay):
    # Observer only (PC off): E must be -sum F_{k-1-d} . (x_k - x_{k-1}), the energy a force
    # held over the period after its delay puts into the environment, whatever the positions.
    rng = random.Random(delay)
    n = 200
    xs = np.cumsum([[rng.uniform(-1e-4, 1e-4), rng.uniform(-1e-4, 1e-4)] for _ in range(n)],
                   axis=0)
    fs = [(rng.uniform(-1, 1), rng.uniform(-1, 1)) for _ in range(n)]
    layer = PassivityLayer(1000.0, delay, enabled=False)
    sent = drive(layer, xs, fs)
    assert sent == [tuple(f) for f in fs]  # off: the force is untouched
    held = [(0.0, 0.0)] * (delay + 1) + fs  # held[k]: over [k-1, k]
    expected = -sum(held[k][0] * (xs[k][0] - xs[k - 1][0]) + held[k][1] * (xs[k][1] - xs[k - 1][1])
                    for k in range(1, n))
    assert layer.energy == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert layer.damping == 0.0 and layer.activations == 0


def test_with_the_motor_angles_the_observer_counts_the_held_torques_at_the_joints():
    # The hold is in torque: tau = J(q_k)^T F_k over the period while J changes with q. With
    # q and J given, E = -sum tau_{k-1-d} . (q_k - q_{k-1}) exactly (the actuators' work),
    # not the end-effector estimate F . dx (first order in the motion).
    kin = FiveBarKinematics()
    rng = random.Random(7)
    q = np.array(kin.solve_inverse(np.array([0.04, 0.12])).motor_angles, dtype=float)
    layer = PassivityLayer(200.0, 1, enabled=False)
    torques, angles = [], []
    for k in range(100):
        x, y, jac = kin.point(q[0], q[1])[:3]
        fx, fy = rng.uniform(-1, 1), rng.uniform(-1, 1)
        layer.force(k * 5e-3, x, y, 0.0, 0.0, fx, fy, q[0], q[1])
        layer.applied(0.5, jac)
        torques.append(0.5 * np.array(jac).reshape(2, 2).T @ (fx, fy))
        angles.append(q.copy())
        q = q + [rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02)]  # big steps: J varies
    held = [np.zeros(2)] * 2 + torques  # held[k]: over [k-1, k] with d = 1
    expected = -sum(held[k] @ (angles[k] - angles[k - 1]) for k in range(1, 100))
    assert layer.energy == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_the_observer_counts_what_the_force_law_rendered():
    layer = PassivityLayer(1000.0, 0, enabled=False)
    xs = [(0.0, 0.0), (0.001, 0.0), (0.002, 0.0)]
    drive(layer, xs, [(1.0, 0.0)] * 3, scale=0.5)
    assert layer.energy == pytest.approx(-2 * 0.5 * 1.0 * 0.001)


def test_the_controller_dissipates_exactly_the_predicted_excess():
    # A force that draws energy (along the motion) at constant velocity: with d = 0 the PC
    # sends F - alpha v such that after the period the observed energy is exactly zero.
    period = 1e-3
    v = 0.05  # m/s, well above one count per period
    layer = PassivityLayer(1.0 / period, 0, max_damping=1e3, velocity_floor=1e-3)
    f = 0.4
    x = 0.0
    for k in range(5):
        fx, _ = layer.force(k * period, x, 0.0, v, 0.0, f, 0.0)
        layer.applied(1.0)
        if k >= 2:  # from the second difference on the velocity is known
            assert layer.damping > 0.0
            assert layer.energy == pytest.approx(0.0, abs=1e-12)
            assert fx < f
        x += v * period
    assert layer.activations >= 3


def test_a_count_step_from_rest_gets_the_bounded_damper_only():
    # A contact at rest with a deficit left (E < 0) and the spring's force along +x: one count
    # step from rest is no confirmed motion, so no extrapolation (w = v) and no cancellation of
    # the spring's force, only the bounded damper (before: w = 3 v at d = 1 and the PC cut the
    # whole force for a period at each count step, an energy source below one count). Motion
    # confirmed over two periods gets the cancellation back.
    period, count, f, alpha_max = 1e-3, 1.6e-5, 0.5, 1.0
    layer = PassivityLayer(1.0 / period, 1, max_damping=alpha_max,
                           velocity_floor=0.9 * count / period)
    layer.energy = -1e-3
    xs = [0.0] * 5 + [count, 2 * count, 3 * count]
    sent = [fx for fx, _ in drive(layer, [(x, 0.0) for x in xs], [(f, 0.0)] * len(xs),
                                  period=period)]
    assert sent[:5] == [f] * 5  # at rest: silent
    v = count / period
    assert f - alpha_max * v * 1.000001 <= sent[5] < f  # the first step: the damper alone
    assert sent[6] < 0.5 * f  # confirmed motion with a deficit: the spring's release is cut


def test_the_damper_is_bounded_and_silent_below_the_floor():
    period = 1e-3
    layer = PassivityLayer(1.0 / period, 1, max_damping=2.0, velocity_floor=0.01)
    layer.energy = -1.0  # a large deficit
    x = 0.0
    for k in range(6):
        layer.force(k * period, x, 0.0, 0.0, 0.0, 0.0, 0.0)
        layer.applied(1.0)
        x += 0.005 * period  # 5 mm/s: below the floor
    assert layer.activations == 0 and layer.damping == 0.0
    for k in range(6, 12):
        fx, _ = layer.force(k * period, x, 0.0, 0.0, 0.0, 0.0, 0.0)
        layer.applied(1.0)
        x += 0.1 * period  # 0.1 m/s
    assert layer.damping == pytest.approx(2.0)  # no force to cancel: alpha_max only
    assert fx == pytest.approx(-2.0 * 0.1, rel=1e-6)


def test_device_bounds():
    assert damping_bound(0.016, 1000.0, 0) == pytest.approx(16.0)
    assert damping_bound(0.016, 1000.0, 1) == pytest.approx(16.0 / 3.0)
    assert stiffness_cap(1.0, 1e-5, 10) == pytest.approx(1e4)
    with pytest.raises(ValueError):
        damping_bound(0.0, 1000.0)
    with pytest.raises(ValueError):
        PassivityLayer(1000.0, 11)


def test_the_cycle_allocates_nothing_that_stays():
    layer = PassivityLayer(1000.0, 1, max_damping=5.0, velocity_floor=1e-3)
    rng = random.Random(1)
    xs = [rng.uniform(-1e-3, 1e-3) for _ in range(2000)]
    for k, x in enumerate(xs[:200]):
        layer.force(k * 1e-3, x, 0.0, 0.0, 0.0, 100.0 * x, 0.0)
        layer.applied(1.0)
    before = sys.getallocatedblocks()
    for k, x in enumerate(xs):
        layer.force(k * 1e-3, x, 0.0, 0.0, 0.0, 100.0 * x, 0.0)
        layer.applied(1.0)
    assert sys.getallocatedblocks() - before < 20
    assert layer.activations > 0


# --------------------------------------------------------------------------- setup and core
def values_for(stiffness, rate, layer, **more):
    values = node_spec('force').defaults()
    values.update({'mode': 'force', 'wall.enabled': True, 'wall.offset': 0.12,
                   'wall.stiffness': float(stiffness), 'wall.damping': 0.0,
                   'control_rate_hz': float(rate), 'passivity.layer': layer})
    values.update(more)
    return values


def test_layer_off_keeps_the_refusal_rule_and_on_accepts_up_to_the_cap():
    core = FiveBarController.from_values(values_for(8.0, 1000.0, False))
    setup = HapticSetup(core.kinematics)
    changes = {'control_rate_hz': 1000.0, 'wall.stiffness': 1000.0, 'wall.damping': 0.0}
    parsed, why = setup.check(changes)
    assert parsed is None and 'outside the passivity bound' in why
    parsed, why = setup.check({**changes, 'passivity.layer': True})
    assert parsed is not None, why
    assert len(setup.notes) == 1 and PASSIVITY_NOTE in setup.notes[0]
    assert 'wall stiffness 1000' in setup.notes[0]
    cap = setup.stiffness_cap(parsed)
    assert 1000.0 < cap <= 3000.0  # the spec's cap; the device's (~6400 N/m) is above
    parsed, why = setup.check({**changes, 'passivity.layer': True,
                               'wall.stiffness': 1.01 * cap})
    assert parsed is None and "above the passivity layer's cap" in why
    # a passive change with the layer on carries no note
    parsed, why = setup.check({'passivity.layer': True})
    assert parsed is not None and setup.notes == []


def test_apply_configures_the_core_layer_with_the_device_bounds():
    values = values_for(1000.0, 1000.0, True, **{'passivity.delay_samples': 0})
    core = FiveBarController.from_values(values)
    setup = HapticSetup.from_values(core.kinematics, values)
    assert PASSIVITY_NOTE in setup.notes[0]
    setup.apply(core, checked=setup.settings)
    layer = core.passivity
    dev = setup.device()
    assert layer.enabled and layer.rate_hz == 1000.0 and layer.delay_samples == 0
    assert 0.01 < dev.mass < 0.03  # kg, the bare device at the end-effector
    assert layer.max_damping == pytest.approx(min(20.0, dev.mass * 1000.0))
    assert layer.velocity_floor == pytest.approx(1000.0 * dev.count_displacement)
    assert dev.count_displacement == pytest.approx(rig.ENCODER_RESOLUTION * 0.0985, rel=0.01)
    with pytest.raises(ValueError, match='outside the passivity bound'):
        HapticSetup.from_values(core.kinematics, values_for(1000.0, 1000.0, False))


def test_free_space_is_transparent_with_the_layer_on():
    # No contact: the torques with the layer on are those with it off, bit for bit, with the
    # friction compensation and a commanded force on.
    cores = []
    for layer in (False, True):
        values = values_for(100.0, 200.0, layer, **{'compensation.friction': 0.5})
        core = FiveBarController.from_values(values)
        setup = HapticSetup(core.kinematics)
        setup.apply(core, checked=HapticSetup.parse({k: values[k] for k in setup.values}))
        assert core.set_force_command((0.05, -0.02))[0]
        cores.append(core)
    rng = random.Random(3)
    step = StepBuffer()
    ik = cores[0].kinematics.solve_inverse((0.04, 0.16))  # 40 mm above the wall
    q = np.array(ik.motor_angles)
    torques = [[], []]
    for k in range(400):
        q = q + np.array([rng.uniform(-2e-3, 2e-3), rng.uniform(-2e-3, 2e-3)])
        v1, v2 = rng.uniform(-1, 1), rng.uniform(-1, 1)
        for i, core in enumerate(cores):
            core.update_into(step, k * 0.005, float(q[0]), float(q[1]), v1, v2)
            assert step.penetration == 0.0
            torques[i].append((step.torque1, step.torque2))
    assert torques[0] == torques[1]
    assert cores[1].passivity.activations == 0 and cores[1].passivity.energy == 0.0


def test_the_law_reports_the_passivity_diagnostics():
    values = values_for(1500.0, 1000.0, True, **{'passivity.delay_samples': 0})
    law = L.ControllerLaw(L.law_kwargs(values)['values'])
    params = L.LawParams(epoch=1, active=True, settings=L.runtime_settings(values),
                         settings_version=1)
    law.set_params(L.encode_params(params))
    kin = law.core.kinematics
    seen = []
    for k in range(1200):  # into the wall and back out, fast: the spring gives energy back
        y = 0.1203 - 0.0015 * math.sin(2.0 * math.pi * 8.0 * k * 1e-3)
        q = kin.solve_inverse((0.04, y)).motor_angles
        q = [round(a / rig.ENCODER_RESOLUTION) * rig.ENCODER_RESOLUTION for a in q]
        law.compute(k * 1e-3, q[0], q[1], 0.0, 0.0)
        report = L.decode_report(law.report)
        layer = law.core.passivity
        assert report['mode'] == 'force'
        assert report['passivity_energy'] == pytest.approx(layer.energy, rel=1e-6, abs=1e-12)
        assert report['passivity_damping'] == pytest.approx(layer.damping, rel=1e-6)
        seen.append(report['passivity_damping'])
    assert max(seen) > 0.0 and law.core.passivity.activations > 0
    assert L.decode_report(law.report)['passivity_activations'] == pytest.approx(
        law.core.passivity.activations_per_second, rel=1e-6)
    assert law.core.passivity.activations_per_second > 0.0

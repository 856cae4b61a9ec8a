"""
Commissioning offline: the pulse plan, the procedure on the simulated rig, the diagnosis.

The procedure of :mod:`fivebar_analysis.commissioning` is run in lock-step on
``SimulatedHardware`` with each wiring fault of ``fault.*`` (the answer to each sample applied
one period later, as over ROS), and the diagnosis must name the fault and the parameter to
change in one line; the right wiring passes. The same holds with a plant that is not the model
(inertias ×1.4, friction ×1.5), encoder noise and an output delay, since the model of a real
rig is not identified. Then the surprises: not at home, e-stop, motion beyond the bound, stale
samples, another node commanding.
"""

import dataclasses
import math

from fivebar_analysis import commissioning as comm
from fivebar_daq.sim_hardware import SimulatedHardware, SimulatedHardwareConfig
from fivebar_dynamics.plant import PlantParams
from fivebar_kinematics import rig
from fivebar_kinematics.geometry import FiveBarGeometry
import pytest

MODEL = PlantParams()
GEOMETRY = FiveBarGeometry()
PLAN = comm.plan_pulses(MODEL, GEOMETRY)
#: A plant that is not the model: heavier and with more friction.
OTHER = dataclasses.replace(
    MODEL, link_mass=tuple(1.4 * m for m in MODEL.link_mass),
    link_inertia=tuple(1.4 * i for i in MODEL.link_inertia),
    rotor_inertia=tuple(1.4 * i for i in MODEL.rotor_inertia),
    viscous_friction=tuple(1.5 * b for b in MODEL.viscous_friction),
    coulomb_friction=tuple(1.5 * c for c in MODEL.coulomb_friction),
    static_friction=tuple(1.5 * c for c in MODEL.static_friction))

#: fault (SimulatedHardwareConfig fields) -> (diagnosed fault, words the line must hold)
CASES = {
    'none': ({}, 'ok', ['passed']),
    'encoder_sign_0': ({'fault_encoder_sign': (-1, 1)}, 'encoder_sign_0',
                       ['encoder_signs: [-1, 1]']),
    'encoder_sign_1': ({'fault_encoder_sign': (1, -1)}, 'encoder_sign_1',
                       ['encoder_signs: [1, -1]']),
    'swap_outputs': ({'fault_swap_outputs': True}, 'swap_outputs', ['ao_channels: [ao1, ao0]']),
    'dead_encoder_0': ({'fault_dead_encoder': 0}, 'dead_encoder_0',
                       ['theta1', 'dead', 'encoder_counters[0]']),
    'dead_encoder_1': ({'fault_dead_encoder': 1}, 'dead_encoder_1',
                       ['theta2', 'dead', 'encoder_counters[1]']),
    'dead_amplifier_0': ({'fault_dead_amplifier': 0}, 'dead_amplifier_0',
                         ['amplifier 1', 'ao_channels[0]']),
    'dead_amplifier_1': ({'fault_dead_amplifier': 1}, 'dead_amplifier_1',
                         ['amplifier 2', 'ao_channels[1]']),
    'motor_reversed_0': ({'fault_motor_reversed': (True, False)}, 'motor_reversed_0',
                         ['motor 1', 'wired backwards', 'leads']),
    'motor_reversed_1': ({'fault_motor_reversed': (False, True)}, 'motor_reversed_1',
                         ['motor 2', 'wired backwards', 'leads']),
}


def commission(faults, plan=PLAN, delay=1, **config):
    """Run the procedure on the simulated rig with ``faults``; return (procedure, diagnosis)."""
    hw = SimulatedHardware(SimulatedHardwareConfig(**faults, **config))
    hw.configure()
    hw.set_enable(True)
    hw.start()
    proc = comm.Procedure(plan, decide_ramps=comm.ramps_safe(plan))
    comm.run_on_hardware(hw, proc, delay=delay)
    hw.close()
    diagnosis = comm.diagnose(proc.segments, MODEL, GEOMETRY, plan,
                              {'encoder_signs': [1, 1], 'ao_channels': ['ao0', 'ao1']},
                              proc.aborted, proc.ramps_skipped, noise=proc.noise)
    return proc, diagnosis


def check(diagnosis, fault, words):
    assert diagnosis.fault == fault, (diagnosis.line, diagnosis.findings.get('hypotheses'))
    assert diagnosis.passed == (fault == 'ok'), diagnosis.line
    assert '\n' not in diagnosis.line
    for word in words:
        assert word in diagnosis.line, diagnosis.line


def test_the_plan_is_small_and_bounded():
    assert PLAN.torque <= comm.MAX_FRACTION * 0.1 + 1e-12
    assert comm.MIN_HALF - 1e-9 <= PLAN.half <= comm.MAX_HALF + 1e-9
    assert max(PLAN.predicted_peak) <= comm.TARGET_ANGLE
    assert max(PLAN.predicted_peak) > 0.5 * comm.TARGET_ANGLE  # not needlessly small
    with pytest.raises(ValueError, match='at most 0.2'):
        comm.plan_pulses(MODEL, GEOMETRY, fraction=0.25)
    with pytest.raises(ValueError, match='lower the pulse'):
        comm.plan_pulses(MODEL, GEOMETRY, fraction=0.2, target_angle=0.001)


@pytest.mark.parametrize('case', sorted(CASES))
def test_each_fault_is_diagnosed_on_the_model_plant(case):
    faults, fault, words = CASES[case]
    proc, diagnosis = commission(faults)
    assert not proc.aborted, proc.aborted
    check(diagnosis, fault, words)
    if fault == 'ok':
        for k in (1, 2):
            motor = diagnosis.findings['motors'][f'motor{k}']
            assert motor['amount'] == pytest.approx(1.0, abs=0.1)
            assert motor['coupling_ratio'] == pytest.approx(1.0, abs=0.2)
            breakaway = diagnosis.findings['breakaway'][f'motor{k}']['measured_nm']
            # the model's static friction, found within the ramp's detection lag (+ 20 %)
            assert all(1.7e-3 <= b <= 1.2 * 1.7e-3 for b in breakaway), breakaway
        counts = diagnosis.findings['counts']['theta1']
        assert counts['seen_counts_per_rad'] == pytest.approx(rig.COUNTS_PER_REV / 2 / math.pi)


@pytest.mark.parametrize('case', ['none', 'encoder_sign_1', 'swap_outputs', 'dead_encoder_0',
                                  'dead_amplifier_1', 'motor_reversed_0'])
def test_faults_are_diagnosed_on_a_plant_that_is_not_the_model(case):
    faults, fault, words = CASES[case]
    proc, diagnosis = commission(faults, plant=OTHER, position_noise=1e-4, seed=5, io_delay=1)
    if diagnosis.fault.startswith('dead_amplifier_or_encoder_'):
        # the coupled joint's friction held it: a dead amplifier and a dead encoder look alike
        j = case[-1]
        assert fault in (f'dead_amplifier_{j}', f'dead_encoder_{j}')
        fault = words = diagnosis.fault
        words = [f'ao_channels[{j}]', f'encoder_counters[{j}]']
    assert not proc.aborted, proc.aborted
    check(diagnosis, fault, words)
    if fault == 'ok':
        amount = diagnosis.findings['motors']['motor1']['amount']
        assert 0.4 < amount < 0.95  # heavier and stiffer than the model: it moves less


def test_dead_encoder_skips_the_ramps():
    proc, diagnosis = commission({'fault_dead_encoder': 1})
    assert not any(s.kind == 'ramp' for s in proc.segments)
    assert 'theta2' in proc.ramps_skipped


def test_dead_amplifier_ramp_finds_no_breakaway_and_stops_at_its_bound():
    proc, _ = commission({'fault_dead_amplifier': 0})
    ramps = [s for s in proc.segments if s.kind == 'ramp' and s.motor == 0]
    assert ramps and all(s.breakaway is None for s in ramps)
    assert max(abs(x.effort[0]) for s in ramps for x in s.samples) <= PLAN.ramp_max + 1e-12


# --------------------------------------------------------------------------- surprises
def feed(proc, samples):
    """Step ``proc`` through ``samples`` (t, q, effort) until it is done; return the commands."""
    out = []
    for t, q, e in samples:
        out.append(proc.step(comm.Sample(t, q, (0.0, 0.0), e)))
        if proc.done:
            break
    return out


def at_rest(n, t0=0.0, q=rig.HOME_ANGLES, dt=0.005):
    return [(t0 + i * dt, q, (0.0, 0.0)) for i in range(n)]


def test_refuses_to_start_away_from_home():
    proc = comm.Procedure(PLAN)
    feed(proc, at_rest(40, q=(rig.HOME_ANGLES[0] + 0.1, rig.HOME_ANGLES[1])))
    assert proc.done and 'not at home' in proc.aborted
    assert not any(s.kind for s in proc.segments)


def start(proc):
    """Feed rest samples until the first pulse commands torque; return the time reached."""
    t = 0.0
    for i in range(200):
        t = i * 0.005
        command = proc.step(comm.Sample(t, rig.HOME_ANGLES, (0.0, 0.0), (0.0, 0.0)))
        if any(command):
            return t, command
    raise AssertionError('no pulse started')


def test_an_estop_aborts_with_zero_torque():
    proc = comm.Procedure(PLAN)
    t, command = start(proc)
    commands = feed(proc, at_rest(40, t0=t + 0.005))  # effort stays 0: not applied
    assert proc.done and 'not applied' in proc.aborted
    assert commands[-1] == (0.0, 0.0)


def test_motion_beyond_the_bound_aborts():
    proc = comm.Procedure(PLAN)
    t, command = start(proc)
    q = (rig.HOME_ANGLES[0] + PLAN.max_angle + 0.01, rig.HOME_ANGLES[1])
    commands = feed(proc, [(t + 0.005, q, command)])
    assert proc.done and 'beyond the bound' in proc.aborted
    assert commands[-1] == (0.0, 0.0)


def test_stale_samples_abort():
    proc = comm.Procedure(PLAN)
    t, command = start(proc)
    feed(proc, [(t + 0.5, rig.HOME_ANGLES, command)])
    assert proc.done and 'stale' in proc.aborted


def test_torque_nobody_commanded_aborts():
    proc = comm.Procedure(PLAN)
    foreign = [(0.05 + 0.005 * i, rig.HOME_ANGLES, (0.03, 0.0)) for i in range(40)]
    feed(proc, at_rest(10) + foreign)
    assert proc.done and 'another node' in proc.aborted


def test_an_aborted_run_fails_with_its_reason():
    diagnosis = comm.diagnose([], MODEL, GEOMETRY, PLAN, aborted='stopped by a signal')
    assert not diagnosis.passed and diagnosis.fault == 'aborted'
    assert 'stopped by a signal' in diagnosis.line


def test_a_jittery_transport_neither_aborts_nor_misleads():
    """Answers delivered 1 to 4 periods late, in bunches (a loaded machine over ROS)."""
    import random
    rng = random.Random(7)
    for faults, fault in (({}, 'ok'), ({'fault_encoder_sign': (1, -1)}, 'encoder_sign_1')):
        hw = SimulatedHardware(SimulatedHardwareConfig(**faults))
        hw.configure()
        hw.set_enable(True)
        hw.start()
        proc = comm.Procedure(PLAN, decide_ramps=comm.ramps_safe(PLAN))
        in_flight = []  # (cycle it arrives, command)
        latest = (0.0, 0.0)
        peak = 0.0
        for cycle in range(20000):
            q = hw.read_positions()
            arrived = [c for c in in_flight if c[0] <= cycle]
            if arrived:
                latest = arrived[-1][1]
                in_flight = [c for c in in_flight if c[0] > cycle]
            applied = hw.write_torques(latest)
            peak = max(peak, float(abs(q - rig.HOME_ANGLES[0]).max()))
            command = proc.step(comm.Sample(cycle * 0.005, tuple(q), (0.0, 0.0),
                                            tuple(applied)))
            due = cycle + rng.choice((1, 1, 2, 3, 4))
            due = max([due] + [c[0] for c in in_flight])  # in order, possibly bunched
            in_flight.append((due, command))
            if proc.done:
                break
        hw.close()
        assert not proc.aborted, proc.aborted
        assert peak < PLAN.max_angle, peak
        diagnosis = comm.diagnose(proc.segments, MODEL, GEOMETRY, PLAN, aborted=proc.aborted,
                                  ramps_skipped=proc.ramps_skipped, noise=proc.noise)
        assert diagnosis.fault == fault, diagnosis.line

"""
``excite`` against the installed fake_hardware_node (process tests, own ROS domain per test).

A session on the simulated rig (encoder noise and quantisation on) writes a bag with the
joint states and the commands, stays within the torque bound, the duration and the joint
limits, and ends at rest near home; identifying the device from that bag gives its own
parameters back within the identification's tolerances. An e-stop during the session stops it
(exit 3, zero torque, the device at rest), so do stale joint states (the DAQ node stopped) and
SIGINT (after the return home); refusals (no device, bad options, another
controller) are one line with exit 2, and drive nothing.
"""

import json
import time

from fivebar_analysis import excitation as ex
from fivebar_bringup import bagio
from fivebar_daq.daq_node import OUTPUTS_SAFE
from fivebar_kinematics import rig
from fivebar_testing import harness as testing
import numpy as np
import pytest

#: The simulated device: encoder noise of about one count (rad), quantised, seeded.
NOISE = 1.6e-4
FAKE = {'noise': NOISE, 'quantize': True, 'seed': 3, 'command_timeout': 0.01}
DURATION = 30.0
BOUND = 0.5 * rig.TORQUE_LIMIT


def run_excite(proc, bag, *args):
    """Start the installed excite writing ``bag``."""
    return proc.start('fivebar_bringup', 'excite', args=['-o', str(bag), *args])


def wait_exit(proc, timeout):
    """Wait for ``proc`` to exit; return its exit status."""
    assert testing.wait_for(lambda: not proc.alive(), timeout, interval=0.2), proc.log()
    return proc.returncode


def lines(text, prefix='excite: '):
    """Return the tool's own lines."""
    return [line for line in text.splitlines() if line.startswith(prefix)]


def excite_until_exciting(daq, tool, bag, *args):
    """Start the fake hardware and excite with ``args``; wait for the excitation phase."""
    daq.start('fivebar_daq', 'fake_hardware_node', params=FAKE)
    assert daq.wait_for_log('active', timeout=60), daq.log()
    run_excite(tool, bag, *args)

    def exciting():
        # a progress line of the excitation phase with a real torque
        return any(line.startswith('excite: excite') and '%' in line
                   and 'peak torque 0.0000' not in line for line in lines(tool.log()))
    assert testing.wait_for(exciting, 90, interval=0.2), tool.log()


def stop_lines(log):
    """Return the tool's ``excite: stopped:`` lines."""
    return [line for line in log.splitlines() if line.startswith('excite: stopped:')]


@pytest.fixture(scope='module')
def session(tmp_path_factory):
    """One default 30 s excitation against fake_hardware_node; returns (rc, log, bag path)."""
    testing.setup_test_domain()
    bag = tmp_path_factory.mktemp('excite') / 'session'
    with testing.NodeProcess() as daq, testing.NodeProcess() as tool:
        daq.start('fivebar_daq', 'fake_hardware_node', params=FAKE)
        assert daq.wait_for_log('active', timeout=60), daq.log()
        started = time.monotonic()
        run_excite(tool, bag, '--duration', str(DURATION))
        rc = wait_exit(tool, DURATION + 120)
        elapsed = time.monotonic() - started
        log = tool.log()
        assert daq.alive(), daq.log()
        assert daq.stop() == 0, daq.log()
        assert OUTPUTS_SAFE in daq.log()
    return rc, log, bag, elapsed


def test_session_completes_and_writes_the_bag(session):
    rc, log, bag, elapsed = session
    assert rc == 0, log
    own = lines(log)
    assert any(line.startswith('excite: recording to') for line in own), log
    assert any('excite ' in line and '%' in line and 'peak torque' in line for line in own)
    assert own[-1].startswith('excite: complete: 30 s of excitation'), own[-1]
    assert 'at rest at home' in own[-1]
    assert elapsed < DURATION + 90       # bounded: approach, settle, return and rest included
    data = bagio.read_session(bag, required=(bagio.JOINT_STATES, bagio.EFFORT_COMMAND))
    js, cmd = data.joint_states, data.effort_command
    assert js.names == ['theta1', 'theta2'] and cmd.names == ['theta1', 'theta2']
    t = js.seconds(data.start_ns, 'stamp')
    assert DURATION < t[-1] - t[0] < DURATION + 90
    assert len(js) > 0.9 * rig.RATE_HZ * (t[-1] - t[0])      # every sample recorded
    # the applied torque (effort) and the commands stay within the bound
    assert np.max(np.abs(js.effort)) <= BOUND * (1 + 1e-9)
    assert np.max(np.abs(cmd.effort)) <= BOUND * (1 + 1e-9)
    assert np.max(np.abs(js.effort)) > 0.5 * BOUND         # and the session used it
    # inside the joint limits all along; a real range used
    geometry = ex.FiveBarGeometry()
    for j, (lo, hi) in enumerate(geometry.joint_limits):
        assert lo + 0.1 < js.position[:, j].min() and js.position[:, j].max() < hi - 0.1
    # the last 0.3 s: at rest, near home; the torque ramped to zero at the end
    last = t > t[-1] - 0.3
    home = np.asarray(rig.HOME_ANGLES)
    assert np.max(np.abs(js.position[last] - home)) < 0.005 + 3 * NOISE
    assert np.max(np.ptp(js.position[last], axis=0)) < 0.003
    assert np.max(np.abs(js.effort[last])) < 0.005
    assert np.all(js.effort[t > t[-1] - 0.05] == 0.0)
    assert np.all(cmd.effort[-3:] == 0.0)
    side = json.loads((bag / 'excitation.json').read_text())
    assert side['exit_code'] == 0 and side['outcome']['outcome'] == 'complete'
    assert side['design']['kind'] == 'multisine'
    assert max(max(f) for f in side['design']['frequencies_hz']) == pytest.approx(20.0)
    assert side['outcome']['peak_torque_nm'][0] <= BOUND + 1e-12
    assert all(r > 0.1 for r in side['outcome']['joint_range_rad'])


def test_session_spectrum_each_joint(session):
    """The applied torque of the excitation phase holds power across 0.5-20 Hz per joint."""
    rc, log, bag, _ = session
    assert rc == 0, log
    data = bagio.read_session(bag, required=(bagio.JOINT_STATES,))
    js = data.joint_states
    t = js.seconds(data.start_ns, 'stamp')
    # the excitation phase: where the torque is large (the approach and return hold < 0.01)
    busy = np.nonzero(np.max(np.abs(js.effort), axis=1) > 0.01)[0]
    window = slice(busy[0], busy[-1])
    assert t[busy[-1]] - t[busy[0]] > 0.8 * DURATION
    for j in range(2):
        tau = js.effort[window, j]
        assert ex.band_fraction(tau, rig.RATE_HZ, 0.4, 21.0) > 0.85
        bands = ex.excited_band_power(tau, rig.RATE_HZ, 0.5, 20.0, bands=4)
        assert min(bands) > 1e-4 * max(bands), bands


def test_identify_the_device_from_the_session(session):
    """Excite, then identify: the fake hardware's own base parameters within tolerance."""
    from fivebar_analysis.identification import identify
    from fivebar_bringup.identify import read_recording
    from fivebar_dynamics.plant import PlantParams
    from fivebar_dynamics.regressor import base_parameters

    rc, log, bag, _ = session
    assert rc == 0, log
    rec, _ = read_recording(bag, bagio.JOINT_STATES)
    result = identify(rec, PlantParams())
    true = base_parameters(PlantParams())
    found = dict(zip(result.names, result.theta))
    # what docs/identification.md reports for an excite session on the simulated rig (the
    # simulator's own integration error is part of it): inertial groups within 10 %, friction
    # within 25 % (viscous +10...13 % there); K3 is a small difference of K2's size
    for name in ('K1', 'K2', 'K4', 'S2'):
        assert found[name] == pytest.approx(true[name], rel=0.10), (name, found, true)
    assert abs(found['K3'] - true['K3']) < 0.1 * true['K2']
    for name in ('fv1', 'fv2', 'fc1', 'fc2'):
        assert found[name] == pytest.approx(true[name], rel=0.25), (name, found, true)
    assert result.condition < 100


def test_estop_during_the_session_stops_it_at_rest(tmp_path):
    testing.setup_test_domain()
    import rclpy
    from std_srvs.srv import Trigger
    bag = tmp_path / 'estop'
    with testing.NodeProcess() as daq, testing.NodeProcess() as tool:
        excite_until_exciting(daq, tool, bag, '--duration', '20')
        rclpy.init()
        node = rclpy.create_node('excite_test_estop')
        try:
            client = node.create_client(Trigger, 'fivebar/estop')
            answer = testing.call_service(node, client, Trigger.Request(), timeout=10)
            assert answer.success, answer.message
            stopped_at = time.monotonic()
            rc = wait_exit(tool, 60)
        finally:
            node.destroy_node()
            rclpy.shutdown()
        log = tool.log()
        assert rc == 3, log
        assert time.monotonic() - stopped_at < 30
        stop = stop_lines(log)
        assert len(stop) == 1 and ('e-stop' in stop[0] or 'not applied' in stop[0]), log
        assert daq.stop() == 0, daq.log()
        assert OUTPUTS_SAFE in daq.log()
    data = bagio.read_session(bag, required=(bagio.JOINT_STATES, bagio.EFFORT_COMMAND))
    js = data.joint_states
    t = js.seconds(data.start_ns, 'stamp')
    last = t > t[-1] - 0.3
    assert np.all(js.effort[last] == 0.0)                   # e-stop: no torque applied
    assert np.max(np.ptp(js.position[last], axis=0)) < 0.003  # at rest
    assert np.all(data.effort_command.effort[-3:] == 0.0)
    side = json.loads((bag / 'excitation.json').read_text())
    assert side['exit_code'] == 3 and side['outcome']['halt_reason']
    assert side['outcome']['excitation_s'] < 20


def test_refuses_without_a_device(tmp_path):
    testing.setup_test_domain()
    with testing.NodeProcess() as tool:
        run_excite(tool, tmp_path / 'none', '--wait', '1')
        assert wait_exit(tool, 60) == 2, tool.log()
        own = lines(tool.log())
        assert len(own) == 1 and 'is fake_hardware_node or daq_node running' in own[0], own
    assert not (tmp_path / 'none').exists()


@pytest.mark.parametrize('args, words', [
    (['--duration', '500'], 'beyond the cap'),
    (['--duration', '-1'], 'must be > 0'),
    (['--center', '0.1,0.2'], 'not a safe posture'),
    (['--torque-fraction', '2'], 'torque-fraction'),
])
def test_refuses_bad_options(tmp_path, args, words):
    testing.setup_test_domain()
    with testing.NodeProcess() as tool:
        run_excite(tool, tmp_path / 'bad', *args)
        assert wait_exit(tool, 60) == 2, tool.log()
        own = lines(tool.log())
        assert len(own) == 1 and words in own[0], own


def test_refuses_while_another_controller_publishes(tmp_path):
    testing.setup_test_domain()
    import rclpy
    from sensor_msgs.msg import JointState
    with testing.NodeProcess() as daq, testing.NodeProcess() as tool:
        daq.start('fivebar_daq', 'fake_hardware_node', params=FAKE)
        assert daq.wait_for_log('active', timeout=60), daq.log()
        rclpy.init()
        node = rclpy.create_node('other_controller')
        try:
            node.create_publisher(JointState, 'fivebar/effort_command', 10)
            run_excite(tool, tmp_path / 'other')
            rc = wait_exit(tool, 90)
        finally:
            node.destroy_node()
            rclpy.shutdown()
        own = lines(tool.log())
        assert rc == 2, tool.log()
        assert len(own) == 1 and 'already has a publisher' in own[0], own
        assert 'other_controller' in own[0]
        assert daq.stop() == 0, daq.log()
    assert not (tmp_path / 'other').exists()


def test_stale_joint_states_stop_the_session(tmp_path):
    """The DAQ node stopped (SIGSTOP) mid-session: zero torque, then a stale stop, exit 3."""
    import os
    import signal
    testing.setup_test_domain()
    bag = tmp_path / 'stale'
    with testing.NodeProcess() as daq, testing.NodeProcess() as tool:
        excite_until_exciting(daq, tool, bag, '--duration', '20', '--stale', '1')
        os.killpg(daq.pid, signal.SIGSTOP)     # the node only: its loop has a group of its own
        try:
            rc = wait_exit(tool, 60)
        finally:
            os.killpg(daq.pid, signal.SIGCONT)
        log = tool.log()
        assert rc == 3, log
        assert any('halt: /joint_states stale' in line for line in lines(log)), log
        stop = stop_lines(log)
        assert len(stop) == 1 and 'stale' in stop[0], log
        assert daq.stop() == 0, daq.log()
        assert OUTPUTS_SAFE in daq.log()
    data = bagio.read_session(bag, required=(bagio.JOINT_STATES, bagio.EFFORT_COMMAND))
    assert np.all(data.effort_command.effort[-3:] == 0.0)
    side = json.loads((bag / 'excitation.json').read_text())
    assert side['exit_code'] == 3 and 'stale' in side['outcome']['halt_reason']


def test_sigint_ramps_out_and_returns_home(tmp_path):
    """Ctrl+C mid-session: the excitation ramps out, the device goes home, exit 3."""
    import os
    import signal
    testing.setup_test_domain()
    bag = tmp_path / 'sigint'
    with testing.NodeProcess() as daq, testing.NodeProcess() as tool:
        excite_until_exciting(daq, tool, bag, '--duration', '20')
        os.killpg(tool.pid, signal.SIGINT)
        rc = wait_exit(tool, 60)
        log = tool.log()
        assert rc == 3, log
        assert any('SIGINT: stopping the excitation, returning home' in line
                   for line in lines(log)), log
        stop = stop_lines(log)
        assert len(stop) == 1 and 'SIGINT received' in stop[0] and 'at rest at home' in stop[0]
        assert daq.stop() == 0, daq.log()
    data = bagio.read_session(bag, required=(bagio.JOINT_STATES,))
    js = data.joint_states
    t = js.seconds(data.start_ns, 'stamp')
    last = t > t[-1] - 0.3
    assert np.max(np.abs(js.position[last] - np.asarray(rig.HOME_ANGLES))) < 0.005 + 3 * NOISE
    side = json.loads((bag / 'excitation.json').read_text())
    assert side['exit_code'] == 3 and side['outcome']['excitation_s'] < 20

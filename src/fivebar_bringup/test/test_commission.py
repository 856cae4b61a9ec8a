"""
``commission`` against the installed fake_hardware_node with each simulated wiring fault.

One fake_hardware_node per case (``fault.*`` parameters), the installed ``commission``
executable in the same ROS domain: the correct wiring passes (exit 0) and writes a passing
result file with the wiring it checked; each fault fails (exit 1) with one line naming the
parameter to change, recorded in the result file; a DAQ node that is not active is refused
before anything is driven (exit 2). The node's last word is still ``outputs safe``.
"""

import subprocess

from fivebar_daq.daq_node import OUTPUTS_SAFE
from fivebar_testing import harness as testing
import pytest
import yaml

#: case -> (fake_hardware_node parameters, exit status, fault, words of the one line)
CASES = {
    'correct': ({}, 0, 'ok', ['PASSED', 'commissioning passed']),
    'encoder_sign': ({'fault.encoder_sign': [1, -1]}, 1, 'encoder_sign_1',
                     ['FAILED', 'theta2', 'encoder_signs: [1, -1]']),
    'swap_outputs': ({'fault.swap_outputs': True}, 1, 'swap_outputs',
                     ['FAILED', 'ao_channels: [ao1, ao0]']),
    'dead_encoder': ({'fault.dead_encoder': 0}, 1, 'dead_encoder_0',
                     ['FAILED', 'encoder of theta1 is dead', 'encoder_counters[0]']),
    'dead_amplifier': ({'fault.dead_amplifier': 1}, 1, 'dead_amplifier_1',
                       ['FAILED', 'amplifier 2 is dead', 'ao_channels[1]']),
    'motor_reversed': ({'fault.motor_reversed': [True, False]}, 1, 'motor_reversed_0',
                       ['FAILED', 'motor 1 is wired backwards']),
}


#: Runs of one case when the angle bound stopped a pulse the DAQ applied late (a loaded machine).
ATTEMPTS = 3
LATE_ABORT = 'after the sample they answer'


def commission(domain, *args, timeout=240):
    return subprocess.run([testing.executable_path('fivebar_bringup', 'commission'), *args],
                          env=testing.ros_env(domain), capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize('case', list(CASES))
def test_commission_diagnoses_the_wiring(case, tmp_path):
    params, status, fault, words = CASES[case]
    domain = testing.setup_test_domain()
    out = tmp_path / 'commissioning.yaml'
    for attempt in range(ATTEMPTS):
        bag = tmp_path / f'bag{attempt}'
        with testing.NodeProcess() as daq:
            daq.start('fivebar_daq', 'fake_hardware_node', params=params)
            assert daq.wait_for_log('active', timeout=60), daq.log()
            run = commission(domain, '--output', str(out), '--bag', str(bag))
            assert daq.alive(), daq.log()
            assert daq.stop() == 0, daq.log()
            assert OUTPUTS_SAFE in daq.log()
        # a starved DAQ node applied a pulse late and the angle bound stopped it: the safety
        # did its job; a fresh device at home gets another try
        if LATE_ABORT not in run.stdout:
            break
    text = run.stdout + run.stderr
    assert run.returncode == status, text
    verdict = [line for line in run.stdout.splitlines()
               if line.startswith(('commission: PASSED', 'commission: FAILED'))]
    assert len(verdict) == 1, text
    for word in words:
        assert word in verdict[0], text
    result = yaml.safe_load(out.read_text())
    assert result['fivebar_commissioning'] == 1
    assert result['passed'] is (status == 0)
    assert result['fault'] == fault, result['diagnosis']
    assert result['diagnosis'] in verdict[0]
    assert result['date'][:2] == '20'
    assert result['daq_node'] == '/fake_hardware_node'
    for key in ('pulses_per_rev', 'counts_per_rev', 'initial_angle_deg', 'torque_limit'):
        assert key in result['wiring'], result['wiring']
    assert result['plan']['torque_nm'] <= 0.2 * result['wiring']['torque_limit'] + 1e-12
    assert result['simulated_faults']  # what the fake node was told to simulate
    assert (bag / 'metadata.yaml').is_file()
    if status == 0:
        motors = result['findings']['motors']
        assert 0.5 < motors['motor1']['amount'] < 2.0  # the node's own plant is the model
        breakaway = result['findings']['breakaway']['motor2']['measured_nm']
        assert all(0.001 < b < 0.005 for b in breakaway), breakaway


def test_commission_refuses_an_inactive_daq_node(tmp_path):
    domain = testing.setup_test_domain()
    with testing.NodeProcess() as daq:
        daq.start('fivebar_daq', 'fake_hardware_node', params={'autostart': False})
        assert daq.wait_for_log('created', timeout=60), daq.log()
        run = commission(domain, '--output', str(tmp_path / 'c.yaml'), '--timeout', '30')
        assert run.returncode == 2, run.stdout + run.stderr
        assert 'unconfigured, not active' in run.stderr
        assert not (tmp_path / 'c.yaml').exists()


def test_commission_refuses_bad_arguments(tmp_path):
    run = commission(testing.setup_test_domain(), '--fraction', '0.5', timeout=60)
    assert run.returncode == 2
    assert 'above 0.2' in run.stderr and len(run.stderr.strip().splitlines()) == 1


def test_a_publisher_not_yet_named_by_discovery_is_waited_for_not_refused():
    """Discovery may list an endpoint before its node's name: wait for the name, then judge."""
    import types
    from fivebar_bringup import commission

    class State:
        def __init__(self, label):
            self.current_state = types.SimpleNamespace(label=label)

    class Node:
        def __init__(self):
            self.queries = 0

        def get_name(self):
            return 'commission'

        def resolve_topic_name(self, name):
            return '/' + name

        def get_publishers_info_by_topic(self, topic):
            self.queries += 1
            name = '_NODE_NAME_UNKNOWN_' if self.queries < 3 else 'pid_controller_node'
            namespace = '_NODE_NAMESPACE_UNKNOWN_' if self.queries < 3 else '/'
            return [types.SimpleNamespace(node_name=name, node_namespace=namespace)]

    said = []
    node = Node()
    tool = commission.Commissioner(node, types.SimpleNamespace(timeout=5.0), said.append)
    labels = {'/fake_hardware_node/get_state': 'active',
              '/pid_controller_node/get_state': 'inactive'}
    tool._call = lambda srv, name, request, timeout: State(labels[name])
    tool.check_state('/fake_hardware_node')  # the inactive controller is accepted
    assert node.queries >= 3
    assert said == ['/pid_controller_node is inactive: it publishes no effort command']

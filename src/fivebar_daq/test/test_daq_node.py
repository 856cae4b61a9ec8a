"""
Tests of the DAQ lifecycle node.

In-process: `HardwareNode` on a recording backend (the one of test_io_loop), driven from a test
client node in the same executor: lifecycle transitions, fault paths (an exception in the I/O
thread or in a callback ends in 0 V, enable low, unconfigured), parameter validation.

Process: the installed ``daq_node`` on this machine (no NI-DAQmx driver) fails with one line
naming fake_hardware_node, no traceback, and a non-zero exit status.
"""

import gc
import os
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from fivebar_daq.daq_node import (Backend, DAQ_PARAMETER_NAMES, HardwareNode, LOOP_PARAMETERS,
                                  nidaqmx_backend, simulated_backend)
from fivebar_daq.hardware import DaqConfig, HardwareError, HardwareInterface
from fivebar_kinematics import rig
from fivebar_testing import harness as testing
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from test_io_loop import RecordingHardware
import yaml


class FlakyHardware(RecordingHardware):
    """Recording backend whose enable write can be made to fail."""

    def __init__(self, volts_per_nm=rig.VOLTS_PER_NM, voltage_limit=rig.VOLTAGE_LIMIT):
        super().__init__()
        HardwareInterface.__init__(self, volts_per_nm, voltage_limit)
        self.fail_enable_high = False

    def _write_enable(self, on):
        if on and self.fail_enable_high:
            raise HardwareError('enable write failed (injected)')
        super()._write_enable(on)


class Harness:
    """A HardwareNode on a FlakyHardware plus a client node, spun in a background thread."""

    def __init__(self, overrides=None):
        testing.setup_test_domain()
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.created = []

        def create(values, rate_hz):
            hw = FlakyHardware(values['volts_per_nm'], values['voltage_limit'])
            self.created.append(hw)
            return hw

        backend = Backend('recording', 'test_daq_node', {}, create, simulated=False)
        params = [Parameter('autostart', value=False), Parameter('rate_hz', value=500.0)]
        params += [Parameter(k, value=v) for k, v in (overrides or {}).items()]
        self.node = HardwareNode(backend, context=self.context, parameter_overrides=params)
        self.client = rclpy.create_node('test_daq_client', context=self.context)
        self.states = []
        self.diagnostics = []
        self._stream = None
        self.client.create_subscription(JointState, '/joint_states', self.states.append, 100)
        self.client.create_subscription(DiagnosticArray, '/diagnostics',
                                        self.diagnostics.append, 10)
        self.command_pub = self.client.create_publisher(JointState, '/fivebar/effort_command', 10)
        self.change_state = self.client.create_client(ChangeState, '/test_daq_node/change_state')
        self.get_state = self.client.create_client(GetState, '/test_daq_node/get_state')
        self.estop = self.client.create_client(Trigger, '/fivebar/estop')
        self.reset = self.client.create_client(Trigger, '/fivebar/reset')
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.client)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.02)

    @property
    def hw(self):
        return self.created[-1]

    def call(self, client, request, timeout=5.0):
        assert client.wait_for_service(timeout_sec=timeout), client.srv_name
        future = client.call_async(request)
        assert testing.wait_for(future.done, timeout), f'{client.srv_name} did not answer'
        return future.result()

    def transition(self, transition_id):
        request = ChangeState.Request()
        request.transition.id = transition_id
        return self.call(self.change_state, request).success

    def state(self):
        return self.call(self.get_state, GetState.Request()).current_state.label

    def command(self, efforts, names=rig.JOINT_NAMES):
        msg = JointState()
        msg.name = list(names)
        msg.effort = [float(e) for e in efforts]
        self.command_pub.publish(msg)

    def stream(self, efforts):
        """Publish ``efforts`` at ~200 Hz from a thread until `stop_stream`."""
        self.stop_stream()
        stop = threading.Event()

        def run():
            while not stop.is_set():
                self.command(efforts)
                stop.wait(0.005)

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        self._stream = (stop, thread)

    def stop_stream(self):
        if self._stream is not None:
            self._stream[0].set()
            self._stream[1].join(2.0)
            self._stream = None

    def close(self):
        self.stop_stream()
        try:
            self.node.safe_shutdown()
        finally:
            self._stop.set()
            self._thread.join(5.0)
            self.executor.shutdown()
            self.node.destroy_node()
            self.client.destroy_node()
            rclpy.shutdown(context=self.context)
            # collect the rclpy objects here: a later fork (flake8's process pool) must not
            # garbage-collect DDS handles in the child
            self.node = self.client = self.executor = None
            gc.collect()


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def activate(h):
    assert h.transition(Transition.TRANSITION_CONFIGURE)
    assert h.state() == 'inactive'
    assert h.hw.configured and not h.hw.started
    assert h.transition(Transition.TRANSITION_ACTIVATE)
    assert h.state() == 'active'
    assert testing.wait_for(lambda: len(h.states) > 5, 5.0)


def effort_is(h, expected, timeout=2.0):
    return testing.wait_for(lambda: bool(h.states) and np.allclose(
        h.states[-1].effort, expected, atol=1e-12, rtol=0), timeout)


def test_lifecycle_configure_activate_deactivate_cleanup(harness):
    h = harness
    activate(h)
    assert h.hw.enabled and h.hw.last_voltages.tolist() == [0.0, 0.0]
    h.stream([0.02, -0.03])
    assert effort_is(h, [0.02, -0.03])
    np.testing.assert_allclose(h.hw.last_voltages, rig.torque_to_volts([0.02, -0.03]))
    msg = h.states[-1]
    assert list(msg.name) == ['theta1', 'theta2']
    np.testing.assert_allclose(msg.position, [1.0, 2.0])

    assert h.transition(Transition.TRANSITION_DEACTIVATE)  # while commands keep coming
    assert h.state() == 'inactive'
    assert h.hw.last_voltages.tolist() == [0.0, 0.0] and not h.hw.enabled
    assert effort_is(h, [0.0, 0.0])
    count = len(h.states)
    time.sleep(0.2)
    assert len(h.states) == count  # inactive: no I/O, no output
    assert h.hw.last_voltages.tolist() == [0.0, 0.0]
    h.stop_stream()

    assert h.transition(Transition.TRANSITION_CLEANUP)
    assert h.state() == 'unconfigured'
    assert not h.hw.configured and h.node.hardware is None


def test_exception_in_io_thread_ends_unconfigured_with_outputs_safe(harness):
    h = harness
    activate(h)
    h.stream([0.03, 0.03])
    assert testing.wait_for(lambda: h.hw.last_voltages[0] > 0, 2.0)
    h.hw.fail_read = True
    assert testing.wait_for(lambda: h.node.state_label == 'unconfigured', 5.0)
    assert h.hw.last_voltages.tolist() == [0.0, 0.0] and not h.hw.enabled
    assert not h.hw.configured  # closed by error processing
    assert effort_is(h, [0.0, 0.0])
    writes = len(h.hw.volt_writes)
    time.sleep(0.2)  # commands keep coming
    assert len(h.hw.volt_writes) == writes  # nothing drives the outputs any more
    assert testing.wait_for(
        lambda: any(s.level == s.ERROR and 'injected' in s.message
                    for d in h.diagnostics for s in d.status), 3.0)


def test_exception_in_service_callback_safe_stops(harness):
    h = harness
    activate(h)
    assert h.call(h.estop, Trigger.Request()).success
    assert not h.hw.enabled
    h.hw.fail_enable_high = True
    response = h.call(h.reset, Trigger.Request())
    assert not response.success and 'injected' in response.message
    assert testing.wait_for(lambda: h.node.state_label == 'unconfigured', 5.0)
    assert h.hw.last_voltages.tolist() == [0.0, 0.0] and not h.hw.enabled
    assert not h.hw.configured


def test_reconfigure_after_fault(harness):
    h = harness
    activate(h)
    h.hw.fail_read = True
    assert testing.wait_for(lambda: h.node.state_label == 'unconfigured', 5.0)
    activate(h)  # a fresh backend
    assert len(h.created) == 2
    h.stream([0.01, 0.01])
    assert effort_is(h, [0.01, 0.01])


def test_estop_reset_in_process(harness):
    h = harness
    activate(h)
    h.stream([0.02, 0.02])
    assert effort_is(h, [0.02, 0.02])
    assert h.call(h.estop, Trigger.Request()).success
    assert not h.hw.enabled and h.hw.last_voltages.tolist() == [0.0, 0.0]
    assert effort_is(h, [0.0, 0.0])
    time.sleep(0.2)  # commands keep coming
    assert h.hw.last_voltages.tolist() == [0.0, 0.0]
    assert list(h.states[-1].effort) == [0.0, 0.0]
    # deactivate/activate does not release the latch
    assert h.transition(Transition.TRANSITION_DEACTIVATE)
    assert h.transition(Transition.TRANSITION_ACTIVATE)
    assert not h.hw.enabled
    assert h.call(h.reset, Trigger.Request()).success
    assert h.hw.enabled
    assert effort_is(h, [0.02, 0.02])


def test_parameters_fixed_while_configured(harness):
    h = harness
    assert h.transition(Transition.TRANSITION_CONFIGURE)
    result = h.node.set_parameters([Parameter('rate_hz', value=100.0)])[0]
    assert not result.successful and 'configure' in result.reason
    assert h.transition(Transition.TRANSITION_CLEANUP)
    assert h.node.set_parameters([Parameter('rate_hz', value=100.0)])[0].successful


@pytest.mark.parametrize('overrides, fragment', [
    ({'torque_limit': 0.2}, 'torque_limit'),
    ({'rate_hz': -5.0}, 'rate_hz'),
    ({'command_timeout': 0.0}, 'command_timeout'),
    ({'velocity_filter_cutoff_hz': float('nan')}, 'velocity_filter_cutoff_hz'),
    ({'voltage_limit': 5.0}, 'torque_limit'),  # the clamp now lets through less
    ({'volts_per_nm': -1.0}, 'volts_per_nm'),
])
def test_bad_parameters_fail_configure(overrides, fragment, capfd):
    h = Harness(overrides)
    try:
        assert not h.transition(Transition.TRANSITION_CONFIGURE)
        assert h.state() == 'unconfigured'
        assert h.node.hardware is None
    finally:
        h.close()
    err = capfd.readouterr().err
    lines = [line for line in err.splitlines() if 'configure failed' in line]
    assert len(lines) == 1 and fragment in lines[0], err


# --------------------------------------------------------------------------- process test

def test_daq_node_without_driver_fails_with_one_line():
    with testing.NodeProcess() as proc:
        proc.start('fivebar_daq', 'daq_node')
        assert testing.wait_for(lambda: not proc.alive(), 30.0), proc.log()
        log = proc.log()
        assert proc.returncode not in (0, None), log
    errors = [line for line in log.splitlines() if 'ERROR' in line]
    assert len(errors) == 1, log
    assert 'configure failed' in errors[0] and 'fake_hardware_node' in errors[0], log
    assert 'Traceback' not in log, log


# --------------------------------------------------------------------------- config files

CONFIG_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'config')


def declared_defaults(backend):
    defaults = {'autostart': True, 'events_executor': False}
    defaults.update({name: value for name, (value, _) in LOOP_PARAMETERS.items()})
    daq = DaqConfig().to_dict()
    defaults.update({name: daq[field] for name, field in DAQ_PARAMETER_NAMES.items()})
    defaults.update(backend.parameters)
    return defaults


@pytest.mark.parametrize('filename, backend', [('daq.yaml', nidaqmx_backend()),
                                               ('fake_hardware.yaml', simulated_backend())])
def test_config_files_mirror_the_defaults(filename, backend):
    with open(os.path.join(CONFIG_DIR, filename)) as stream:
        params = yaml.safe_load(stream)['/**']['ros__parameters']
    defaults = declared_defaults(backend)
    unknown = sorted(set(params) - set(defaults))
    assert not unknown, f'{filename}: not parameters of the node: {unknown}'
    for name, value in params.items():
        assert value == pytest.approx(defaults[name]) if isinstance(value, float) else \
            value == defaults[name], f'{filename}: {name} = {value!r}, default {defaults[name]!r}'
    if filename == 'daq.yaml':
        assert set(params) == set(defaults), sorted(set(defaults) - set(params))

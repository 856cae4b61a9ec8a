"""
Tests of the DAQ lifecycle node.

In-process: `HardwareNode` on a recording backend (the one of test_io_loop), driven from a test
client node in the same executor: lifecycle transitions, fault paths (an exception in the I/O
thread or in a callback ends in 0 V, enable low, unconfigured), parameters (refused at start,
refused at runtime through rclpy with the reason, read on configure, applied at runtime), the
rig consensus; the parameters of fake_hardware_node as ``ros2 param describe`` shows them.

Process: the installed ``daq_node`` on this machine (no NI-DAQmx driver) fails with one line
naming fake_hardware_node, no traceback, and a non-zero exit status; ``fake_hardware_node``
with a bad start value exits 1 with one line.
"""

import gc
import os
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from fivebar_daq.daq_node import Backend, HardwareNode, simulated_backend
from fivebar_daq.hardware import HardwareError, HardwareInterface
from fivebar_daq.params import (DAQ_NODE_SPEC, DAQ_YAML_HEADER, FAKE_HARDWARE_SPEC,
                                FAKE_HARDWARE_YAML_HEADER, LOOP_SPEC, SIM_DEVICE_SPEC)
from fivebar_kinematics import rig
from fivebar_kinematics.params import RIG_SPEC
from fivebar_parameters.ros import RigConsensus
from fivebar_parameters.spec import ParameterError
from fivebar_testing import harness as testing
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from test_io_loop import RecordingHardware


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

        def create(values):
            hw = FlakyHardware(values['volts_per_nm'], values['voltage_limit'])
            self.created.append(hw)
            return hw

        backend = Backend('recording', 'test_daq_node', LOOP_SPEC, create, simulated=False)
        params = [Parameter('autostart', value=False), Parameter('rate_hz', value=500.0),
                  Parameter('io_process', value=False)]  # the recording backend is in-process
        params += [Parameter(k, value=v) for k, v in (overrides or {}).items()]
        try:
            self.node = HardwareNode(backend, context=self.context, parameter_overrides=params)
        except BaseException:
            rclpy.shutdown(context=self.context)
            raise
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
    assert h.node.parameters['rate_hz'] == 500.0
    assert h.transition(Transition.TRANSITION_CLEANUP)
    assert h.node.set_parameters([Parameter('rate_hz', value=100.0)])[0].successful
    assert h.transition(Transition.TRANSITION_CONFIGURE)
    assert h.node.core.rate_hz == 100.0  # read on configure


def test_runtime_parameters_apply_while_active(harness):
    h = harness
    activate(h)
    assert h.node.set_parameters([Parameter('diagnostics_period', value=0.1)])[0].successful
    assert h.node._diag_timer.timer_period_ns == 100_000_000
    h.diagnostics.clear()
    assert testing.wait_for(lambda: len(h.diagnostics) >= 5, 3.0)  # 10 Hz now, not 1 Hz
    # torque_limit may be changed at runtime (within the rig's clamp): the loop applies it
    assert h.node.set_parameters([Parameter('torque_limit', value=0.01)])[0].successful
    assert h.node.core.torque_limit == 0.01
    h.stream([0.05, -0.05])
    assert effort_is(h, [0.01, -0.01])
    result = h.node.set_parameters([Parameter('torque_limit', value=0.2)])[0]
    assert not result.successful and 'clamp' in result.reason
    assert h.node.core.torque_limit == 0.01


@pytest.mark.parametrize('overrides, fragment', [
    ({'torque_limit': 0.2}, 'torque_limit'),
    ({'rate_hz': -5.0}, 'rate_hz'),
    ({'command_timeout': 0.0}, 'command_timeout'),
    ({'velocity_filter_cutoff_hz': float('nan')}, 'velocity_filter_cutoff_hz'),
    ({'voltage_limit': 5.0}, 'torque_limit'),  # the clamp now lets through less
    ({'volts_per_nm': -1.0}, 'volts_per_nm'),
    ({'rate_hz': 'fast'}, 'rate_hz'),
    ({'diagnostics_period': 1e9}, 'diagnostics_period'),
])
def test_bad_start_parameters_are_refused(overrides, fragment):
    # a bad start value: the node is not created (``run`` exits 1 with one line, see below)
    with pytest.raises(ParameterError, match=fragment):
        Harness(overrides)


def test_runtime_changes_are_refused_with_the_reason_and_nothing_undeclared(harness):
    node = harness.node
    refused = [
        (Parameter('rate_hz', value=1e6), 'rate_hz'),
        (Parameter('rate_hz', value='abc'), 'type'),
        (Parameter('command_timeout', value=True), 'type'),
        (Parameter('diagnostics_period', value=[1.0]), 'type'),
        (Parameter('command_timeout', value=10.0), 'command_timeout'),  # watchdog stays on
        (Parameter('volts_per_nm', value=90.0), 'read-only'),
        (Parameter('diagnostics_period', Parameter.Type.NOT_SET), 'undeclared'),
        (Parameter('rate_hz', Parameter.Type.NOT_SET), 'undeclared'),
    ]
    for parameter, fragment in refused:
        result = node.set_parameters([parameter])[0]
        assert not result.successful, parameter
        assert fragment in result.reason, (parameter, result.reason)
    assert node.has_parameter('diagnostics_period') and node.has_parameter('rate_hz')
    assert node.get_parameter('rate_hz').value == 500.0
    assert node.parameters['command_timeout'] == 0.05


def test_rig_mismatch_is_logged_and_in_diagnostics(capfd):
    h = Harness({'diagnostics_period': 0.1})
    try:
        values = {name: float(v) for name, v in RIG_SPEC.defaults().items()}
        values['volts_per_nm'] = 90.0
        RigConsensus(h.client, values)
        assert testing.wait_for(lambda: any(
            s.level == s.ERROR and 'rig parameters differ' in s.message
            and any(kv.key == 'rig_mismatch' and 'volts_per_nm' in kv.value for kv in s.values)
            for d in h.diagnostics[-3:] for s in d.status), 10.0)
    finally:
        h.close()
    err = capfd.readouterr().err
    lines = [line for line in err.splitlines()
             if '[test_daq_node]' in line and 'rig parameters differ' in line]
    assert len(lines) == 1 and 'test_daq_client' in lines[0], err  # once per peer


def test_fake_hardware_parameters_as_ros2_param_describe_shows_them():
    testing.setup_test_domain()
    context = rclpy.Context()
    rclpy.init(context=context)
    node = HardwareNode(simulated_backend(), context=context, parameter_overrides=[
        Parameter('autostart', value=False),
        Parameter('plant.viscous_friction', value=[0.001, 0.001])])
    try:
        names = set(RIG_SPEC.names) | set(FAKE_HARDWARE_SPEC.names)
        assert names <= set(node._parameters), sorted(names - set(node._parameters))
        rate, gravity, delay, clock, limit = node.describe_parameters(
            ['rate_hz', 'plant.gravity', 'io_delay', 'sim_clock', 'torque_limit'])
        assert rate.type == ParameterType.PARAMETER_DOUBLE
        assert (rate.floating_point_range[0].from_value,
                rate.floating_point_range[0].to_value) == (1.0, 5000.0)
        assert 'read on configure' in rate.description and 'Hz' in rate.description
        assert gravity.floating_point_range[0].to_value == 30.0
        assert (delay.integer_range[0].from_value, delay.integer_range[0].to_value) == (0, 100)
        assert 'lockstep' in clock.additional_constraints
        assert limit.floating_point_range[0].to_value == 1.0
        for parameter, fragment in [
                (Parameter('plant.gravity', value=100.0), 'out of range'),
                (Parameter('noise', value=-1.0), 'out of range'),
                (Parameter('sim_clock', value='wall'), 'one of'),
                (Parameter('plant.static_friction', value=[0.0, 0.0]), 'coulomb'),
                (Parameter('plant.gravity', Parameter.Type.NOT_SET), 'undeclared')]:
            result = node.set_parameters([parameter])[0]
            assert not result.successful and fragment in result.reason, (parameter, result)
        assert node.has_parameter('plant.gravity')
        assert node.get_parameter('plant.gravity').value == 9.81
        # unconfigured: a change of a configure-time parameter is taken on the next configure
        assert node.set_parameters([Parameter('io_delay', value=2)])[0].successful
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        config = node.loop.config.backend_kwargs['config']  # what the loop process builds
        assert node.loop.alive
        assert config.io_delay == 2 and config.clock == 'realtime'
        assert config.plant.viscous_friction == (1e-3, 1e-3)
        assert config.counts_per_rev == 4 * rig.PULSES_PER_REV
        assert config.volts_per_nm == rig.VOLTS_PER_NM
    finally:
        node.safe_shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        node = None
        gc.collect()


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


def test_fake_hardware_node_with_a_bad_parameter_exits_with_one_line():
    with testing.NodeProcess() as proc:
        proc.start('fivebar_daq', 'fake_hardware_node', params={'torque_limit': 0.5})
        assert testing.wait_for(lambda: not proc.alive(), 30.0), proc.log()
        log = proc.log()
        assert proc.returncode == 1, log
    refused = [line for line in log.splitlines() if 'refusing to start' in line]
    assert len(refused) == 1 and 'torque_limit' in refused[0], log
    assert 'ERROR' not in log and 'Traceback' not in log, log


# --------------------------------------------------------------------------- config files

CONFIG_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'config')


@pytest.mark.parametrize('filename, spec, header', [
    ('daq.yaml', DAQ_NODE_SPEC, DAQ_YAML_HEADER),
    ('fake_hardware.yaml', FAKE_HARDWARE_SPEC, FAKE_HARDWARE_YAML_HEADER)])
def test_config_files_are_generated_from_the_specs(filename, spec, header):
    with open(os.path.join(CONFIG_DIR, filename), encoding='utf-8') as stream:
        text = stream.read()
    assert text == spec.yaml(header), (
        f'{filename} differs from its spec: regenerate it with python3 -c "from '
        f'fivebar_daq import params; print(params.<SPEC>.yaml(params.<HEADER>), end=\'\')"')
    assert not set(spec.names) & set(RIG_SPEC.names)  # the rig values live in rig.yaml


def test_readme_parameter_tables_are_the_specs():
    with open(os.path.join(CONFIG_DIR, '..', 'README.md'), encoding='utf-8') as stream:
        readme = stream.read()
    for spec in (DAQ_NODE_SPEC, SIM_DEVICE_SPEC):
        assert spec.markdown() in readme, 'regenerate the table with <SPEC>.markdown()'

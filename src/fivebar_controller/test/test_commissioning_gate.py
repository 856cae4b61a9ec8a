"""
The commissioning gate: closed-loop control is refused until commissioning passed.

Unit tests of :func:`fivebar_controller.commissioning.check_commissioning`, then the installed
``pid_controller_node`` with ``require_commissioning: true``: without a result file and with a
failing one it refuses to activate (it stays up, inactive, with the reason in its log and in
/diagnostics), and after a passing ``commission`` run against ``fake_hardware_node`` (the
controller inactive meanwhile) the lifecycle activation succeeds.
"""

import datetime
import subprocess
import time

from diagnostic_msgs.msg import DiagnosticStatus
from fivebar_controller.commissioning import check_commissioning, FORMAT_KEY, FORMAT_VERSION
from fivebar_controller.params import CONTROLLER_SPEC
from fivebar_testing import harness as testing
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
import pytest
import yaml

CONTROLLER = 'pid_controller_node'


def write(path, **fields):
    document = {FORMAT_KEY: FORMAT_VERSION, 'passed': True,
                'date': datetime.datetime.now(datetime.timezone.utc).isoformat(),
                'diagnosis': 'commissioning passed', 'daq_node': '/fake_hardware_node'}
    document.update(fields)
    path.write_text(yaml.safe_dump(document))
    return str(path)


# --------------------------------------------------------------------------- the check
def test_defaults_waive_the_gate():
    defaults = CONTROLLER_SPEC.defaults()
    assert defaults['require_commissioning'] is False
    assert defaults['commissioning_file'] == '~/.ros/fivebar/commissioning.yaml'


def test_missing_file_is_refused_with_the_way_out(tmp_path):
    ok, why = check_commissioning(str(tmp_path / 'none.yaml'))
    assert not ok
    assert 'no commissioning result' in why and 'fivebar_bringup commission' in why
    assert 'require_commissioning false' in why and '\n' not in why


def test_failing_result_is_refused_with_its_diagnosis(tmp_path):
    path = write(tmp_path / 'c.yaml', passed=False,
                 diagnosis='encoder of theta1 counts backwards: set encoder_signs: [-1, 1]')
    ok, why = check_commissioning(path)
    assert not ok and 'encoder_signs: [-1, 1]' in why


def test_passing_result_is_accepted(tmp_path):
    ok, why = check_commissioning(write(tmp_path / 'c.yaml'))
    assert ok and 'passed' in why


@pytest.mark.parametrize('text', ['passed: true\n', ': [', 'just text', ''])
def test_other_files_are_refused(tmp_path, text):
    path = tmp_path / 'c.yaml'
    path.write_text(text)
    ok, why = check_commissioning(str(path))
    assert not ok and str(path) in why


def test_an_old_result_can_be_refused(tmp_path):
    old = (datetime.datetime.now(datetime.timezone.utc)
           - datetime.timedelta(days=40)).isoformat()
    path = write(tmp_path / 'c.yaml', date=old)
    assert check_commissioning(path)[0]
    ok, why = check_commissioning(path, max_age_days=30)
    assert not ok and 'days old' in why


def test_home_and_variables_are_expanded(tmp_path, monkeypatch):
    monkeypatch.setenv('HOME', str(tmp_path))
    (tmp_path / '.ros' / 'fivebar').mkdir(parents=True)
    write(tmp_path / '.ros' / 'fivebar' / 'commissioning.yaml')
    assert check_commissioning()[0]
    monkeypatch.setenv('FIVEBAR_C', str(tmp_path / '.ros'))
    assert check_commissioning('$FIVEBAR_C/fivebar/commissioning.yaml')[0]


# --------------------------------------------------------------------------- the node
class Probe(testing.SpunClient):
    """An rclpy node in a thread: lifecycle calls and the controller's /diagnostics."""

    def __init__(self):
        super().__init__('gate_probe')
        self.change = self.node.create_client(ChangeState, f'/{CONTROLLER}/change_state')
        self.get = self.node.create_client(GetState, f'/{CONTROLLER}/get_state')
        self.start_spinning()

    @property
    def statuses(self):
        """Return the controller's /diagnostics statuses so far."""
        with self.lock:
            return [s for array in self.diagnostics for s in array.status
                    if s.name.startswith(CONTROLLER)]

    def call(self, client, request, timeout=20.0):
        assert client.wait_for_service(timeout_sec=timeout), client.srv_name
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert future.done(), f'{client.srv_name} did not answer'
        return future.result()

    def state(self):
        return self.call(self.get, GetState.Request()).current_state.label

    def activate(self):
        request = ChangeState.Request()
        request.transition.id = Transition.TRANSITION_ACTIVATE
        return self.call(self.change, request).success

    def refused_status(self, words, timeout=20.0):
        """Wait for an ERROR status of the controller holding ``words``; return it."""
        found = []

        def seen():
            found[:] = [s for s in self.statuses if s.level == DiagnosticStatus.ERROR
                        and all(w in s.message for w in words)]
            return bool(found)
        testing.wait_for(seen, timeout)
        return found[-1] if found else None


@pytest.fixture
def probe():
    p = Probe()
    yield p
    p.close()


def start_controller(proc, path):
    proc.start('fivebar_controller', CONTROLLER,
               params={'require_commissioning': True, 'commissioning_file': str(path)})
    assert proc.wait_for_log('activation refused', timeout=60), proc.log()


def test_controller_refuses_without_and_with_a_failing_result(probe, tmp_path):
    path = tmp_path / 'commissioning.yaml'
    with testing.NodeProcess() as ctrl:
        start_controller(ctrl, path)
        assert ctrl.alive(), ctrl.log()  # up, inactive, saying why
        assert probe.state() == 'inactive'
        status = probe.refused_status(['activation refused', 'no commissioning result'])
        assert status is not None, probe.statuses[-3:]
        assert 'no commissioning result' in {kv.key: kv.value
                                             for kv in status.values}['commissioning']
        write(path, passed=False, diagnosis='swapped channel pair: set ao_channels: [ao1, ao0]')
        assert not probe.activate()
        assert probe.state() == 'inactive'
        assert ctrl.wait_for_log('ao_channels: [ao1, ao0]', timeout=10), ctrl.log()
        assert probe.refused_status(['commissioning failed', 'ao_channels']) is not None
    assert ctrl.returncode == 0, ctrl.log()


def test_controller_activates_after_a_passing_commission_run(probe, tmp_path):
    path = tmp_path / 'commissioning.yaml'
    with testing.NodeProcess() as ctrl:
        start_controller(ctrl, path)
        for attempt in range(3):
            with testing.NodeProcess() as daq:
                daq.start('fivebar_daq', 'fake_hardware_node')
                assert daq.wait_for_log('active', timeout=60), daq.log()
                # the inactive controller publishes no effort command: commissioning accepts it
                run = subprocess.run(
                    [testing.executable_path('fivebar_bringup', 'commission'), '--output',
                     str(path)], env=testing.ros_env(testing.setup_test_domain()),
                    capture_output=True, text=True, timeout=240)
            # a starved DAQ node applied a pulse late and the angle bound stopped it (the
            # line says so): a fresh device at home gets another try
            if 'after the sample they answer' not in run.stdout:
                break
        assert run.returncode == 0, run.stdout + run.stderr
        assert 'PASSED' in run.stdout
        assert yaml.safe_load(path.read_text())['passed'] is True
        assert probe.activate(), ctrl.log()
        assert probe.state() == 'active'
        assert ctrl.wait_for_log('commissioning passed', timeout=10), ctrl.log()
    assert ctrl.returncode == 0, ctrl.log()

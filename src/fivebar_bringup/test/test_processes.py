"""Tests of fivebar_bringup.processes, the demo's process supervision (one light process)."""

import os
import time

from fivebar_bringup import processes
from fivebar_testing import harness as testing
import pytest


def test_executable_path_of_an_unknown_package_or_executable():
    with pytest.raises(FileNotFoundError, match='no_such_package'):
        processes.executable_path('no_such_package', 'x')
    with pytest.raises(FileNotFoundError, match='no_such_executable'):
        processes.executable_path('fivebar_bringup', 'no_such_executable')
    assert os.access(processes.executable_path('fivebar_bringup', 'record_session'), os.X_OK)


def test_wait_for_polls_until_true_or_timeout():
    start = time.monotonic()
    assert processes.wait_for(lambda: time.monotonic() - start > 0.1, 5.0, interval=0.01)
    assert not processes.wait_for(lambda: False, 0.05, interval=0.01)


def test_process_runs_in_its_own_session_stops_on_sigint_and_cleans_up(tmp_path):
    env = testing.ros_env(testing.setup_test_domain())
    bag = tmp_path / 'bag'
    with processes.NodeProcess('record_session') as proc:
        proc.start('fivebar_bringup', 'record_session', ['-o', bag, '/fivebar/target'],
                   env=env)
        assert processes.wait_for(lambda: 'recording to' in proc.log() or not proc.alive(),
                                  30), proc.log()
        assert proc.alive(), proc.log()
        assert os.getpgid(proc.process.pid) == proc.process.pid  # a session of its own
        log_dir = os.path.dirname(proc.log_path)
        assert proc.stop() == 0, proc.log()
        assert not proc.killed
        assert 'wrote' in proc.log()
    assert not proc.alive() and not os.path.exists(log_dir)
    assert bag.is_dir()
    assert proc.stop() == 0  # stopping again is harmless

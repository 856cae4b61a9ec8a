"""
Helpers of the tests that run the real ``ros2`` CLI and ``ros2 launch`` (not a test file).

Used by test_launch.py, test_readme.py, test_cli.py and test_namespace.py. Where the tools are
not installed (no ``ros2`` on PATH: neither the ros2-tools that ``make setup`` builds from
../shared/ros2-tools nor /opt/ros/jazzy) those tests skip with the one reason :data:`MISSING`.

- :func:`start` runs a shell command line (as a user types it, so ``$(...)`` and quoting work)
  in its own session, in a given ROS domain (``harness.ros_env``) and folder, output logged;
- :func:`run` runs one to completion (bounded) and returns ``(exit status, output)``;
- :func:`launch_exits` reads launch's per-process exit reports from its output;
- :class:`Probe`: an rclpy node in a given domain, in a context of its own (a test can watch
  several domains);
- :func:`daemon_stop`: stop the ros2 daemon a command may have started in a domain.
"""

import importlib.util
import os
import re
import shlex
import shutil
import signal
import subprocess
import time

from fivebar_testing import harness as testing
import pytest

MISSING = ('ros2 CLI not installed: run make setup with ../shared/ros2-tools present, or '
           'source /opt/ros/jazzy')
AVAILABLE = shutil.which('ros2') is not None and all(
    importlib.util.find_spec(module) is not None
    for module in ('ros2cli', 'ros2launch', 'launch', 'launch_ros'))
#: Mark a test that needs the real tools.
needs_ros2 = pytest.mark.skipif(not AVAILABLE, reason=MISSING)

_STARTED = re.compile(r'\[INFO\] \[(?P<name>[\w.]+)-\d+\]: process started with pid \[(\d+)\]')
_CLEAN = re.compile(r'\[INFO\] \[(?P<name>[\w.]+)-\d+\]: process has finished cleanly')
_DIED = re.compile(r'\[ERROR\] \[(?P<name>[\w.]+)-\d+\]: process has died \[pid \d+, '
                   r'exit code (?P<code>-?\d+)')


def env(domain):
    """Return the environment of a CLI child in ``domain`` (network rule; doctor offline)."""
    out = testing.ros_env(domain)
    # ros2 doctor reads the rosdistro index online unless it names a local file
    out['ROSDISTRO_INDEX_URL'] = 'file:///nonexistent'
    return out


def shell_command(line, cwd):
    """Return the argv that runs command ``line`` in ``cwd`` through bash (exec: same pid)."""
    return ['bash', '-c', f'cd {shlex.quote(str(cwd))} && exec {line}']


def start(line, domain, cwd, name=None):
    """Start command ``line`` (a shell line) in ``domain`` and ``cwd``; return the NodeProcess."""
    proc = testing.NodeProcess(name or shlex.split(line)[0])
    proc.start_command(shell_command(line, cwd), env=env(domain))
    return proc


def run(line, domain, cwd, timeout=60.0):
    """
    Run command ``line`` to its end; return ``(exit status, output)``.

    Its own session, stdin from /dev/null, stdout and stderr together. After ``timeout`` s the
    session is killed and AssertionError raised with the output so far. What a command that
    ended leaves behind on purpose lives on: the ros2 daemon a verb spawns stays in the
    verb's session (stop it with :func:`daemon_stop`).
    """
    process = subprocess.Popen(shell_command(line, cwd), env=env(domain),
                               stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, start_new_session=True)
    try:
        out, _ = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _killpg(process.pid)
        out, _ = process.communicate()
        raise AssertionError(f'{line!r} did not end within {timeout:g} s:\n'
                             f'{out.decode(errors="replace")}') from None
    return process.returncode, out.decode(errors='replace')


def _killpg(pid):
    try:
        os.killpg(pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def daemon_stop(domain):
    """Stop the ros2 daemon of ``domain`` if a command started one (bounded, errors ignored)."""
    if not AVAILABLE:
        return
    try:
        run('ros2 daemon stop', domain, os.getcwd(), timeout=30.0)
    except AssertionError:
        pass


def launch_started(output):
    """Return the names of the processes launch started (``<name>-<n>`` without ``-<n>``)."""
    return [m.group('name') for m in _STARTED.finditer(output)]


def launch_exits(output):
    """Return {process name: exit status} of launch's reports (finished cleanly: 0)."""
    exits = {m.group('name'): 0 for m in _CLEAN.finditer(output)}
    exits.update((m.group('name'), int(m.group('code'))) for m in _DIED.finditer(output))
    return exits


def wait_for_lines(proc, lines, timeout):
    """Wait until every text of ``lines`` is in ``proc``'s output (False if it ends first)."""
    def seen_or_dead():
        text = proc.log()
        return all(line in text for line in lines) or not proc.alive()
    testing.wait_for(seen_or_dead, timeout, interval=0.1)
    text = proc.log()
    return all(line in text for line in lines)


def wait_exit(proc, timeout):
    """Wait up to ``timeout`` s for ``proc`` to end by itself; return its exit status or None."""
    testing.wait_for(lambda: not proc.alive(), timeout, interval=0.1)
    return proc.returncode


class Probe:
    """An rclpy node in ``domain`` with a context and executor of its own."""

    def __init__(self, domain, name='ros2_tools_probe'):
        """Create the context, the node and its executor."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        testing.setup_test_domain()  # the discovery range of this process (LOCALHOST)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(domain))
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout):
        """Spin until ``predicate()`` is true or ``timeout`` s pass; return it."""
        return testing.spin_until(self.node, predicate, timeout, executor=self.executor)

    def call(self, srv_type, name, request, timeout=10.0):
        """Call service ``name``; return the response (TimeoutError if none in ``timeout`` s)."""
        client = self.node.create_client(srv_type, name)
        try:
            deadline = time.monotonic() + timeout
            if not self.spin_until(client.service_is_ready, timeout):
                raise TimeoutError(f'service {name} not available after {timeout:g} s')
            future = client.call_async(request)
            self.executor.spin_until_future_complete(
                future, timeout_sec=max(0.1, deadline - time.monotonic()))
            if not future.done():
                client.remove_pending_request(future)
                raise TimeoutError(f'service {name} did not answer in {timeout:g} s')
            return future.result()
        finally:
            self.node.destroy_client(client)

    def close(self):
        """Destroy the node and shut the context down."""
        import rclpy
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        """Return self."""
        return self

    def __exit__(self, *exc):
        """Close."""
        self.close()
        return False

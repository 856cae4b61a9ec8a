"""
Process supervision for the session tools (``scripts/demo.py``): the runtime side, not a test.

:class:`NodeProcess` starts an installed executable (``<prefix>/lib/<package>/<executable>``,
as ``ros2 run`` does) in a process session of its own with its output in a log file, and stops
it with SIGINT, waiting for it to exit (SIGKILL only after a timeout), always: on
:meth:`NodeProcess.close`, on leaving a ``with`` block, on garbage collection. Readiness is
polled (:func:`wait_for`, :func:`spin_until`), never waited for by a fixed sleep.

The process tests use the test harness ``fivebar_testing.harness`` instead (its own ROS
domain per test, parameter files, probes); no package module imports that harness.
"""

import os
import shutil
import signal
import subprocess
import tempfile
import time


def executable_path(package, executable):
    """
    Return ``<prefix>/lib/<package>/<executable>`` of an installed package.

    :raises FileNotFoundError: if the package is not in the ament index or has no such
        executable.
    """
    from ament_index_python.packages import get_package_prefix, PackageNotFoundError
    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError:
        raise FileNotFoundError(f'package {package!r} not found: build the workspace and '
                                'source install/setup.bash (or env.sh)') from None
    path = os.path.join(prefix, 'lib', package, executable)
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        raise FileNotFoundError(f'no executable {executable!r} in {os.path.dirname(path)}')
    return path


def wait_for(predicate, timeout, interval=0.05):
    """Poll ``predicate()`` until it is true or ``timeout`` s pass; return whether it was."""
    deadline = time.monotonic() + timeout
    while not predicate():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return bool(predicate())
        time.sleep(min(interval, remaining))
    return True


def spin_until(node, predicate, timeout, interval=0.05):
    """Spin the rclpy ``node`` until ``predicate()`` is true or ``timeout`` s pass."""
    import rclpy

    def spun():
        rclpy.spin_once(node, timeout_sec=interval)
        return predicate()
    return predicate() or wait_for(spun, timeout, interval=0.0)


def call_service(node, client, request, timeout=5.0):
    """
    Call a service synchronously (spinning ``node``); return the response.

    :raises TimeoutError: if the service does not appear or does not answer in ``timeout`` s.
    """
    import rclpy
    if not client.wait_for_service(timeout_sec=timeout):
        raise TimeoutError(f'service {client.srv_name} not available after {timeout:g} s')
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    if not future.done():
        client.remove_pending_request(future)
        raise TimeoutError(f'service {client.srv_name} did not answer in {timeout:g} s')
    return future.result()


class NodeProcess:
    """An installed executable run in a session of its own; stopped and cleaned up always."""

    def __init__(self, name):
        """Create an unstarted process called ``name`` (labels its log)."""
        self.name = name
        self.process = None
        self.killed = False
        self._dir = None
        self._log = None
        self.log_path = None

    def start(self, package, executable, args=(), env=None):
        """Start ``executable`` of ``package`` with ``args`` (as ``ros2 run``); return self."""
        if self.process is not None:
            raise RuntimeError(f'{self.name}: already started')
        command = [executable_path(package, executable)] + [str(a) for a in args]
        self._dir = tempfile.mkdtemp(prefix=f'fivebar-{self.name}-')
        self.log_path = os.path.join(self._dir, 'output.log')
        self._log = open(self.log_path, 'wb')
        self.process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=self._log,
                                        stderr=subprocess.STDOUT, env=env,
                                        start_new_session=True)
        return self

    def alive(self):
        """Return True while the process runs."""
        return self.process is not None and self.process.poll() is None

    def log(self):
        """Return the output so far (stdout and stderr)."""
        if self.log_path is None or not os.path.exists(self.log_path):
            return ''
        with open(self.log_path, 'rb') as stream:
            return stream.read().decode('utf-8', errors='replace')

    def _signal(self, sig):
        try:
            os.killpg(self.process.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self, sig=signal.SIGINT, timeout=15.0):
        """Send ``sig`` to the session, wait up to ``timeout`` s (then SIGKILL); return rc."""
        if self.process is None:
            return None
        if self.process.poll() is None:
            self._signal(sig)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self._signal(signal.SIGKILL)
                self.process.wait()
                self.killed = True
        self._signal(signal.SIGKILL)  # whatever of its session outlived it
        if self._log is not None:
            self._log.close()
            self._log = None
        return self.process.returncode

    def close(self):
        """Stop the process if it runs and remove its log directory."""
        self.stop()
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None
            self.log_path = None

    def __enter__(self):
        """Return self."""
        return self

    def __exit__(self, *exc):
        """Stop and clean up."""
        self.close()
        return False

    def __del__(self):
        """Last resort: never leave the process running."""
        try:
            if self.alive():
                self._signal(signal.SIGKILL)
        except Exception:  # noqa: B902  (interpreter shutdown)
            pass

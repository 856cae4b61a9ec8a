"""
Test harness for the fivebar node tests (every package uses it).

- ROS domain isolation: :func:`allocate_domain_id` hands out a ROS_DOMAIN_ID in 10..100 that no
  other process holds (an exclusive ``fcntl.flock`` on ``/tmp/fivebar-ros-domain-<id>.lock``, kept
  for the process lifetime or until :func:`release_domain_id`), so concurrent pytest processes
  never share a domain. :func:`setup_test_domain` puts the process's own id and
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` into ``os.environ`` (call it before
  ``rclpy.init``); :func:`ros_env` builds the environment for a child process.
- Node processes: :class:`NodeProcess` starts an installed executable (as ``ros2 run`` would) in
  its own session with its output in a log file, and always stops it.
- Polling: :func:`wait_for`, and with rclpy :func:`spin_until` and :func:`call_service`.
- A recording client spun in a thread of its own: :class:`SpunClient` (/joint_states with the
  receive time, /diagnostics), for tests that block while the graph runs.
- Priority: the graph under test runs at the priority a control deployment gives it (the DAQ's
  loop process takes SCHED_FIFO itself): :class:`NodeProcess` starts its processes at
  :data:`NODE_NICENESS` and :func:`setup_test_domain` gives the test process (the probe: the
  user, the hand, the recorder) the same, where the process may (root or RLIMIT_NICE; else a
  warning, once). Other load on the machine (CI jobs, CPU hogs) runs at the ordinary 0, so a
  loaded machine delays the graph by a scheduling slice, not by every other runnable task's
  share. The control path (:data:`CONTROL_EXECUTABLES`: the DAQ nodes, the controllers, the
  haptic loop) runs at SCHED_RR :data:`GRAPH_RT_PRIORITY`, below the loop's SCHED_FIFO 50,
  where permitted: niceness alone did not hold the 200 Hz split graph at load 9 (its 50 ms
  DAQ watchdog tripped every few seconds and a wall rendered with several samples of delay
  instead of the one its passivity check assumes threw the device out; at SCHED_RR 10: no trip
  in 20 s at load 9-11). The kernel's RT throttling (95 % per period) bounds what they can
  take. ``FIVEBAR_TEST_NICENESS`` and ``FIVEBAR_TEST_RT_PRIORITY`` override them (0: as the
  caller, no real-time class).

This module imports rclpy only inside the functions that need it.

Example::

    from fivebar_testing import harness as testing

    domain = testing.setup_test_domain()
    with testing.NodeProcess() as node:
        node.start('fivebar_kinematics', 'kinematics_node', params={'frame_id': 'base'})
        assert node.wait_for_log('ready', timeout=10), node.log()
        ...  # rclpy.init(); create a client; testing.call_service(...)
    assert node.returncode == 0, node.log()
"""

import contextlib
import errno
import fcntl
import os
import random
import shutil
import signal
import subprocess
import tempfile
import threading
import time
import warnings

#: Niceness of the processes the tests start and of the test process (see the module docstring).
NODE_NICENESS = -10
#: SCHED_RR priority of the control path's processes (below the DAQ loop's SCHED_FIFO 50).
GRAPH_RT_PRIORITY = 10
#: The executables on the control path: they run at GRAPH_RT_PRIORITY.
CONTROL_EXECUTABLES = frozenset({'fake_hardware_node', 'daq_node', 'pid_controller_node',
                                 'force_controller_node', 'haptic_loop_node'})

DOMAIN_ID_MIN = 10
DOMAIN_ID_MAX = 100
LOCK_PATTERN = '/tmp/fivebar-ros-domain-{}.lock'

_held_locks = {}  # domain id -> open file descriptor holding the flock
_process_domain_id = None


def allocate_domain_id():
    """
    Return a ROS_DOMAIN_ID in 10..100 that no other process holds, and hold it.

    Each call hands out a further id. The lock is held until :func:`release_domain_id` or the end
    of the process (the kernel drops it even when the process is killed).

    :raises RuntimeError: if all ids are taken.
    """
    ids = list(range(DOMAIN_ID_MIN, DOMAIN_ID_MAX + 1))
    start = random.randrange(len(ids))
    for domain_id in ids[start:] + ids[:start]:
        if domain_id in _held_locks:
            continue
        path = LOCK_PATTERN.format(domain_id)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as error:
            os.close(fd)
            if error.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                continue
            raise
        os.ftruncate(fd, 0)
        os.write(fd, f'{os.getpid()}\n'.encode())
        _held_locks[domain_id] = fd
        return domain_id
    raise RuntimeError(
        f'no free ROS domain id in {DOMAIN_ID_MIN}..{DOMAIN_ID_MAX} '
        f'(all of {LOCK_PATTERN.format("*")} are locked)')


def release_domain_id(domain_id):
    """Release a domain id taken by :func:`allocate_domain_id` (no-op if not held)."""
    global _process_domain_id
    fd = _held_locks.pop(domain_id, None)
    if fd is not None:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
    if _process_domain_id == domain_id:
        _process_domain_id = None


def ros_env(domain_id, base=None):
    """
    Return a copy of ``base`` (default ``os.environ``) set up for a ROS child process.

    Sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, ``ROS_DOMAIN_ID=<domain_id>`` and
    ``PYTHONUNBUFFERED=1`` (so the log shows output as it happens).
    """
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(int(domain_id))
    env['PYTHONUNBUFFERED'] = '1'
    return env


def setup_test_domain():
    """
    Give this process its own ROS domain: set it in ``os.environ`` and return the id.

    Call before ``rclpy.init()``. Repeated calls return the same id. Child processes started by
    :class:`NodeProcess` without an explicit ``env`` join this domain. The process also takes
    the graph's priority (:func:`prioritize_this_process`): it is the probe of the graph.
    """
    global _process_domain_id
    if _process_domain_id is None:
        _process_domain_id = allocate_domain_id()
        prioritize_this_process()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(_process_domain_id)
    return _process_domain_id


def graph_niceness():
    """Return the niceness for the graph under test (``FIVEBAR_TEST_NICENESS`` or the default)."""
    value = os.environ.get('FIVEBAR_TEST_NICENESS', '').strip()
    if not value:
        return NODE_NICENESS
    try:
        return max(-20, min(19, int(value)))
    except ValueError:
        raise ValueError(f'FIVEBAR_TEST_NICENESS must be an integer -20..19, got {value!r}')


def graph_rt_priority():
    """Return the control path's SCHED_RR priority (``FIVEBAR_TEST_RT_PRIORITY``; 0: none)."""
    value = os.environ.get('FIVEBAR_TEST_RT_PRIORITY', '').strip()
    if not value:
        return GRAPH_RT_PRIORITY
    try:
        return max(0, min(49, int(value)))
    except ValueError:
        raise ValueError(f'FIVEBAR_TEST_RT_PRIORITY must be an integer 0..49, got {value!r}')


def may_set_rt_priority(priority):
    """Return whether a child of this process may run at SCHED_RR ``priority`` (no warning)."""
    import resource
    if priority <= 0 or not hasattr(os, 'SCHED_RR'):
        return False
    if os.geteuid() == 0:
        return True
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return soft == resource.RLIM_INFINITY or soft >= priority


_nice_warned = False


def may_set_niceness(niceness):
    """
    Return whether this process may give itself (or a child) ``niceness``; warn once if not.

    Raising the niceness (lower priority) is always allowed; lowering it below the current one
    needs root (CAP_SYS_NICE) or an RLIMIT_NICE soft limit of at least ``20 - niceness``.
    """
    global _nice_warned
    import resource
    if niceness >= os.getpriority(os.PRIO_PROCESS, 0) or os.geteuid() == 0:
        return True
    soft, _ = resource.getrlimit(resource.RLIMIT_NICE)
    if soft == resource.RLIM_INFINITY or soft >= 20 - niceness:
        return True
    if not _nice_warned:
        _nice_warned = True
        warnings.warn(f'fivebar.testing: niceness {niceness} not permitted (not root, '
                      f'RLIMIT_NICE {soft}): the graph under test runs at the ordinary priority '
                      'and a loaded machine may starve it', RuntimeWarning, stacklevel=2)
    return False


def prioritize_this_process(niceness=None):
    """
    Give this process (its calling thread and the threads it starts later) ``niceness``.

    Default :func:`graph_niceness`. Returns the niceness in effect afterwards.
    """
    niceness = graph_niceness() if niceness is None else int(niceness)
    if niceness != os.getpriority(os.PRIO_PROCESS, 0) and may_set_niceness(niceness):
        try:
            os.setpriority(os.PRIO_PROCESS, 0, niceness)
        except OSError as error:
            warnings.warn(f'fivebar.testing: niceness {niceness} not set: {error}',
                          RuntimeWarning, stacklevel=2)
    return os.getpriority(os.PRIO_PROCESS, 0)


def executable_path(package, executable):
    """
    Return ``<prefix>/lib/<package>/<executable>`` of an installed package (as ros2 run).

    :raises FileNotFoundError: if the package is not in the ament index or has no such
        executable.
    """
    from ament_index_python.packages import get_package_prefix
    from ament_index_python.packages import PackageNotFoundError
    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError as error:
        raise FileNotFoundError(
            f'package {package!r} not found in AMENT_PREFIX_PATH: build the workspace and '
            f'source install/setup.bash (or env.sh)') from error
    path = os.path.join(prefix, 'lib', package, executable)
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        raise FileNotFoundError(f'no executable {executable!r} in {os.path.dirname(path)}')
    return path


def wait_for(predicate, timeout, interval=0.05):
    """
    Poll ``predicate()`` until it is true or ``timeout`` seconds pass; return whether it was.

    The predicate is evaluated at least once, and once more at the deadline.
    """
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return bool(predicate())
        time.sleep(min(interval, remaining))


def write_params_file(params, path):
    """
    Write ``params`` as a ROS 2 parameter file for every node (``/**: ros__parameters:``).

    Values may be numpy scalars or arrays and tuples (written as plain numbers and lists).
    The harness imports no fivebar package (every package's tests use it), so the conversion
    is here and not fivebar_parameters.spec.plain's.
    """
    import yaml
    values = {}
    for name, value in dict(params).items():
        value = value.tolist() if hasattr(value, 'tolist') else value
        if isinstance(value, (list, tuple)):
            value = [v.tolist() if hasattr(v, 'tolist') else v for v in value]
        values[name] = value
    with open(path, 'w', encoding='utf-8') as stream:
        yaml.safe_dump({'/**': {'ros__parameters': values}}, stream, default_flow_style=False)
    return path


class NodeProcess:
    """
    A node (or any command) run in a subprocess of its own session, always cleaned up.

    Output (stdout and stderr) goes to a log file in a private temporary directory, removed on
    :meth:`close` / ``__exit__`` (which also stop the process). Use as a context manager::

        with NodeProcess() as node:
            node.start('fivebar_kinematics', 'kinematics_node', params={...})
            assert node.wait_for_log('ready', 10), node.log()
    """

    def __init__(self, name=None):
        """Create an unstarted process holder; ``name`` labels the log (default: executable)."""
        self.name = name
        self.process = None
        self.command = None
        self.killed = False
        self._dir = None
        self._log_file = None
        self.log_path = None
        self.params_path = None

    # -- starting ------------------------------------------------------------------------------
    def start(self, package, executable, params=None, args=None, env=None):
        """
        Start ``<prefix>/lib/<package>/<executable>`` as ``ros2 run`` would; return self.

        :param params: dict of parameters, written to a temporary YAML file for every node
            (``/**: ros__parameters:``) and passed with ``--ros-args --params-file``.
        :param args: further command-line arguments (before the parameter file arguments).
        :param env: environment; default :func:`ros_env` of this process's test domain
            (:func:`setup_test_domain`), so an in-process rclpy client shares the domain.
        """
        command = [executable_path(package, executable)] + [str(a) for a in (args or [])]
        if self.name is None:
            self.name = executable
        self._make_dir()
        if params is not None:
            self.params_path = write_params_file(params, os.path.join(self._dir, 'params.yaml'))
            command += ['--ros-args', '--params-file', self.params_path]
        rt = graph_rt_priority() if executable in CONTROL_EXECUTABLES else 0
        return self.start_command(command, env=env, rt_priority=rt)

    def start_command(self, command, env=None, niceness=None, rt_priority=0):
        """
        Start an arbitrary command (list of strings) the same way; return self.

        ``niceness``: of the process and its children (default :func:`graph_niceness`; not
        applied, with a warning, where this process may not). ``rt_priority`` > 0: run it at
        SCHED_RR of that priority instead, where permitted (else at ``niceness``).
        """
        if self.process is not None:
            raise RuntimeError(f'{self.name}: already started')
        if env is None:
            env = ros_env(setup_test_domain())
        if self.name is None:
            self.name = os.path.basename(str(command[0]))
        self._make_dir()
        self.command = [str(part) for part in command]
        self.log_path = os.path.join(self._dir, 'output.log')
        self._log_file = open(self.log_path, 'wb')
        niceness = graph_niceness() if niceness is None else int(niceness)
        run = self.command
        nice = shutil.which('nice')
        chrt = shutil.which('chrt')
        if chrt and may_set_rt_priority(rt_priority):
            # chrt(1) sets the class and execs the command: same pid, inherited by children
            run = [chrt, '--rr', str(int(rt_priority))] + run
        elif (nice and niceness != os.getpriority(os.PRIO_PROCESS, 0)
                and may_set_niceness(niceness)):
            # nice(1) sets it and execs the command: same pid, inherited by every child
            # (no preexec_fn: this process has threads)
            run = [nice, '-n', str(niceness - os.getpriority(os.PRIO_PROCESS, 0))] + run
        self.process = subprocess.Popen(
            run, stdin=subprocess.DEVNULL, stdout=self._log_file,
            stderr=subprocess.STDOUT, env=env, start_new_session=True)
        return self

    def _make_dir(self):
        """Create the private temporary directory (log, parameter file) once."""
        if self._dir is None:
            self._dir = tempfile.mkdtemp(prefix=f'fivebar-{self.name or "proc"}-')

    # -- observing -----------------------------------------------------------------------------
    @property
    def pid(self):
        """Process id, or None before :meth:`start`."""
        return None if self.process is None else self.process.pid

    @property
    def returncode(self):
        """Exit status (negative: killed by that signal), or None while running/unstarted."""
        return None if self.process is None else self.process.poll()

    def alive(self):
        """Return True while the process runs."""
        return self.process is not None and self.process.poll() is None

    def log(self):
        """Return the output logged so far (stdout and stderr, decoded leniently)."""
        if self.log_path is None or not os.path.exists(self.log_path):
            return ''
        with open(self.log_path, 'rb') as stream:
            return stream.read().decode('utf-8', errors='replace')

    def wait_for_log(self, substring, timeout):
        """
        Wait until ``substring`` appears in the log; return whether it did.

        Returns False early when the process has exited without printing it.
        """
        def seen_or_dead():
            """Return True once the text is there or the process is gone."""
            return substring in self.log() or not self.alive()
        wait_for(seen_or_dead, timeout, interval=0.05)
        return substring in self.log()

    # -- stopping ------------------------------------------------------------------------------
    def _signal_group(self, sig):
        """Send ``sig`` to the process group (the node and any children); ignore if gone."""
        try:
            os.killpg(self.process.pid, sig)
        except (ProcessLookupError, PermissionError):
            try:
                self.process.send_signal(sig)
            except ProcessLookupError:
                pass

    def stop(self, sig=signal.SIGINT, timeout=10.0):
        """
        Send ``sig``, wait up to ``timeout`` s, then SIGKILL; return the exit status.

        When SIGKILL was needed, :attr:`killed` is set, a note is appended to the log and a
        warning is issued. Leftover processes of the session are killed too. Returns None if
        the process was never started.
        """
        if self.process is None:
            return None
        if self.process.poll() is None:
            self._signal_group(sig)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self._signal_group(signal.SIGKILL)
                self.process.wait()
                self.killed = True
                note = (f'{self.name}: no exit {timeout:g} s after '
                        f'{signal.Signals(sig).name}; sent SIGKILL')
                self._append_log(f'\n[fivebar.testing] {note}\n')
                warnings.warn(note, RuntimeWarning, stacklevel=2)
        # whatever is left of the session (children that outlived the main process)
        try:
            os.killpg(self.process.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        return self.process.returncode

    def _append_log(self, text):
        """Append a harness note to the log file."""
        if self.log_path is not None:
            with open(self.log_path, 'ab') as stream:
                stream.write(text.encode())

    def close(self):
        """Stop the process (if running) and remove the temporary directory."""
        self.stop()
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None
            self.log_path = None

    def __enter__(self):
        """Return self."""
        return self

    def __exit__(self, exc_type, exc, traceback):
        """Stop the process and remove its temporary directory."""
        self.close()
        return False

    def __del__(self):
        """Last resort: never leave the process running."""
        try:
            if self.process is not None and self.process.poll() is None:
                self._signal_group(signal.SIGKILL)
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


def spin_until(node, predicate, timeout, interval=0.05, executor=None):
    """Spin ``node`` (rclpy) until ``predicate()`` is true or ``timeout`` s pass; return it."""
    import rclpy

    def spun():
        """Spin once, then evaluate the predicate."""
        if executor is not None:
            executor.spin_once(timeout_sec=interval)
        else:
            rclpy.spin_once(node, timeout_sec=interval)
        return predicate()
    return predicate() or wait_for(spun, timeout, interval=0.0)


def call_service(node, client, request, timeout=5.0):
    """
    Call an rclpy service client synchronously (spinning ``node``); return the response.

    Waits up to ``timeout`` s for the service and then for the answer.

    :raises TimeoutError: if the service does not appear or does not answer in time.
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


class SpunClient:
    """
    An rclpy node in a context of its own, spun in a daemon thread; records the DAQ's topics.

    Records ``/joint_states`` as ``(receive time, JointState)`` and ``/diagnostics`` (both
    under :attr:`lock`). Subclasses add their publishers and clients in ``__init__`` after
    ``super().__init__(name)`` and then call :meth:`start_spinning` (entities are not created
    while the executor runs). :meth:`close` stops the thread, destroys the node, shuts the
    context down and drops every rclpy object the instance holds.
    """

    def __init__(self, name):
        """Create the node ``name`` in this process's test domain (not spun yet)."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState
        setup_test_domain()
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.lock = threading.Lock()
        self.states = []  # (receive time, JointState)
        self.diagnostics = []
        self.node.create_subscription(JointState, '/joint_states', self._on_state, 100)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = None

    def start_spinning(self):
        """Start the spin thread (call once, after creating the subclass's entities)."""
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        """Spin until :meth:`close`."""
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.02)

    def _on_state(self, msg):
        """Record a joint state with its receive time."""
        with self.lock:
            self.states.append((time.monotonic(), msg))

    def _on_diag(self, msg):
        """Record a /diagnostics array."""
        with self.lock:
            self.diagnostics.append(msg)

    def clear(self):
        """Forget what was recorded."""
        with self.lock:
            self.states.clear()
            self.diagnostics.clear()

    def last(self):
        """Return the newest joint state, or None."""
        with self.lock:
            return self.states[-1][1] if self.states else None

    def count(self):
        """Return how many joint states were recorded."""
        with self.lock:
            return len(self.states)

    def since(self, t0):
        """Return the ``(receive time, joint state)`` pairs received at or after ``t0``."""
        with self.lock:
            return [(t, msg) for t, msg in self.states if t >= t0]

    def diagnostic_values(self, node_name):
        """Return the key/values of the newest /diagnostics status naming ``node_name``."""
        with self.lock:
            arrays = list(self.diagnostics)
        for array in reversed(arrays):
            for status in array.status:
                if node_name in status.name:
                    return {kv.key: kv.value for kv in status.values}
        return {}

    def close(self):
        """Stop spinning, destroy the node and its context, drop the rclpy objects."""
        import gc
        import rclpy
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
        # collect the rclpy objects here: a later fork (flake8's process pool) must not
        # garbage-collect DDS handles in the child
        for name, value in list(vars(self).items()):
            if type(value).__module__.startswith('rclpy'):
                setattr(self, name, None)
        gc.collect()


@contextlib.contextmanager
def node_graph(starts, make_probe, ready, timeout=30.0, before_close=None):
    """
    Run a graph of node processes with an in-process rclpy probe; always clean up.

    Sets up this process's test domain, ``rclpy.init()``, starts one :class:`NodeProcess` per
    entry of ``starts`` (a ``(package, executable)`` or ``(package, executable, params)``
    tuple, or a callable that starts the given NodeProcess itself), builds the probe with
    ``make_probe()`` (an object with a ``node`` attribute), spins it until ``ready(probe)``
    (AssertionError with every log after ``timeout`` s) and yields ``(probe, procs)``. On the
    way out: ``before_close(probe)`` (errors ignored), every process stopped, the probe's node
    destroyed, rclpy shut down.
    """
    import rclpy
    setup_test_domain()
    rclpy.init()
    procs = []
    probe = None
    try:
        for start in starts:
            proc = NodeProcess()
            procs.append(proc)
            if callable(start):
                start(proc)
            else:
                package, executable, *params = start
                proc.start(package, executable, params=params[0] if params else None)
        probe = make_probe()
        assert spin_until(probe.node, lambda: ready(probe), timeout, interval=0.01), \
            '\n'.join(f'--- {p.name}\n{p.log()}' for p in procs)
        yield probe, procs
    finally:
        if probe is not None and before_close is not None:
            try:
                before_close(probe)
            except Exception:  # noqa: B902  cleanup must go on
                pass
        for proc in procs:
            proc.close()
        if probe is not None:
            probe.node.destroy_node()
        rclpy.try_shutdown()


def republish_until(node, publish, predicate, timeout, every=0.5):
    """
    Call ``publish()`` every ``every`` s, spinning ``node``, until ``predicate()``; return it.

    For commands whose effect is asynchronous (e.g. a Cartesian target that goes through the
    inverse kinematics service before the controller shows it).
    """
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        publish()
        spin_until(node, predicate, min(every, max(0.0, deadline - time.monotonic())))
    return predicate()

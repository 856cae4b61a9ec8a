"""
Check the rig's DAQ wiring with torque pulses (``ros2 run fivebar_bringup commission``).

Usage::

    commission [--daq-node NAME] [--output FILE] [--fraction F] [--target-angle RAD]
               [--max-angle RAD] [--plant-file YAML] [--no-ramps] [--bag DIR] [--timeout S]

With the device at rest at its home pose (where the DAQ node's counters started) and the DAQ
node (``daq_node`` on the rig, ``fake_hardware_node`` in simulation) active, and no controller
running, it drives the DAQ node the way the controller does: it answers every /joint_states
sample with a /fivebar/effort_command stamped with it, from the procedure of
:mod:`fivebar_analysis.commissioning` (torque doublets per motor of at most 20 % of
``torque_limit``, bounded in time and angle, then breakaway ramps), and stops with zero torque
on any surprise (e-stop, the DAQ's watchdog, motion beyond ``--max-angle``, stale joint states,
another node commanding torque, Ctrl+C). Then it explains what it saw with the plant model
(``--plant-file``: a parameter file with ``plant.*``, e.g. an identified one; else the DAQ node's
own ``plant.*`` where it declares them, i.e. fake_hardware_node; else the defaults) and prints
one line: passed, or the fault and the parameter to change (``encoder_signs``, ``ao_channels``,
a dead encoder or amplifier, a motor wired backwards).

The result file (``--output``, default ``~/.ros/fivebar/commissioning.yaml``) records passed or
failed, the date, the DAQ node and the wiring parameters it checked (``encoder_signs``,
``ao_device``, ``ao_channels``, ``encoder_device``, ``encoder_counters``, ``encoder_terminals``,
``pulses_per_rev``, ...), the plan and the findings (amount and coupling per motor, counts per
radian seen, breakaway friction). ``pid_controller_node`` with ``require_commissioning: true``
(the rig's launch file) refuses to activate until that file says passed. ``--bag`` also writes
the samples and commands as a rosbag2 session.

Exit status: 0 passed; 1 failed (a fault diagnosed, or aborted); 2 refused before driving
anything (no DAQ node, not active, a controller is publishing, bad arguments).
"""

import argparse
import dataclasses
import datetime
import math
import os
import sys
import time

from fivebar_analysis import commissioning as comm
from fivebar_controller.commissioning import DEFAULT_FILE, expand, FORMAT_KEY, FORMAT_VERSION
from fivebar_dynamics.plant import PlantParams
from fivebar_kinematics import rig
from fivebar_kinematics.params import geometry_from, RIG_SPEC
import yaml

#: The node name rmw reports for an endpoint whose node is not discovered yet.
_UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'

#: DAQ nodes looked for when --daq-node is not given.
DAQ_NODES = ('daq_node', 'fake_hardware_node')
#: The DAQ wiring parameters recorded in the result file (those the node declares).
WIRING = ('encoder_signs', 'ao_device', 'ao_channels', 'enable_line', 'encoder_device',
          'encoder_counters', 'encoder_terminals', 'pulses_per_rev', 'initial_angle_deg',
          'rate_hz', 'volts_per_nm', 'voltage_limit', 'torque_limit')
#: fake_hardware_node's simulated faults (recorded too when declared).
FAULTS = ('fault.encoder_sign', 'fault.swap_outputs', 'fault.dead_encoder',
          'fault.dead_amplifier', 'fault.motor_reversed')


#: SCHED_FIFO priority of the tool (below the DAQ loop's default 50).
REALTIME_PRIORITY = 40


def raise_priority(priority):
    """Return how this process is scheduled after asking for SCHED_FIFO ``priority``."""
    if priority <= 0:
        return 'normal scheduling'
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:
        return f'normal scheduling (SCHED_FIFO {priority} refused: {exc.__class__.__name__})'
    return f'SCHED_FIFO {priority}'


class Refused(Exception):
    """Commissioning cannot start; the message is one line (exit status 2)."""


def parse_args(argv):
    """Return the parsed command line."""
    parser = argparse.ArgumentParser(
        prog='commission', description='Check the DAQ wiring of the five-bar with torque '
        'pulses and write the commissioning result the controller gate reads.')
    parser.add_argument('--daq-node', default='', help='the DAQ node (default: daq_node or '
                        'fake_hardware_node, whichever runs)')
    parser.add_argument('--output', default=DEFAULT_FILE, help='result file (YAML; default '
                        f'{DEFAULT_FILE})')
    parser.add_argument('--fraction', type=float, default=comm.PULSE_FRACTION,
                        help='pulse torque as a fraction of torque_limit (at most '
                        f'{comm.MAX_FRACTION:g}; default {comm.PULSE_FRACTION:g})')
    parser.add_argument('--target-angle', type=float, default=comm.TARGET_ANGLE,
                        help='peak motion of a pulse in the model (rad; default '
                        f'{comm.TARGET_ANGLE:g})')
    parser.add_argument('--max-angle', type=float, default=comm.MAX_ANGLE,
                        help='abort when a joint is this far from the start (rad; default '
                        f'{comm.MAX_ANGLE:g})')
    parser.add_argument('--plant-file', default='', help='parameter file with plant.* (the '
                        'model the motion is compared with)')
    parser.add_argument('--no-ramps', action='store_true', help='skip the breakaway ramps '
                        '(the run cannot pass without them)')
    parser.add_argument('--bag', default='', help='also write the samples and commands as a '
                        'rosbag2 session at this path')
    parser.add_argument('--realtime-priority', type=int, default=REALTIME_PRIORITY,
                        help='SCHED_FIFO priority of this process where granted, below the '
                        "DAQ loop's (a late answer stretches a pulse); 0: normal scheduling "
                        f'(default {REALTIME_PRIORITY})')
    parser.add_argument('--timeout', type=float, default=15.0,
                        help='how long to wait for the DAQ node and its joint states (s)')
    args = parser.parse_args(argv)
    for name in ('fraction', 'target_angle', 'max_angle', 'timeout'):
        value = getattr(args, name)
        if not math.isfinite(value) or value <= 0.0:
            raise Refused(f'--{name.replace("_", "-")} must be a positive number, got {value}')
    if not 0 <= args.realtime_priority <= 99:
        raise Refused(f'--realtime-priority must be in 0..99, got {args.realtime_priority}')
    if args.fraction > comm.MAX_FRACTION:
        raise Refused(f'--fraction {args.fraction:g} is above {comm.MAX_FRACTION:g} of '
                      'torque_limit (commissioning pulses stay small)')
    return args


def plant_from_file(path):
    """Return the ``plant.*`` values (without the prefix) of a ROS parameter file."""
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except (OSError, yaml.YAMLError) as exc:
        raise Refused(f'--plant-file {path}: {" ".join(str(exc).split())[:200]}') from None
    found = {}

    def walk(node):
        if isinstance(node, dict):
            params = node.get('ros__parameters')
            if isinstance(params, dict):
                for key, value in params.items():
                    if isinstance(key, str) and key.startswith('plant.'):
                        found[key[len('plant.'):]] = value
                    elif key == 'plant' and isinstance(value, dict):
                        found.update(value)
            for value in node.values():
                walk(value)
    walk(document)
    if not found:
        raise Refused(f'--plant-file {path} holds no plant.* parameters')
    return found


def plant_model(values, plant_file):
    """Return (PlantParams, where it came from)."""
    try:
        if plant_file:
            return PlantParams.from_dict(plant_from_file(plant_file)), plant_file
        own = {k[len('plant.'):]: v for k, v in values.items() if k.startswith('plant.')}
        if own:
            return PlantParams.from_dict(own), 'the DAQ node\'s plant.*'
    except ValueError as exc:
        raise Refused(f'plant model: {" ".join(str(exc).split())[:200]}') from None
    return PlantParams(), 'the default plant.* (not identified)'


class Commissioner:
    """The ROS side: finds the DAQ node, reads its parameters, runs the procedure."""

    def __init__(self, node, args, say):
        """Keep the rclpy ``node`` and the arguments; ``say(text)`` prints progress."""
        self.node = node
        self.args = args
        self.say = say
        self.daq = ''
        self.values = {}
        self.procedure = None
        self.sent = []      # (stamp ns, tau0, tau1)
        self.received = []  # (stamp ns, q, v, effort)
        self._last_rx = None
        self._pub = None

    # ------------------------------------------------------------------ discovery
    def _call(self, srv_type, name, request, timeout):
        import rclpy
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise Refused(f'service {name} not available within {timeout:g} s')
            future = client.call_async(request)
            rclpy.spin_until_future_complete(self.node, future, timeout_sec=timeout)
            if not future.done() or future.result() is None:
                raise Refused(f'service {name} did not answer within {timeout:g} s')
            return future.result()
        finally:
            self.node.destroy_client(client)

    def find_daq(self):
        """Return the DAQ node's full name (waits up to --timeout)."""
        import rclpy
        wanted = (self.args.daq_node.lstrip('/'),) if self.args.daq_node else DAQ_NODES
        ns = self.node.get_namespace().rstrip('/')
        deadline = time.monotonic() + self.args.timeout
        while time.monotonic() < deadline:
            for name, namespace in self.node.get_node_names_and_namespaces():
                if name in wanted and namespace.rstrip('/') == ns:
                    return f'{ns}/{name}'
            rclpy.spin_once(self.node, timeout_sec=0.1)
        raise Refused(f'no DAQ node ({" or ".join(wanted)}) in namespace {ns or "/"} within '
                      f'{self.args.timeout:g} s: start daq_node (the rig) or '
                      'fake_hardware_node')

    def read_parameters(self, daq):
        """Return the DAQ node's parameter values (rig, wiring, plant.*, faults)."""
        from rcl_interfaces.srv import GetParameters, ListParameters
        from rclpy.parameter import parameter_value_to_python
        listed = set(self._call(ListParameters, f'{daq}/list_parameters',
                                ListParameters.Request(), self.args.timeout).result.names)
        names = sorted(n for n in listed if n in RIG_SPEC or n in WIRING or n in FAULTS
                       or n.startswith('plant.'))
        missing = [n for n in RIG_SPEC.names if n not in listed]
        if missing:
            raise Refused(f'{daq} does not declare the rig parameters {missing}: not a '
                          'fivebar DAQ node')
        answer = self._call(GetParameters, f'{daq}/get_parameters',
                            GetParameters.Request(names=names), self.args.timeout)
        values = {}
        for name, value in zip(names, answer.values):
            v = parameter_value_to_python(value)
            values[name] = list(v) if isinstance(v, (list, tuple)) or hasattr(v, 'tolist') \
                else v
        return values

    def check_state(self, daq):
        """Refuse unless the DAQ node is active and nobody else commands torque."""
        from lifecycle_msgs.srv import GetState
        state = self._call(GetState, f'{daq}/get_state', GetState.Request(),
                           self.args.timeout).current_state.label
        if state != 'active':
            raise Refused(f'{daq} is {state}, not active: activate it (ros2 lifecycle set '
                          f'{daq} activate) with the device at home')
        topic = self.node.resolve_topic_name('fivebar/effort_command')
        deadline = time.monotonic() + self.args.timeout
        while True:
            infos = [info for info in self.node.get_publishers_info_by_topic(topic)
                     if info.node_name != self.node.get_name()]
            # discovery can list an endpoint before its node's name (rmw's placeholder):
            # wait for the name rather than refuse a node we cannot name yet
            if all(info.node_name != _UNKNOWN_NODE for info in infos) \
                    or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        others = sorted({(info.node_namespace.rstrip('/') + '/' + info.node_name)
                         for info in infos})
        for other in others:
            # an inactive lifecycle controller (e.g. refused by the commissioning gate) has a
            # publisher but sends nothing; anything else could drive the motors meanwhile
            try:
                label = self._call(GetState, f'{other}/get_state', GetState.Request(),
                                   min(5.0, self.args.timeout)).current_state.label
            except Refused:
                label = 'not a lifecycle node'
            if label == 'active' or label == 'not a lifecycle node':
                raise Refused(f'{other} ({label}) publishes on {topic}: stop it (or deactivate '
                              'the controller) before commissioning')
            self.say(f'{other} is {label}: it publishes no effort command')

    # ------------------------------------------------------------------ the run
    def _on_joint_state(self, msg):
        from sensor_msgs.msg import JointState
        proc = self.procedure
        if proc is None or proc.done:
            return
        try:
            index = [list(msg.name).index(n) for n in rig.JOINT_NAMES]
            q = tuple(float(msg.position[i]) for i in index)
            v = tuple(float(msg.velocity[i]) for i in index) if len(msg.velocity) == \
                len(msg.name) else (0.0, 0.0)
            e = tuple(float(msg.effort[i]) for i in index) if len(msg.effort) == \
                len(msg.name) else (math.nan, math.nan)
        except (ValueError, IndexError):
            tau = proc.abort(f'malformed joint state: names {list(msg.name)}')
            q = v = e = (math.nan, math.nan)
        else:
            stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            tau = proc.step(comm.Sample(stamp, q, v, e))
        self._last_rx = time.monotonic()
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.received.append((ns, q, v, e))
        out = JointState()
        out.header.stamp = msg.header.stamp
        out.name = list(rig.JOINT_NAMES)
        out.effort = [float(tau[0]), float(tau[1])]
        self._pub.publish(out)
        self.sent.append((ns, float(tau[0]), float(tau[1])))

    def zero(self, times=3):
        """Publish zero torque a few times (the DAQ's watchdog zeroes it anyway)."""
        from sensor_msgs.msg import JointState
        if self._pub is None:
            return
        for _ in range(times):
            msg = JointState()
            msg.header.stamp = self.node.get_clock().now().to_msg()
            msg.name = list(rig.JOINT_NAMES)
            msg.effort = [0.0, 0.0]
            try:
                self._pub.publish(msg)
            except Exception:  # noqa: B902 - best effort on the way out
                return

    def run(self, plan, decide, stop):
        """Drive the procedure until it is done; return it."""
        import rclpy
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        self._pub = self.node.create_publisher(
            JointState, 'fivebar/effort_command',
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.procedure = comm.Procedure(plan, decide_ramps=decide, log=self.say)
        self.node.create_subscription(JointState, 'joint_states', self._on_joint_state, 10)
        start = time.monotonic()
        proc = self.procedure
        try:
            while not proc.done:
                rclpy.spin_once(self.node, timeout_sec=0.01)
                now = time.monotonic()
                if stop():
                    proc.abort('stopped by a signal')
                elif self._last_rx is None:
                    if now - start > self.args.timeout:
                        proc.abort(f'no joint states within {self.args.timeout:g} s')
                elif now - self._last_rx > plan.stale_after:
                    proc.abort(f'joint states stale: none for {now - self._last_rx:.3f} s '
                               f'(more than {plan.stale_after:g} s)')
        finally:
            self.zero()
        return proc


def write_bag(path, received, sent):
    """Write the samples and the commands as a rosbag2 session."""
    from fivebar_bringup import bagio
    topics = {bagio.JOINT_STATES: bagio.SESSION_TOPICS[bagio.JOINT_STATES],
              bagio.EFFORT_COMMAND: bagio.SESSION_TOPICS[bagio.EFFORT_COMMAND]}
    with bagio.open_writer(path, topics=topics) as writer:
        for ns, q, v, e in received:
            writer.write_msg(bagio.JOINT_STATES, ns,
                             bagio.joint_state(ns, position=q, velocity=v, effort=e))
        for ns, t0, t1 in sent:
            writer.write_msg(bagio.EFFORT_COMMAND, ns,
                             bagio.joint_state(ns, effort=(t0, t1)))


def result_document(daq, values, model_source, plan, diagnosis, procedure):
    """Return the result file's content (plain data)."""
    wiring = {k: values[k] for k in WIRING if k in values}
    if 'pulses_per_rev' in values:
        wiring['counts_per_rev'] = 4 * int(values['pulses_per_rev'])
    document = {
        FORMAT_KEY: FORMAT_VERSION,
        'passed': bool(diagnosis.passed),
        'date': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
        'diagnosis': diagnosis.line,
        'fault': diagnosis.fault,
        'daq_node': daq,
        'backend': 'simulated' if any(k.startswith('plant.') for k in values) else 'nidaqmx',
        'wiring': wiring,
        'model': model_source,
        'plan': {'torque_nm': plan.torque, 'half_s': plan.half,
                 'model_peak_rad': list(plan.predicted_peak), 'max_angle_rad': plan.max_angle,
                 'ramp_rate_nm_per_s': plan.ramp_rate, 'ramp_max_nm': plan.ramp_max},
        'aborted': procedure.aborted,
        'max_command_lag_s': round(float(procedure.max_lag), 4),
        'samples': len(procedure.samples),
        'findings': diagnosis.findings,
    }
    faults = {k: values[k] for k in FAULTS if k in values}
    if faults:
        document['simulated_faults'] = faults
    return _plain(document)


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, 'item'):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_result(path, document):
    """Write ``document`` as YAML at ``path`` (its directory created), atomically."""
    full = expand(path)
    os.makedirs(os.path.dirname(full) or '.', exist_ok=True)
    tmp = f'{full}.tmp{os.getpid()}'
    with open(tmp, 'w', encoding='utf-8') as stream:
        yaml.safe_dump(document, stream, sort_keys=False, default_flow_style=None, width=99)
    os.replace(tmp, full)
    return full


def main(argv=None):
    """Entry point of ``ros2 run fivebar_bringup commission``; returns/exits 0, 1 or 2."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from fivebar_parameters.ros import StopSignals

    def say(text):
        print(f'commission: {text}', flush=True)

    argv = sys.argv[1:] if argv is None else list(argv)
    from rclpy.utilities import remove_ros_args
    own = remove_ros_args(['commission'] + argv)[1:]
    try:
        args = parse_args(own)
    except Refused as exc:
        print(f'commission: {exc}', file=sys.stderr, flush=True)
        sys.exit(2)
    status = 2
    scheduling = raise_priority(args.realtime_priority)  # before rclpy: its threads inherit it
    with StopSignals() as stop:
        rclpy.init(args=['commission'] + argv,
                   signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node('fivebar_commission')
        tool = Commissioner(node, args, say)
        try:
            daq = tool.find_daq()
            say(f'DAQ node {daq}; this process: {scheduling}')
            values = tool.read_parameters(daq)
            tool.check_state(daq)
            model, source = plant_model(values, args.plant_file)
            geometry = geometry_from(values)
            ppr = int(values.get('pulses_per_rev', rig.PULSES_PER_REV))
            home = math.radians(float(values.get('initial_angle_deg', rig.INITIAL_ANGLE_DEG)))
            try:
                plan = comm.plan_pulses(model, geometry, float(values['torque_limit']),
                                        args.fraction, args.target_angle, args.max_angle,
                                        float(values.get('rate_hz', rig.RATE_HZ)),
                                        2.0 * math.pi / (4 * ppr), (home, home))
            except ValueError as exc:
                raise Refused(str(exc)) from None
            if args.no_ramps:
                plan = dataclasses.replace(plan, ramps=False)
            say(f'model: {source}')
            say(f'plan: {plan.summary()}')
            proc = tool.run(plan, comm.ramps_safe(plan), stop.is_set)
            diagnosis = comm.diagnose(proc.segments, model, geometry, plan, values,
                                      proc.aborted, proc.ramps_skipped, 4 * ppr, proc.noise)
            if args.no_ramps and diagnosis.passed:
                diagnosis.passed = False
                diagnosis.fault = 'no_ramps'
                diagnosis.line = ('wiring right, but --no-ramps: breakaway friction not '
                                  'measured, so commissioning is not passed')
            path = write_result(args.output, result_document(daq, values, source, plan,
                                                             diagnosis, proc))
            if args.bag:
                write_bag(args.bag, tool.received, tool.sent)
                say(f'wrote {args.bag} ({len(tool.received)} joint states, '
                    f'{len(tool.sent)} commands)')
            say(f'wrote {path}')
            print(('commission: PASSED: ' if diagnosis.passed else 'commission: FAILED: ')
                  + diagnosis.line, flush=True)
            status = 0 if diagnosis.passed else 1
        except Refused as exc:
            print(f'commission: refused: {exc}', file=sys.stderr, flush=True)
            status = 2
        except KeyboardInterrupt:
            tool.zero()
            print('commission: interrupted (zero torque sent)', file=sys.stderr, flush=True)
            status = 1
        finally:
            tool.zero()
            node.destroy_node()
            rclpy.try_shutdown()
    sys.exit(status)


if __name__ == '__main__':
    main()

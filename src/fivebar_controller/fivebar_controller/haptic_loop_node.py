"""
haptic_loop_node: the DAQ node and the controller in one process, the law in the I/O cycle.

On the 2-core target a 1 kHz loop does not survive crossing processes (the hardware node falls
short of its rate and a large share of the joint states gets no answer; the README's benchmark
table has the figures of bench/bench_haptic_loop.py). Here one process holds two nodes on one
SingleThreadedExecutor:

* a :class:`fivebar_daq.daq_node.HardwareNode` (``--backend simulated`` → node
  ``fake_hardware_node``, the default; ``--backend nidaqmx`` → ``daq_node``), and
* a :class:`fivebar_controller.pid_controller_node.PidControllerNode` built with
  ``inprocess=True`` (node ``pid_controller_node``, or ``force_controller_node`` with
  ``--mode force``), a lifecycle node of its own: with ``autostart`` (default true) it is
  walked to active before the hardware starts; otherwise drive it through its lifecycle
  services (while it is not active the DAQ's command topic and watchdog decide the output).

Law in the loop process (the hardware node's ``io_process: true``, the default): the DAQ's
real-time loop process (:mod:`fivebar_daq.rt_loop`, no rclpy, its own GIL) builds
:class:`fivebar_controller.loop_law.ControllerLaw` from the controller's parameter values and
runs it in every cycle between the encoder read and the voltage write (``hw.set_loop_law``).
The controller node computes nothing per sample: it writes every change (lifecycle, targets
solved by its own inverse kinematics, force command, accepted parameters) into the law
mailbox (``hw.set_law_params``) and publishes ``/fivebar/controller_state`` from the loop's
ring records (the sample plus the law's report) in the hardware node's drain thread, every
``state_decimation``-th record. /diagnostics reports the law's compute time per cycle
(``law_compute_p50/p99/max_us``) and its errors. While the controller node is not active the
law answers one zero torque, then nothing: the loop's watchdog holds 0 V. A settings change
lands in one cycle of the loop (a few hundred µs for new gains or haptic effects:
bench/bench_loop_law.py).

I/O thread (``io_process: false``): ``hw.set_controller(ctrl.control_sample)`` makes the DAQ's
I/O thread run the control law in every cycle, sharing the GIL with the executor (issue #10:
1 kHz does not hold that way on a 2-core machine).

Either way: read → control → write in the same cycle, no transport and no added period of
delay (the effort in ``/joint_states`` of stamp k is the torque computed from the positions of
stamp k). The controller's torque counts as a
fresh command (it feeds the watchdog); an exception or a non-finite torque zeroes the output
like a rejected command. Every ROS interface stays: ``joint_states``, ``/diagnostics`` (with
the controller's compute time per cycle), e-stop/reset, both lifecycles, the watchdog, the
targets (``/fivebar/target``, solved by the controller's own inverse kinematics, so no
kinematics_node is needed; ``/fivebar/target_joints``), ``/fivebar/force_command``, the
controller's parameters (gains, mode, haptics; changed from the executor thread under a lock)
and ``/fivebar/controller_state``. Only ``/fivebar/effort_command`` is no longer published
(the DAQ node still subscribes it; while the controller answers every cycle its torque
replaces any such command one cycle later).

``/fivebar/controller_state`` is published every ``state_decimation``-th cycle; the default 1
keeps one state per joint state also at 1 kHz. In the I/O thread path raise
``state_decimation`` if ``controller_compute_p99_us`` in /diagnostics approaches the period.

For walls and springs at 1 kHz set the controller's ``control_rate_hz`` to the DAQ's
``rate_hz`` and ``passivity.delay_samples: 0`` (config/haptic_loop.yaml): in both paths the
torque answers the sample of the same cycle. The node warns when the two rates differ.

Parameters: a ``--params-file`` with ``/**:`` reaches both nodes (the shared rig file
``fivebar_kinematics/config/rig.yaml``, ``plant.*`` and ``autostart`` are read by both).
SIGINT/SIGTERM: the hardware's lifecycle shutdown (0 V, enable low, close), the last line
"outputs safe: 0 V, enable low", as fake_hardware_node.
"""

import argparse
import sys

from fivebar_daq.daq_node import (nidaqmx_backend, OUTPUTS_SAFE, run as run_hardware,
                                  simulated_backend, StartupRefused)
from fivebar_daq.shm import FIELD, FLAGS
from fivebar_kinematics.checks import one_line
from rclpy.utilities import remove_ros_args

from .loop_law import LAW_NAME
from .pid_controller_node import PidControllerNode

BACKENDS = {'simulated': simulated_backend, 'nidaqmx': nidaqmx_backend}
CONTROLLER_NAMES = {'position': 'pid_controller_node', 'force': 'force_controller_node'}

__all__ = ['OUTPUTS_SAFE', 'parse_arguments', 'run', 'main']


def parse_arguments(argv):
    """Parse the non-ROS command-line arguments (``--backend``, ``--mode``)."""
    parser = argparse.ArgumentParser(prog='haptic_loop_node', description=__doc__.split('\n')[1])
    parser.add_argument('--backend', choices=sorted(BACKENDS), default='simulated',
                        help='DAQ backend (default simulated: fake_hardware_node)')
    parser.add_argument('--mode', choices=sorted(CONTROLLER_NAMES), default='position',
                        help='initial controller mode and node name (default position)')
    return parser.parse_args(remove_ros_args(argv)[1:])


def _check_rates(hw, ctrl):
    """Warn when the controller's passivity check assumes another rate than the loop runs."""
    rate = hw.get_parameter('rate_hz').value
    assumed = ctrl.get_parameter('control_rate_hz').value
    delay = ctrl.get_parameter('passivity.delay_samples').value
    if abs(float(rate) - float(assumed)) > 1e-9:
        ctrl.get_logger().warning(
            f'control_rate_hz = {assumed:g} Hz but the loop runs at rate_hz = {rate:g} Hz: set '
            'control_rate_hz to rate_hz (the haptic effects are checked for the assumed rate)')
    if delay != 0:
        ctrl.get_logger().info(
            f'passivity.delay_samples = {delay}: in-process the delay is 0 samples (a '
            'conservative check; set 0 to allow the stiffness the in-process loop supports)')


def run(argv=None) -> int:
    """Run the composed loop until SIGINT/SIGTERM; return the exit status (0, or 1 on error)."""
    argv = list(sys.argv if argv is None else argv)
    options = parse_arguments(argv)

    def controller(hw):
        try:
            ctrl = PidControllerNode(CONTROLLER_NAMES[options.mode], options.mode,
                                     inprocess=True)
        except ValueError as exc:
            raise StartupRefused(f'invalid controller parameters: {one_line(exc)}') from None
        if ctrl.parameters['autostart'] and not ctrl.autostart():
            reason = ctrl.transition_error or f'it is {ctrl.state_label}'
            ctrl.destroy_node()
            raise StartupRefused(f'{ctrl.get_name()} did not activate: {reason}')
        if hw.io_process:
            ctrl.attach_loop(hw.set_law_params, FIELD, FLAGS)
            hw.set_loop_law(LAW_NAME, ctrl.law_kwargs(), ctrl.law_slots, ctrl.on_loop_samples)
            where = 'the loop process'
        else:
            hw.set_controller(ctrl.control_sample)
            where = 'the I/O thread'
        _check_rates(hw, ctrl)
        hw.get_logger().info(f'haptic loop: the law of {ctrl.get_name()} runs in {where} of '
                             f'{hw.get_name()}')
        return [ctrl]

    return run_hardware(BACKENDS[options.backend](), argv, companions=controller)


def main(args=None):
    """Entry point of ``ros2 run fivebar_controller haptic_loop_node``."""
    sys.exit(run(args))


if __name__ == '__main__':
    main()

# Parameters of fivebar_controller's haptic_loop_node: fake_hardware_node (or daq_node) and
# pid_controller_node in ONE node process, the control law running inside the DAQ's real-time
# loop process (read -> control -> write in the same cycle). `/**` reaches both nodes. Load
# the shared rig file first, then this one (an override file: every other parameter keeps the
# defaults of config/pid_controller.yaml and of fivebar_daq/config):
#   ros2 run fivebar_controller haptic_loop_node [--backend simulated|nidaqmx] [--mode force] \
#       --ros-args --params-file <fivebar_kinematics/config/rig.yaml> --params-file <this file>
/**:
  ros__parameters:
    # DAQ node: the loop rate. With the law in the loop process the 2-core machine holds 1 kHz
    # (bench/bench_haptic_loop.py; across processes it does not).
    rate_hz: 1000.0
    # The loop's wait: on a stock kernel an idle vCPU wakes late; a 600 us spin before each
    # 1 ms deadline absorbs it (0 overruns in 60 s here, ~70 % of a core). On a PREEMPT_RT
    # kernel 50-100 us is enough.
    wait_strategy: sleep_spin
    spin_us: 600.0
    # Controller: what the passivity check assumes. control_rate_hz = rate_hz, and no delay:
    # in-process the torque written answers the sample read in the same cycle.
    control_rate_hz: 1000.0
    passivity.delay_samples: 0
    # controller_state every cycle (1 kHz). Raise it (e.g. 5 -> 200 Hz) if
    # controller_compute_p99_us in /diagnostics approaches the period on a busy machine.
    state_decimation: 1

# Parameters of daq_node (the thesis rig through NI-DAQmx): the defaults, generated from
# fivebar_daq.params.DAQ_NODE_SPEC (a test checks it). Edit a copy and pass it with
#   ros2 run fivebar_daq daq_node --ros-args --params-file <rig.yaml> --params-file <copy>
# The shared rig values (geometry, volts_per_nm, voltage_limit, torque_limit) are not here: they
# come from fivebar_kinematics/config/rig.yaml, which every node loads first (pass it too).
# Everything but diagnostics_period and torque_limit is read on configure (deactivate, clean up,
# change, configure).
/**:
  ros__parameters:
    io_process: true  # run the I/O cycle (read, limits, watchdog, write) in a real-time process of its own that owns the hardware and talks to the node through shared memory (fivebar_daq.rt_loop); false: an I/O thread in the node process (shares the GIL with the executor: for tests with an in-process backend) (read at start only)
    publish_rate_hz: 0.0  # rate of /joint_states; 0: every loop sample (the loop rate), else every n-th sample with n = round(rate_hz / publish_rate_hz) (io_process only) (read on configure) [Hz] range [0, 5000]
    autostart: true  # walk the node to active at start-up (configure, activate); the process exits 1 if that fails (read at start only)
    events_executor: false  # spin rclpy's experimental C++ EventsExecutor instead of the SingleThreadedExecutor (opt-in) (read at start only)
    rate_hz: 200.0  # I/O loop rate (read on configure) [Hz] range [1, 5000]
    command_timeout: 0.05  # watchdog: the output goes to 0 V when no valid effort command arrived for this long (read on configure) [s] range [0.001, 1]
    velocity_filter_cutoff_hz: 20.0  # cutoff of the first-order low-pass on the finite-difference velocity (read on configure) [Hz] range [0.1, 1000]
    diagnostics_period: 1.0  # period of /diagnostics (changeable at runtime) [s] range [0.05, 60]
    realtime_priority: 50  # SCHED_FIFO priority of the I/O loop (as ros2_control; falls back with a warning without CAP_SYS_NICE / rtprio); 0: normal scheduling (read on configure) range [0, 99]
    heartbeat_timeout: 0.2  # the loop process writes 0 V and drops enable when the node's heartbeat in shared memory is older than this (node dead or hung) (read on configure) [s] range [0.005, 2]
    wait_strategy: sleep_spin  # how the loop waits for its next deadline: sleep_spin (sleep until spin_us before it, then spin: the default; on a PREEMPT_RT kernel spin_us can be small) or busy (spin all the idle time: a whole core, SCHED_OTHER; the lowest jitter on a quiet machine, the worst under load) (read on configure) one of sleep_spin, busy
    spin_us: 200.0  # sleep_spin: spin this long before each deadline (read on configure) [us] range [0, 5000]
    cpu: -1  # pin the loop process to this CPU; -1: no pinning (read on configure) range [-1, 1023]
    loop_report_file: ''  # the loop process writes a JSON report of how it ended (state, reason, outputs at exit, counters) to this path; empty: none (read on configure)
    ao_device: Dev1  # DAQ device of the analog outputs and the enable line (read on configure)
    ao_channels: [ao0, ao1]  # analog outputs of motor 1 (theta1) and motor 2 (theta2), without the device (read on configure)
    enable_line: port0/line0  # digital line of the amplifier enable, without the device (read on configure)
    encoder_device: Dev2  # DAQ device of the encoder counters (read on configure)
    encoder_counters: [ctr0, ctr1]  # counters of theta1 and theta2, without the device (read on configure)
    encoder_terminals: [PFI0, PFI1, PFI2, PFI3]  # encoder inputs A1, B1, A2, B2, without the device (read on configure)
    pulses_per_rev: 9750  # encoder pulses per revolution (X4 decoding: 4 counts per pulse) (read on configure) range [1, 1e+07]
    initial_angle_deg: 90.0  # what the encoder counters read at start (the device is placed there by hand) (read on configure) [deg] range [-360, 360]
    encoder_signs: [1, 1]  # counting direction per encoder: -1 reverses it about initial_angle_deg (read on configure) range [-1, 1]
    daq_timeout: 1.0  # timeout of every DAQmx read and write (a hung call holds the last output at most this long before the fault stop) (read on configure) [s] range [0.001, 2]
    hardware_watchdog_timeout: 0.1  # the DAQ device's hardware watchdog: the device drops the enable line, and sets the motor outputs to 0 V where it supports that, when the loop has not petted it for this long (the loop process killed or hung; the loop pets it every cycle and faults once it expired); 0: off, with a warning (read on configure) [s] range [0, 10]

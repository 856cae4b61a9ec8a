# Session parameters for the thesis rig (App. C): the default params_file of sim.launch.py and
# rig.launch.py. Every node loads, in this order (a later one wins): the shared rig file
# fivebar_kinematics/config/rig.yaml (geometry, amplifier gain, limits), its package's defaults
# (fivebar_daq/config/daq.yaml or fake_hardware.yaml, fivebar_kinematics/config/kinematics.yaml,
# fivebar_controller/config/pid_controller.yaml), this file, and then only the launch arguments
# the user gave (rate_hz, kp, ki, kd, mode). Edit a copy and pass it as params_file:=<copy>;
# keep the rig's shared values in the rig file (every node must run with the same ones).
/**/fake_hardware_node:
  ros__parameters:
    rate_hz: 200.0            # Hz, the thesis' loop
    command_timeout: 0.05     # s
/**/daq_node:
  ros__parameters:
    rate_hz: 200.0
    command_timeout: 0.05
/**/pid_controller_node:
  ros__parameters:
    kp: 0.06
    ki: 0.04
    kd: 0.01

# Parameters of fivebar_kinematics' kinematics_node (generated from
# fivebar_kinematics.params.KINEMATICS_NODE_SPEC; a test checks it). The geometry is not here:
# it comes from the shared rig file (config/rig.yaml, loaded first), read at start only:
#   kinematics_node --ros-args --params-file <share>/config/rig.yaml --params-file <this file>
/**:
  ros__parameters:
    frame_id: fivebar_base  # frame of the published end-effector point and velocity

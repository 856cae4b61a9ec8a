# Parameters of fivebar_description's linkage_node (generated from
# fivebar_description.params.LINKAGE_NODE_SPEC; a test checks it). The geometry is not here:
# it comes from the shared rig file (fivebar_kinematics/config/rig.yaml, loaded first):
#   linkage_node --ros-args --params-file <rig.yaml> --params-file <this file>
/**:
  ros__parameters:
    controller_node: pid_controller_node  # node whose haptic scene (wall.*, spring.*) is drawn; a relative name is resolved in this node's namespace
    marker_rate_hz: 10.0  # rate of the marker updates (the workspace and the scene are sent again every second) [Hz] range [0.5, 60]
    trail_length: 400  # points kept in the end-effector trail range [2, 5000]
    trail_min_step: 0.0005  # a trail point is added once the end effector moved this far from the last one [m] range [0, 0.05]
    force_scale: 0.05  # length of the rendered-force arrow per newton [m/N] range [0.001, 1]
    workspace_resolution: 0.001  # grid step of the workspace outline (its points are refined onto the boundary) [m] range [0.0002, 0.01] (read at start only)
